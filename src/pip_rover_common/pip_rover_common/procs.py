"""Start pip-rover executables the way ``ros2 run`` does (no rclpy, no ros2cli).

``ros2 run <pkg> <exe>`` resolves the package prefix through the ament index
and execs ``<prefix>/lib/<pkg>/<exe>``; :func:`spawn` does exactly that, so the
mission runner, the benchmarks and the tests start the same installed files a
user starts with ``ros2 run``.
"""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path
from typing import Iterable, Mapping, Sequence


def executable_path(package: str, executable: str) -> Path:
    """``<prefix>/lib/<package>/<executable>``; ValueError saying what to build if missing."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    try:
        prefix = Path(get_package_prefix(package))
    except PackageNotFoundError as exc:
        raise ValueError(f'package {package!r} is not on AMENT_PREFIX_PATH; run scripts/setup '
                         'and source scripts/env.sh (or install/setup.bash)') from exc
    path = prefix / 'lib' / package / executable
    if not os.access(path, os.X_OK):
        raise ValueError(f'{path} is not an executable; rebuild with scripts/setup')
    return path


#: Set by :func:`spawn` to the runner's PID: a node started so ends when its runner has gone
#: (:func:`pip_rover_common.ros_util.run_node` checks it), so that a killed runner leaves
#: no node behind.  A node started by hand (``ros2 run``) does not have it.
PARENT_ENV = 'PIP_ROVER_PARENT_PID'


def spawn(package: str, executable: str, ros_args: Sequence[str] = (), *,
          env: Mapping[str, str] | None = None, log_path: str | os.PathLike | None = None,
          ) -> subprocess.Popen:
    """Start ``executable`` of ``package`` with ``--ros-args ros_args`` as its own process
    (a session of its own, so a terminal's Ctrl-C reaches the runner, which stops it
    cleanly); it ends by itself if this process goes (:data:`PARENT_ENV`)."""
    cmd = [str(executable_path(package, executable))]
    if ros_args:
        cmd += ['--ros-args', *ros_args]
    child_env = dict(os.environ if env is None else env)
    child_env[PARENT_ENV] = str(os.getpid())
    out = open(log_path, 'w') if log_path is not None else subprocess.DEVNULL  # noqa: SIM115
    try:
        return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=child_env,
                                start_new_session=True)
    finally:
        if log_path is not None:
            out.close()


def stop_all(procs: Iterable[subprocess.Popen], timeout_s: float = 10.0) -> bool:
    """SIGTERM every live process (each stops its motors and its children), then wait for
    each; one still running after ``timeout_s`` is killed, never left behind. True if all
    ended by themselves."""
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    clean = True
    for p in procs:
        try:
            p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            clean = False
    return clean
