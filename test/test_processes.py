"""The executables as separate processes, driven the way the ros2 CLI would.

``ros2 run``: resolve the prefix with ament_index and exec lib/<pkg>/<exe>.
``ros2 topic echo``: a subscriber in this (other) process.
``ros2 param set``: a call to the node's SetParameters service.
"""

import signal
import subprocess
import time

import numpy as np
import pytest
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time
from sensor_msgs.msg import JointState

from helpers import ROOT, executable, spin_until
from pip_rover_common.msgs import wheel_message
from pip_rover_control.tdc import TransferFunction, lq_design

CONFIG = str(ROOT / 'config' / 'rover.yaml')
NS = '/rover1'      # a namespaced rover: the /**/ keys of the params file still match
pytestmark = [pytest.mark.ros, pytest.mark.processes]


def ros2_run(pkg, exe, *ros_args):
    return subprocess.Popen([executable(pkg, exe), '--ros-args', *ros_args,
                             '-r', f'__ns:={NS}', '--params-file', CONFIG],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


class Client(Node):
    def __init__(self, context):
        super().__init__('test_client', context=context, namespace=NS)
        self.speeds = {'left': [], 'right': []}
        self.commands = {'left': [], 'right': []}
        self.joints = []            # (stamp in s, left speed, left drive over the period to it)
        self.io_status: dict[str, str] = {}     # the I/O node's newest diagnostics values
        from diagnostic_msgs.msg import DiagnosticArray
        self.create_subscription(DiagnosticArray, 'diagnostics', self._on_diag, 50)
        self.create_subscription(
            JointState, 'joint_states',
            lambda m: self.joints.append((Time.from_msg(m.header.stamp).nanoseconds * 1e-9,
                                          m.velocity[0], m.effort[0])), 100)
        self.ref = {s: self.create_publisher(JointState, f'wheel/{s}/reference', 10)
                    for s in ('left', 'right')}
        for s in ('left', 'right'):
            self.create_subscription(
                JointState, f'wheel/{s}/speed',
                lambda m, s=s: self.speeds[s].append((time.monotonic(), m.velocity[0])), 100)
            self.create_subscription(
                JointState, f'wheel/{s}/command',
                lambda m, s=s: self.commands[s].append((time.monotonic(), m.effort[0])), 100)

    def _on_diag(self, msg):
        for st in msg.status:
            if 'wheel I/O' in st.name:
                self.io_status = {kv.key: kv.value for kv in st.values}

    def send(self, value):
        """References by hand, stamped 0 (``ros2 topic pub`` sends no stamp)."""
        for s, p in self.ref.items():
            p.publish(wheel_message(f'{s}_wheel_joint', 0, velocity=value))
        return True


def call(executor, client, srv_type, name, request, timeout_s=10):
    cli = client.create_client(srv_type, name)
    spin_until(executor, lambda: cli.service_is_ready(), timeout_s=timeout_s)
    fut = cli.call_async(request)
    spin_until(executor, fut.done, timeout_s=timeout_s)
    return fut.result()


def test_separate_processes_echo_param_set_kill_and_sigterm(executor):
    procs = {'sim': ros2_run('pip_rover_sim', 'rover_sim'),
             'left': ros2_run('pip_rover_control', 'pip_controller', '-r', '__node:=left_pip'),
             'right': ros2_run('pip_rover_control', 'pip_controller', '-r', '__node:=right_pip')}
    try:
        client = Client(executor.context)
        executor.add_node(client)
        # Drive both wheels to 3 rad/s; the speeds echo in this process.
        spin_until(executor, lambda: client.send(3.0) and all(client.speeds.values())
                   and abs(client.speeds['left'][-1][1] - 3.0) < 0.05, timeout_s=30)

        # ros2 param set /right_pip design.q "[50.0, 1.0]", then design.r 1.0
        req = SetParameters.Request()
        req.parameters = [Parameter('design.q', value=[50.0, 1.0]).to_parameter_msg(),
                          Parameter('design.r', value=1.0).to_parameter_msg()]
        res = call(executor, client, SetParameters, f'{NS}/right_pip/set_parameters', req)
        assert all(r.successful for r in res.results)
        got = call(executor, client, GetParameters, f'{NS}/right_pip/get_parameters',
                   GetParameters.Request(names=['gains']))
        oracle = lq_design(TransferFunction(a=[-0.2507], b=[0.9572]), [50.0, 1.0], 1.0).k
        np.testing.assert_allclose(got.values[0].double_array_value, oracle, rtol=1e-9)
        # A rejected change says why.
        req.parameters = [Parameter('design.r', value=0.0).to_parameter_msg()]
        res = call(executor, client, SetParameters, f'{NS}/right_pip/set_parameters', req)
        assert not res.results[0].successful

        # kill -9 the left controller: its wheel must be stopped within 150 ms.  The stop
        # is timed on the sim's own sample stamps (host clock), not on arrival here: the
        # device loop reports the stamp of the sample at which its watchdog stopped the
        # motor, and writes that sample's drive at most command_wait_s after it.  (The
        # joint states cannot show it: after a kill -9, Fast DDS now and then stalls
        # the I/O node for about a second, and the node then skips the stale samples;
        # the device loop, in its own process, stops the motor all the same.)
        spin_until(executor, lambda: client.send(3.0) and len(client.joints) > 40, timeout_s=10)
        assert client.joints[-1][2] > 0.0
        procs['left'].send_signal(signal.SIGKILL)
        t_kill = time.time()
        procs['left'].wait(timeout=10)

        def stop_stamp():
            return int(client.io_status.get('left_watchdog_stop_stamp_ns', 0)) * 1e-9

        spin_until(executor, lambda: client.send(3.0) and stop_stamp() > t_kill, timeout_s=5)
        after = [(round(t - t_kill, 3), round(w, 3), round(u, 2)) for t, w, u in client.joints
                 if t > t_kill]
        stop_s = stop_stamp() + 0.015 - t_kill
        assert stop_s <= 0.150, f'stopped {1e3 * stop_s:.0f} ms after kill: {after}'
        # and the joint states agree: the drive is 0 once they come through
        spin_until(executor, lambda: client.send(3.0)
                   and any(t > t_kill + stop_s and u == 0.0 for t, _w, u in client.joints),
                   timeout_s=5)
        spin_until(executor, lambda: client.send(3.0) and client.joints[-1][1] < 0.01 * 3.0,
                   timeout_s=5)                                   # and the wheel comes to rest

        # SIGTERM the right controller: it publishes 0 before it exits, exit code 0.
        procs['right'].send_signal(signal.SIGTERM)
        assert procs['right'].wait(timeout=10) == 0
        spin_until(executor, lambda: client.commands['right'][-1][1] == 0.0, timeout_s=5)
        procs['sim'].send_signal(signal.SIGTERM)
        assert procs['sim'].wait(timeout=10) == 0
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
        for name, p in procs.items():
            out = p.stdout.read() if p.stdout else ''
            print(f'--- {name} (exit {p.returncode}) ---\n{out}')    # shown when the test fails
            assert 'Traceback' not in out, f'{name}:\n{out}'


def test_a_group_sigterm_is_a_normal_stop_for_rover_sim():
    """A SIGTERM to rover_sim's process group (which reaches its device process as well) is
    a normal stop: no '[ERROR] the device process ended', exit code 0."""
    import os

    from helpers import own_domain_env
    proc = subprocess.Popen([executable('pip_rover_sim', 'rover_sim'), '--ros-args',
                             '--params-file', CONFIG], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True,
                            env=own_domain_env(5))
    try:
        end = time.monotonic() + 30
        line = ''
        while 'real time at' not in line and time.monotonic() < end:
            line = proc.stdout.readline()
        time.sleep(0.5)
        os.killpg(proc.pid, signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    out = proc.stdout.read()
    assert 'ERROR' not in out and 'Traceback' not in out, out
