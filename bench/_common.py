"""What every benchmark shares: the network rule, and where results go.

A bench's figures go to ``results/bench_<name>.json`` and, as a page of the
documentation, to ``docs/benchmarks/<name>.md``: the command, the date, the host (its
cores, CPU and load average when the bench started and ended) and every figure, so
that the figures the documents quote are the benches' own output, not copies.
``docs/benchmarks.md`` lists the pages with their dates.
"""

import datetime
import json
import os
import platform
import sys
from pathlib import Path

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'      # DDS never leaves this host
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))

ROOT = Path(__file__).resolve().parents[1]


#: A list of rows this long or shorter is shown as a table on the page.
MAX_TABLE_ROWS = 20
#: The host's load when this bench started (1, 5 and 15 minute averages).
LOAD_AT_START = os.getloadavg()
DOCS = ROOT / 'docs' / 'benchmarks'


def write_result(name: str, result: dict, tables: str = '') -> Path:
    """Write ``results/bench_<name>.json``, print it, and write its page of figures
    (``tables``: the bench's own tables, in markdown, put on the page after them)."""
    out = ROOT / 'results'
    out.mkdir(exist_ok=True)
    path = out / f'bench_{name}.json'
    path.write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))
    write_page(name, result, tables)
    return path


def _cpu() -> str:
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _flat(value, prefix: str = ''):
    """``(key, value)`` rows of a nested result, keys joined with dots."""
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _flat(v, f'{prefix}.{k}' if prefix else str(k))
    else:
        yield prefix, value


def _show(value) -> str:
    if isinstance(value, float):
        return f'{value:.4g}'
    if isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        return f'{len(value)} rows (below, or in the JSON)'
    if isinstance(value, list):
        text = ', '.join(_show(v) for v in value[:12]) + (', ...' if len(value) > 12 else '')
        return f'[{text}]'
    return str(value).replace('|', '\\|').replace('\n', ' ')


def write_page(name: str, result: dict, tables: str = '') -> Path:
    """``docs/benchmarks/<name>.md``: how, when and where the bench ran, and its figures;
    then the index, ``docs/benchmarks.md``."""
    DOCS.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.timezone.utc)
    end = os.getloadavg()
    # The bench's own name (a page's name may differ: ``robustness --noise`` writes
    # robustness_noise), so that the command shown is one that runs.
    command = 'scripts/bench ' + ' '.join([Path(sys.argv[0]).stem, *sys.argv[1:]])
    lines = [f'# Benchmark: {name}', '',
             f'Written by `{command}` on {now:%Y-%m-%d %H:%M} UTC.', '',
             f'Host: {os.cpu_count()} cores ({_cpu()}), Python {platform.python_version()}; '
             f'load average {LOAD_AT_START[0]:.2f} / {LOAD_AT_START[1]:.2f} / '
             f'{LOAD_AT_START[2]:.2f} when it started, {end[0]:.2f} / {end[1]:.2f} / '
             f'{end[2]:.2f} when it ended. The host is shared: compare the ratios within '
             f'this run rather than absolute times across runs.', '',
             '| figure | value |', '|---|---|']
    lines += [f'| `{k}` | {_show(v)} |' for k, v in _flat(result)]
    for key, rows in _flat(result):
        if (isinstance(rows, list) and 0 < len(rows) <= MAX_TABLE_ROWS
                and all(isinstance(r, dict) for r in rows) and not tables):
            cols = list(dict.fromkeys(c for r in rows for c in r))
            lines += ['', f'`{key}`:', '', '| ' + ' | '.join(cols) + ' |',
                      '|' + '---|' * len(cols)]
            lines += ['| ' + ' | '.join(_show(r.get(c, '')) for c in cols) + ' |' for r in rows]
    if tables:
        lines += ['', tables.strip()]
    page = DOCS / f'{name}.md'
    page.write_text('\n'.join(lines) + '\n')
    write_index()
    return page


def write_index() -> Path:
    """``docs/benchmarks.md``: every bench page with the date it was written."""
    rows = []
    for page in sorted(DOCS.glob('*.md')):
        written = next((line for line in page.read_text().splitlines()
                        if line.startswith('Written by')), '')
        date = written.rsplit(' on ', 1)[-1].rstrip('.') if written else ''
        rows.append(f'| [{page.stem}](benchmarks/{page.name}) | {date} |')
    text = ['# Benchmarks', '',
            'Each page is written by its bench (`scripts/bench NAME`, `bench/NAME.py`): the '
            'command, the date, the host and every figure. [figures.md](figures.md) explains '
            'them and states the targets against them.', '',
            '| bench | written |', '|---|---|', *rows]
    index = ROOT / 'docs' / 'benchmarks.md'
    index.write_text('\n'.join(text) + '\n')
    return index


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
