"""What every benchmark shares: the network rule, and where results go."""

import json
import os
from pathlib import Path

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'      # DDS never leaves this host
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))

ROOT = Path(__file__).resolve().parents[1]


def write_result(name: str, result: dict) -> Path:
    """Write ``results/bench_<name>.json`` and print it."""
    out = ROOT / 'results'
    out.mkdir(exist_ok=True)
    path = out / f'bench_{name}.json'
    path.write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))
    return path


def cpu_seconds(pid: int) -> float:
    """CPU time of a process and its live descendants (an I/O node's device process)."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return 0.0
    own = (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    return own + sum(cpu_seconds(c) for c in children(pid))


def children(pid: int) -> list[int]:
    """The live child processes of ``pid`` (/proc)."""
    out = []
    for task in Path(f'/proc/{pid}/task').glob('*'):
        try:
            out += [int(c) for c in (task / 'children').read_text().split()]
        except OSError:
            continue
    return out


def profile_shares(prof, group_of) -> dict[str, float]:
    """A cProfile's own time by ``group_of(path, func)``, as fractions, largest first."""
    import pstats
    groups: dict[str, float] = {}
    for (path, _line, func), (_cc, _nc, tt, _ct, _callers) in pstats.Stats(prof).stats.items():
        g = group_of(path, func)
        groups[g] = groups.get(g, 0.0) + tt
    total = sum(groups.values())
    return {g: round(v / total, 3) for g, v in sorted(groups.items(), key=lambda kv: -kv[1])}
