"""Helpers for the ROS tests: create nodes, spin until, read params files, run executables."""

import os
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The ROS domains of each pytest worker (conftest.py): a test's own domains are offsets
#: 1 to DOMAIN_BAND - 1 from its worker's ROS_DOMAIN_ID.
DOMAIN_BAND = 50


def make_node(executor, cls, name, params=None, **kwargs):
    """Create ``cls`` on the executor's context with parameter overrides and add it."""
    from rclpy.parameter import Parameter
    overrides = [Parameter(k, value=v) for k, v in (params or {}).items()]
    node = cls(name, context=executor.context, parameter_overrides=overrides,
               use_global_arguments=False, **kwargs)
    executor.add_node(node)
    return node


def spin_until(executor, predicate, timeout_s=10.0, step_s=0.01):
    """Spin until ``predicate()`` is true; fail the test on timeout."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return
        executor.spin_once(timeout_sec=step_s)
    assert predicate(), f'timed out after {timeout_s} s waiting for {predicate}'


def load_params(path, node_name):
    """The ``ros__parameters`` of ``node_name`` in a YAML params file, flattened."""
    import yaml
    data = yaml.safe_load(Path(path).read_text())
    key = node_name if node_name in data else f'/**/{node_name}'
    return dict(data[key]['ros__parameters'])



def executable(pkg: str, name: str) -> str:
    """What ``ros2 run`` does: resolve the package prefix with ament_index, then lib/<pkg>/<exe>."""
    from pip_rover_common.procs import executable_path
    return str(executable_path(pkg, name))


def as_in_a_terminal(argv):
    """``argv`` with SIGINT at its default, as a terminal's foreground command has it.

    A shell starts a background job (``.ci/run &``) with SIGINT ignored, every child
    inherits that, and Python then installs no KeyboardInterrupt handler: a test of
    Ctrl-C would test nothing.  The exec keeps SIG_DFL, so the command's own handling
    is what the test sees."""
    import sys
    return [sys.executable, '-c', 'import os, signal, sys; '
            'signal.signal(signal.SIGINT, signal.SIG_DFL); os.execv(sys.argv[1], sys.argv[1:])',
            *map(str, argv)]


def own_domain_env(offset: int) -> dict:
    """The environment with a ROS domain of its own (for a child graph that must not see
    this test process's nodes, live or just destroyed); discovery stays on this host.

    ``offset`` is 1 to 49, one per test (a graph's jobs take the next few): the domains
    stay inside this pytest worker's band (:data:`DOMAIN_BAND`)."""
    if not 0 < offset < DOMAIN_BAND:
        raise ValueError(f'own_domain_env: offset {offset} is outside 1..{DOMAIN_BAND - 1}, '
                         'its worker\'s band')
    env = dict(os.environ)
    base = int(env['ROS_DOMAIN_ID'])
    env['ROS_DOMAIN_ID'] = str((base + offset - 1) % 100 + 1)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


def run_exe(pkg: str, name: str, *args, check: bool = True, timeout: float = 120):
    """Run an installed executable as ``ros2 run`` would; assert success unless ``check=False``."""
    import subprocess
    out = subprocess.run([executable(pkg, name), *map(str, args)], capture_output=True,
                         text=True, timeout=timeout)
    if check:
        assert out.returncode == 0, out.stderr
    return out


def run_cli(pkg: str, name: str, *args, check: bool = True):
    """Run a console script's ``main`` in this process, as its installed executable does
    (``sys.exit(main())`` with ``sys.argv`` set), for a command line's own behaviour: a
    subprocess costs a Python start-up (about a second here) a call.  Its stdout and
    stderr are captured, and its warnings are written to its stderr as a fresh Python
    would show them (the command's own format), so a test of its one-line output can
    still fail on a stray warning.  Each command keeps a test through its executable
    (:func:`run_exe`).  Returns a ``CompletedProcess``."""
    import contextlib
    import io
    import subprocess
    import sys
    import warnings
    from importlib.metadata import distribution
    entry = next(e for e in distribution(pkg.replace('_', '-')).entry_points
                 if e.group == 'console_scripts' and e.name == name)
    main = entry.load()
    argv = [name, *map(str, args)]
    out, err = io.StringIO(), io.StringIO()
    saved_argv, saved_format = sys.argv, warnings.formatwarning
    try:
        with (warnings.catch_warnings(record=True) as caught,
              contextlib.redirect_stdout(out), contextlib.redirect_stderr(err)):
            # A fresh interpreter's filters: each warning once per place, deprecations
            # and import and resource warnings not shown.
            warnings.resetwarnings()
            warnings.simplefilter('default')
            for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning,
                             ResourceWarning):
                warnings.filterwarnings('ignore', category=category)
            sys.argv = argv
            try:
                code = main()
            except SystemExit as exc:
                code = exc.code
            if isinstance(code, str):
                print(code, file=sys.stderr)
                code = 1
            for w in caught:
                err.write(warnings.formatwarning(w.message, w.category, w.filename, w.lineno,
                                                 w.line))
    finally:
        sys.argv, warnings.formatwarning = saved_argv, saved_format
    res = subprocess.CompletedProcess(argv, int(code or 0), out.getvalue(), err.getvalue())
    if check:
        assert res.returncode == 0, res.stderr
    return res


def give_paper_wheel_loops(planner):
    """Hand a path_planner both wheel loops of the paper's gains (eq. 16), as the
    controllers publish them: a planner waits for both before its first sample."""
    import math

    from pip_rover_common import msgs
    from pip_rover_control.tdc import closed_loop_tf, lq_design
    from pip_rover_sim.plant import PAPER_MODELS
    for side, (q, r) in (('left', ([50, 1], 1)), ('right', ([700, 1], 10))):
        design = lq_design(PAPER_MODELS[side], q, r)
        num, den = closed_loop_tf(design)
        planner._on_closed_loop(side, msgs.closed_loop(
            side, num, den, 0.05, settling_samples=design.metrics.settling_samples,
            gains=design.k, max_speed_rad_s=math.inf, standstill=False, stamp_ns=0))
