"""The device process's real-time priority (ros2_control's ``thread_priority`` convention)."""

import os
import subprocess
import sys
from functools import partial

import pytest

from pip_rover_hw import device_proc
from pip_rover_hw.device_proc import DeviceProcess, LoopConfig, set_realtime_priority
from pip_rover_sim.device import SimDevice
from pip_rover_sim.plant import SimConfig


def fifo_allowed() -> bool:
    """Whether a process started from here may run SCHED_FIFO (root, CAP_SYS_NICE, rtprio)."""
    probe = 'import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))'
    return subprocess.run([sys.executable, '-c', probe], capture_output=True).returncode == 0


def sim_device(priority: int) -> DeviceProcess:
    """The simulated plant's device process at ``priority``, open and sampling.  A
    priority beyond the parameter's range (0..99) is put past the config's check, to
    reach the kernel's refusal in the child."""
    config = LoopConfig(period_s=0.05, thread_priority=min(priority, 99))
    object.__setattr__(config, 'thread_priority', priority)
    dev = DeviceProcess(config, partial(SimDevice, SimConfig()), 'dev')
    dev.wait_ready()
    return dev


def records_until(dev: DeviceProcess, kind: str, samples: int) -> list[tuple]:
    """Everything the child sent until a ``kind`` record, or ``samples`` samples."""
    seen: list[tuple] = []
    while sum(r[0] == 'sample' for r in seen) < samples:
        seen += dev.recv_all()
        if any(r[0] == kind for r in seen):
            break
    return seen


def test_priority_zero_keeps_the_default_scheduler(monkeypatch):
    calls = []
    monkeypatch.setattr(device_proc.os, 'sched_setscheduler', lambda *a: calls.append(a))
    assert set_realtime_priority(0) is None
    assert calls == []


def test_a_refused_priority_is_one_line_that_says_what_to_do(monkeypatch):
    def refuse(*_args):
        raise PermissionError(1, 'Operation not permitted')
    monkeypatch.setattr(device_proc.os, 'sched_setscheduler', refuse)
    why = set_realtime_priority(50)
    assert why is not None and '\n' not in why
    assert 'Operation not permitted' in why and 'thread_priority:=0' in why


@pytest.mark.skipif(not fifo_allowed(), reason='this host does not allow SCHED_FIFO')
def test_the_device_loop_runs_under_sched_fifo_at_its_priority():
    before = os.sched_getscheduler(0)
    dev = sim_device(37)
    try:
        seen = records_until(dev, 'warn', samples=3)
        assert not [r for r in seen if r[0] == 'warn']
        assert os.sched_getscheduler(dev.proc.pid) == os.SCHED_FIFO
        assert os.sched_getparam(dev.proc.pid).sched_priority == 37
    finally:
        dev.stop()
    # The node's own process keeps its scheduler: only the loop is real-time.
    assert os.sched_getscheduler(0) == before


def test_a_priority_the_kernel_refuses_warns_and_the_loop_keeps_sampling():
    # 100 is out of SCHED_FIFO's range for everyone (EINVAL), root included.
    dev = sim_device(100)
    try:
        seen = records_until(dev, 'warn', samples=10)
        warnings = [r[1] for r in seen if r[0] == 'warn']
        assert len(warnings) == 1 and 'priority 100' in warnings[0]
        more = records_until(dev, 'never', samples=3)
        assert sum(r[0] == 'sample' for r in more) >= 3
        assert os.sched_getscheduler(dev.proc.pid) == os.sched_getscheduler(0)   # unchanged
    finally:
        dev.stop()


@pytest.mark.parametrize('kwargs, words', [
    (dict(period_s=0.0), 'period_s must be > 0'),
    (dict(spin_s=0.05), r'spin_s must be in \[0, 0.01\] s'),
    (dict(period_s=0.005, spin_s=0.006), r'spin_s must be in \[0, period_s\)'),
    (dict(command_wait_s=-1.0), r'command_wait_s must be in \[0, 1\] s'),
    (dict(timeout_samples=0), 'timeout_samples'),
    (dict(u_min=10.0, u_max=5.0), 'u_min must be < u_max'),
    (dict(retry_initial_s=5.0, retry_max_s=1.0), 'need 0 < initial_s <= max_s'),
    (dict(thread_priority=-1), 'thread_priority'),
    (dict(thread_priority=100), r'thread_priority must be in \[0, 99\]'),
])
def test_loop_config_refuses_bad_values_by_name(kwargs, words):
    with pytest.raises(ValueError, match=words):
        LoopConfig(**{'period_s': 0.05, **kwargs})


def test_rising_trouble_counters_raise_the_level_only_while_they_rise():
    from pip_rover_hw.io_core import RisingCounters
    r = RisingCounters(('left', 'right'))
    base = {'missed_samples': 0, 'left_watchdog_stops': 0, 'right_old_commands': 0, 'samples': 10}
    assert r.rose(base) == []                                   # the first report: a baseline
    assert r.rose(dict(base, samples=30)) == []                 # not a trouble counter
    assert sorted(r.rose(dict(base, left_watchdog_stops=1, right_old_commands=2))) == [
        'left_watchdog_stops', 'right_old_commands']
    assert r.rose(dict(base, left_watchdog_stops=1, right_old_commands=2)) == []   # settled
    assert r.rose(dict(base, left_watchdog_stops=1, right_old_commands=2, missed_samples=3)) == [
        'missed_samples']
