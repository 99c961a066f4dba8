"""The LabJack U12 backend against a fake ``u12.U12`` at the library's API boundary."""

import subprocess
import time
from functools import partial
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import JointState

from helpers import executable, make_node, spin_until
from pip_rover_hw.labjack import Calibration, LabJackIOError, U12Backend
from pip_rover_hw.wheel_io_node import WheelIONodeU12


class FakeU12:
    """Records calls; the AI voltages and failures are set by the test."""

    def __init__(self):
        self.volts = {c: 0.0 for c in range(8)}
        self.ai_calls = []
        self.ao_calls = []
        self.fail_reads = 0
        self.closed = False

    def rawAISample(self, channel0PGAMUX=8, channel1PGAMUX=9, channel2PGAMUX=10,  # noqa: N802
                    channel3PGAMUX=11, **_):
        self.ai_calls.append((channel0PGAMUX, channel1PGAMUX))
        if self.fail_reads:
            self.fail_reads -= 1
            raise RuntimeError('LabJack U12 USB read timed out')
        return {'Channel0': self.volts[channel0PGAMUX - 8],
                'Channel1': self.volts[channel1PGAMUX - 8],
                'Channel2': 0.0, 'Channel3': 0.0, 'PGAOvervoltage': False}

    def eAnalogOut(self, analogOut0, analogOut1):  # noqa: N802
        self.ao_calls.append((analogOut0, analogOut1))
        return {'idnum': 1}

    def close(self):
        self.closed = True


def test_voltage_scaling_and_channel_mapping():
    dev = FakeU12()
    cal = Calibration(left_ai=3, right_ai=5, left_ao=1, right_ao=0,
                      left_tach_gain_rad_s_per_v=2.0, right_tach_gain_rad_s_per_v=1.5,
                      left_tach_offset_rad_s=-0.1, right_tach_offset_rad_s=0.2,
                      drive_v_per_percent=0.04)
    b = U12Backend(cal, lambda: dev)
    dev.volts[3], dev.volts[5] = 1.25, 2.0
    (left, right), extra = b.read()
    assert dev.ai_calls == [(11, 13)]                  # single-ended MUX = channel + 8
    assert left == pytest.approx(2.0 * 1.25 - 0.1)
    assert right == pytest.approx(1.5 * 2.0 + 0.2)
    assert extra == ()
    b.write(50.0, 25.0)
    assert dev.ao_calls[-1] == pytest.approx((25.0 * 0.04, 50.0 * 0.04))   # left on AO1
    b.write(-10.0, 1000.0)                             # clipped to the U12's 0-5 V
    assert dev.ao_calls[-1] == pytest.approx((5.0, 0.0))


def test_device_errors_become_labjack_io_errors_and_close():
    dev = FakeU12()
    dev.fail_reads = 1
    b = U12Backend(Calibration(), lambda: dev)
    with pytest.raises(LabJackIOError, match='tachometer read failed'):
        b.read()
    assert dev.closed and not b.is_open
    b.read()                                           # reopens through the factory
    assert b.is_open


@pytest.mark.parametrize('kwargs, words', [
    (dict(left_ai=8), 'labjack.left_ai must be in [0, 7]'),
    (dict(left_ai=1, right_ai=1), 'must differ'),
    (dict(left_ao=0, right_ao=0), 'AO0 and AO1'),
    (dict(drive_v_per_percent=0.1), 'drive.volts_per_percent must be in [1e-06, 0.05] V/%'),
    (dict(left_tach_gain_rad_s_per_v=float('nan')), 'must be finite'),
])
def test_calibration_validation(kwargs, words):
    with pytest.raises(ValueError, match=words.replace('(', r'\(').replace(')', r'\)')
                       .replace('[', r'\[').replace(']', r'\]')):
        Calibration(**kwargs)


@pytest.mark.ros
class FileFakeU12(FakeU12):
    """A FakeU12 for the device process: the test talks to it through files in ``folder``
    (AO writes appended to ao.txt, read failures to inject in fail_reads, closed)."""

    def __init__(self, folder, volts):
        super().__init__()
        self.folder = Path(folder)
        self.volts.update(volts)

    def rawAISample(self, **kw):  # noqa: N802
        fail = self.folder / 'fail_reads'        # survives reopening (a new instance)
        if fail.exists() and (n := int(fail.read_text())) > 0:
            fail.write_text(str(n - 1))
            raise RuntimeError('LabJack U12 USB read timed out')
        return super().rawAISample(**kw)

    def eAnalogOut(self, analogOut0, analogOut1):  # noqa: N802
        with open(self.folder / 'ao.txt', 'a') as fh:
            fh.write(f'{analogOut0} {analogOut1}\n')
        return super().eAnalogOut(analogOut0, analogOut1)

    def close(self):
        (self.folder / 'closed').touch()


def test_wheel_io_node_loop_with_fake_device(executor, tmp_path):
    node = make_node(executor, WheelIONodeU12, 'wheel_io',
                     {'tach.left_gain_rad_s_per_v': 2.0, 'tach.right_gain_rad_s_per_v': 2.0,
                      'retry_initial_s': 0.05, 'retry_max_s': 0.2},
                     device_factory=partial(FileFakeU12, str(tmp_path), {0: 2.5, 1: 1.0}))
    from rclpy.node import Node
    probe = Node('probe', context=executor.context)
    executor.add_node(probe)
    from pip_rover_common.msgs import stamp_to_ns, wheel_message
    speeds, diags = [], []
    want: dict[str, float] = {}                  # what the probe answers each sample with
    pubs = {s: probe.create_publisher(JointState, f'wheel/{s}/command', 10) for s in ('left', 'right')}

    def answer(msg):                             # as a controller: stamped with the sample
        speeds.append(msg.velocity[0])
        for side, u in want.items():
            pubs[side].publish(wheel_message(f'{side}_wheel_joint', stamp_to_ns(msg.header.stamp),
                                             effort=u))
    probe.create_subscription(JointState, 'wheel/left/speed', answer, 10)
    probe.create_subscription(DiagnosticArray, 'diagnostics',
                              lambda m: diags.extend(m.status), 10)

    def command(left, right):
        want.update(left=left, right=right)
        return True

    def last_ao():
        path = tmp_path / 'ao.txt'
        lines = path.read_text().splitlines() if path.exists() else []
        return tuple(map(float, lines[-1].split())) if lines else None

    spin_until(executor, lambda: len(speeds) >= 5, timeout_s=10)
    assert speeds[-1] == pytest.approx(5.0)
    # Commands reach the AOs scaled 0.05 V per percent.
    spin_until(executor, lambda: command(40.0, 80.0) and last_ao() == pytest.approx((2.0, 4.0)),
               timeout_s=5)
    # Commands stop: the watchdog writes 0 within two periods (and the U12's time).
    want.clear()
    t_stop = time.monotonic()
    spin_until(executor, lambda: last_ao() == (0.0, 0.0), timeout_s=2)
    assert time.monotonic() - t_stop < 0.2
    # Read errors: 0 written, reported, retried with backoff, then it runs again.
    (tmp_path / 'fail_reads').write_text('10')
    spin_until(executor, lambda: any(d.level == DiagnosticStatus.ERROR
                                     and 'tachometer read failed' in d.message for d in diags),
               timeout_s=10)
    assert last_ao() == (0.0, 0.0)
    spin_until(executor, lambda: node.device_status.get('io_errors', 0) >= 10, timeout_s=10)
    spin_until(executor, lambda: command(20.0, 20.0) and last_ao() == pytest.approx((1.0, 1.0)),
               timeout_s=5)
    node.safe_stop()
    assert last_ao() == (0.0, 0.0) and (tmp_path / 'closed').exists()
    assert node.device.proc.exitcode == 0


def test_wheel_io_is_a_lifecycle_node(executor, tmp_path):
    """As ros2_control's hardware: configure opens the U12 (sampling, motors at 0),
    activate lets the commands through, deactivate drives 0 at once, cleanup closes the
    U12; each transition asked through the lifecycle services, as ``ros2 lifecycle set``
    asks them, against the fake U12."""
    from lifecycle_msgs.msg import State, Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    from rclpy.node import Node

    from pip_rover_common.msgs import stamp_to_ns, wheel_message
    node = make_node(executor, WheelIONodeU12, 'wheel_io', {'autostart': False},
                     device_factory=partial(FileFakeU12, str(tmp_path), {0: 2.5, 1: 1.0}))
    probe = Node('lifecycle_client', context=executor.context)
    executor.add_node(probe)
    change = probe.create_client(ChangeState, '/wheel_io/change_state')
    get = probe.create_client(GetState, '/wheel_io/get_state')
    pubs = {s: probe.create_publisher(JointState, f'wheel/{s}/command', 10) for s in ('left', 'right')}
    speeds = []

    def answer(msg):                              # a controller asking for 40 % and 80 %
        speeds.append(msg.velocity[0])
        for side, u in (('left', 40.0), ('right', 80.0)):
            pubs[side].publish(wheel_message(f'{side}_wheel_joint', stamp_to_ns(msg.header.stamp),
                                             effort=u))
    probe.create_subscription(JointState, 'wheel/left/speed', answer, 10)

    def call(client, request):
        assert client.wait_for_service(timeout_sec=5)
        future = client.call_async(request)
        spin_until(executor, future.done, timeout_s=10)
        return future.result()

    def state():
        return call(get, GetState.Request()).current_state.id

    def transition(tid):
        assert call(change, ChangeState.Request(transition=Transition(id=tid))).success

    def last_ao():
        path = tmp_path / 'ao.txt'
        lines = path.read_text().splitlines() if path.exists() else []
        return tuple(map(float, lines[-1].split())) if lines else None

    assert state() == State.PRIMARY_STATE_UNCONFIGURED and node.device is None
    time.sleep(0.3)
    assert speeds == [] and last_ao() is None                   # nothing opened
    transition(Transition.TRANSITION_CONFIGURE)
    assert state() == State.PRIMARY_STATE_INACTIVE
    spin_until(executor, lambda: len(speeds) >= 10, timeout_s=10)   # sampling, answered ...
    assert last_ao() == (0.0, 0.0)                              # ... and the motors at 0
    transition(Transition.TRANSITION_ACTIVATE)
    assert state() == State.PRIMARY_STATE_ACTIVE
    spin_until(executor, lambda: last_ao() == pytest.approx((2.0, 4.0)), timeout_s=5)
    t = time.monotonic()
    transition(Transition.TRANSITION_DEACTIVATE)                # the commands keep coming
    spin_until(executor, lambda: last_ao() == (0.0, 0.0), timeout_s=2)
    assert time.monotonic() - t < 0.3
    n = len(speeds)
    spin_until(executor, lambda: len(speeds) >= n + 10, timeout_s=5)
    assert last_ao() == (0.0, 0.0)                              # held while inactive
    transition(Transition.TRANSITION_CLEANUP)
    assert state() == State.PRIMARY_STATE_UNCONFIGURED
    assert (tmp_path / 'closed').exists() and node.device.proc.exitcode == 0
    (tmp_path / 'closed').unlink()
    transition(Transition.TRANSITION_CONFIGURE)                 # opens it again
    spin_until(executor, lambda: len(speeds) >= n + 20, timeout_s=10)
    transition(Transition.TRANSITION_INACTIVE_SHUTDOWN)
    assert state() == State.PRIMARY_STATE_FINALIZED
    assert (tmp_path / 'closed').exists() and last_ao() == (0.0, 0.0)


def test_wheel_io_starts_active_in_one_command_by_default(executor, tmp_path):
    node = make_node(executor, WheelIONodeU12, 'wheel_io', {},
                     device_factory=partial(FileFakeU12, str(tmp_path), {0: 2.5, 1: 1.0}))
    assert node.active and node.device is not None
    assert node._state_machine.current_state[1] == 'active'


def test_wheel_io_without_device_exits_with_one_line():
    out = subprocess.run([executable('pip_rover_hw', 'wheel_io')], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 1
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('wheel_io: error:'), out.stderr
    assert 'Traceback' not in out.stderr + out.stdout
    assert 'Exodriver' in lines[0] or 'LabJack' in lines[0]


@pytest.mark.processes
def test_killed_node_leaves_the_motors_at_zero(tmp_path):
    """kill -9 of the process that owns a device loop: the loop writes 0 and exits."""
    import sys
    script = f'''
import sys
sys.path[:0] = {sys.path!r}
from functools import partial
from pip_rover_hw.device_proc import DeviceProcess, LoopConfig
from pip_rover_hw.labjack import Calibration, U12Backend
from test_labjack import FileFakeU12
if __name__ == '__main__':
    fake = partial(FileFakeU12, {str(tmp_path)!r}, {{}})
    dev = DeviceProcess(LoopConfig(period_s=0.05), partial(U12Backend, Calibration(), fake), 'dev')
    dev.wait_ready()
    print(dev.proc.pid, flush=True)
    while True:
        for record in dev.recv_all():
            if record[0] == 'sample':
                for side in ('left', 'right'):
                    dev.send(('cmd', side, 50.0, record[1].stamp_ns))
'''
    node = subprocess.Popen([sys.executable, '-c', script], stdout=subprocess.PIPE, text=True)
    child = int(node.stdout.readline())

    def last_ao():
        path = tmp_path / 'ao.txt'
        lines = path.read_text().splitlines() if path.exists() else []
        return tuple(map(float, lines[-1].split())) if lines else None

    def wait(predicate, timeout_s):
        end = time.monotonic() + timeout_s
        while not predicate() and time.monotonic() < end:
            time.sleep(0.01)
        return predicate()

    assert wait(lambda: last_ao() == (2.5, 2.5), 10)                # 50 % drive on both
    node.kill()
    node.wait(timeout=10)
    assert wait(lambda: (tmp_path / 'closed').exists(), 2)
    assert last_ao() == (0.0, 0.0)

    def gone():                     # exited: no such process, or a zombie not yet reaped
        try:
            stat = Path(f'/proc/{child}/stat').read_text()
        except FileNotFoundError:
            return True
        return stat.rsplit(')', 1)[1].split()[0] == 'Z'
    assert wait(gone, 2)


@pytest.mark.ros
def test_a_u12_that_never_reads_is_reported_on_diagnostics(executor, tmp_path):
    (tmp_path / 'fail_reads').write_text('100000')
    node = make_node(executor, WheelIONodeU12, 'wheel_io', {'retry_max_s': 0.2},
                     device_factory=partial(FileFakeU12, str(tmp_path), {}))
    from rclpy.node import Node
    probe = Node('probe', context=executor.context)
    executor.add_node(probe)
    diags = []
    probe.create_subscription(DiagnosticArray, 'diagnostics', lambda m: diags.extend(m.status), 10)
    spin_until(executor, lambda: any(d.level == DiagnosticStatus.ERROR for d in diags),
               timeout_s=10)
    assert 'tachometer read failed' in diags[-1].message
    node.safe_stop()
    assert (tmp_path / 'closed').exists()
