"""A mission without ROS: the graph's cores in the graph's lock step, in one loop.

``mission --headless`` and ``robustness`` (by default) run a mission here.  The loop
holds the same core objects the nodes hold, built from the same params file through
the same specs (:mod:`pip_rover_common.params`, so a bad value is refused the same
way), and calls them in the order the graph's stamps impose on a lock-step tick k:

1. the sim's device loop takes sample k (:class:`~pip_rover_hw.device_proc.DeviceLoop`
   over :class:`~.device.SimDevice`: its gates, its watchdog);
2. each wheel's controller takes its speed (a lock-step controller holds the sample
   until the reference stamped for it is in);
3. odometry integrates the joint states (rest detector, integrator, then the fusion's
   prediction), and then takes the sample's fix, if one is due (the sim sends it after
   the joint states);
4. the plan session takes sample k's pose (odometry's, or the fused one) and makes the
   references of sample k+1, which the controllers file (and a held sample is answered);
5. the commands stamped k go to the device loop, which actuates, and tick k+1 begins.

A wheel that enters or leaves standstill tells the session with that sample's stamp,
as its ``ClosedLoop`` message does.  The record is the one the mission's monitor
builds from the messages (:class:`~.mission_report.MissionLog`): every value that a
message carries goes through the same conversion (a yaw through its quaternion, the
obstacle's vertices through float32, the planned path's yaws through their
quaternions), and the plan's status through the message itself (built only if no newer
status replaces it in the record, as each does), so that
``mission.csv`` and the summary come out the same to the byte as the graph's in
process.  What only the graph has is left out: no bag, no
diagnostics, and no lock-step timeouts (there is no wall clock to wait on).

No rclpy: a test runs a mission with rclpy made unimportable.  The message packages
are plain Python here (the plan's status is built as a message, the finished one and
the last; the per-sample values and the path are not).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable

from pip_rover_common.fileio import node_parameters
from pip_rover_common.kinematics import Pose2D
from pip_rover_common.params import resolve
from pip_rover_hw.io_core import Tick
from pip_rover_planner.fusion import Fix
from pip_rover_planner.session import PoseUncertainty
from pip_rover_planner.tracking import pose_problem

from .device import EXTRA

#: The planner's fully qualified name, as its references name their source.
PLANNER = '/path_planner'
# HeadlessMission.tick unpacks the sim's extras in this order.
if EXTRA != ('x', 'y', 'yaw', 'true_left_rad_s', 'true_right_rad_s', 'applied_left',
             'applied_right', 'k', 'true_v', 'true_w'):
    raise ImportError(f'the sim\'s extras are {EXTRA}: HeadlessMission.tick unpacks another order')


def carried_yaw(yaw: float) -> float:
    """``yaw`` as a reader gets it back from a message's quaternion (0, 0, sin(yaw/2),
    cos(yaw/2)): :func:`~pip_rover_common.kinematics.quaternion_to_yaw` with its x and y
    terms, which are 0, written out (a test checks it against that function; ``+ 0.0``
    is its ``x y`` term, which makes a -0.0 product +0.0 as it does there)."""
    z, w = math.sin(yaw / 2.0), math.cos(yaw / 2.0)
    return math.atan2(2.0 * (w * z + 0.0), 1.0 - 2.0 * (z * z))


@dataclass
class HeadlessResult:
    log: Any                # the MissionLog
    metadata: dict[str, str]
    samples: int
    wall_time_s: float


class HeadlessMission:
    """The mission's cores for the params ``data`` (a params file's contents)."""

    def __init__(self, data: dict) -> None:
        from pip_rover_control.controller_spec import PARAMETERS as CONTROLLER
        from pip_rover_control.controller_spec import config_from_parameters as controller_config
        from pip_rover_control.wheel import WheelController
        from pip_rover_hw.device_proc import LOOP_PARAMETERS, DeviceLoop, loop_config
        from pip_rover_planner.fusion import PoseFusion
        from pip_rover_planner.odometry import OdometryIntegrator, RestDetector
        from pip_rover_planner.odometry_spec import PARAMETERS as ODOMETRY
        from pip_rover_planner.odometry_spec import setup_from_parameters
        from pip_rover_planner.planner_spec import PARAMETERS as PLANNER_SPEC
        from pip_rover_planner.planner_spec import config_from_parameters, tracking_from_parameters
        from pip_rover_planner.session import PlanSession

        from .device import SimDevice
        from .plant import SIDES, PoseFixSource
        from .sim_spec import PARAMETERS as SIM
        from .sim_spec import config_from_parameters as sim_config
        from .sim_spec import fix_config_from_parameters

        from .mission import node_renamed
        renamed = node_renamed()

        def values(node: str, spec) -> dict[str, Any]:
            return resolve(spec, node_parameters(data, node), node, renamed.get(node, ()),
                           warn=lambda m: print(f'{node}: warning: {m}', file=sys.stderr))

        self.sides = SIDES
        sim = values('rover_sim', LOOP_PARAMETERS + SIM)
        self.period_s = 1.0 / sim['sample_rate_hz']
        self.period_ns = int(round(self.period_s * 1e9))
        self.sim_config = sim_config(sim, self.period_s)
        fix_config = fix_config_from_parameters(sim)
        self.fixes = PoseFixSource(fix_config, self.period_s, self.sim_config.seed)
        self.fix_frame = sim['pose_fix.frame_id']
        device = SimDevice(self.sim_config)
        device.open()
        self.loop = DeviceLoop(loop_config(sim), device, t0_ns=self.period_ns)

        self.controllers = {}
        for side in SIDES:
            v = values(f'{side}_pip', CONTROLLER)
            self.controllers[side] = WheelController(controller_config(v), lock_step=True)

        odo = values('odometry', ODOMETRY)
        if list(odo['joint_names']) != list(sim['joint_names']):
            # The graph's odometry would take no sample: say so rather than run another graph.
            raise ValueError(f'odometry\'s joints {odo["joint_names"]} are '
                             f'not rover_sim\'s joint_names {list(sim["joint_names"])}: odometry '
                             'would hear no wheel speeds')
        os_ = setup_from_parameters(odo)
        self.odometry = OdometryIntegrator(os_.odometry)
        self.odometry.reset(os_.initial)
        self.rest = RestDetector(os_.rest_after_s, os_.sample_time_s)
        self.fusion = (PoseFusion(os_.fusion, os_.initial, self.odometry.noise)
                       if os_.fusion is not None else None)
        self.map_frame, self.odom_frame = odo['map_frame'], odo['odom_frame']
        self.takes_fixes = (self.fusion is not None and odo['fix_topic'] == 'sim/pose_fix'
                            and fix_config.every(self.period_s) > 0)

        pl = values('path_planner', PLANNER_SPEC)
        planning, origin, obstacle = config_from_parameters(pl)
        self.session = PlanSession(planning, origin, obstacle, tracking_from_parameters(pl))
        self.session.set_enabled(bool(pl['enabled']))
        self.frame_id = pl['frame_id']
        self.pose_topic = pl['pose_topic']

        from .mission_report import MissionLog
        self.log = MissionLog()
        self._standstill: dict[str, bool] = {}
        # Each controller's loop as its ClosedLoop says it at start (stamp 0).
        for side in SIDES:
            self._tell_loop(side, 0)
        self._flush()

    # --- the wheel loops, as their ClosedLoop messages say them -----------------------
    def _tell_loop(self, side: str, stamp_ns: int) -> None:
        r = self.controllers[side].loop_report()
        self.log.settling_samples[side] = r.settling_samples
        self.session.set_standstill(side, r.standstill, stamp_ns)
        self.session.set_wheel_loop(side, r.num, r.den, r.sample_time_s, r.max_speed_rad_s)
        self._standstill[side] = r.standstill

    def _commands(self, side: str, commands) -> None:
        """A controller's commands: to the device loop; a change of standstill to the
        session (and its news), at the stamp of the sample that made it."""
        c = self.controllers[side]
        if commands and c.take_noise_report():       # its ClosedLoop, before the commands
            self.odometry.noise.report(side, c.loop_report().speed_noise_std_rad_s,
                                       commands[-1].stamp_ns * 1e-9)
        for cmd in commands:
            self.loop.offer(side, cmd.u, cmd.stamp_ns)
        if commands and c.status.standstill != self._standstill[side]:
            self._standstill[side] = c.status.standstill
            self.session.set_standstill(side, bool(c.status.standstill), commands[-1].stamp_ns)
            self._flush()

    # --- the planner's messages out, as the log takes them ------------------------------
    def _flush(self) -> None:
        news = self.session.take_news()
        if news.plan:
            self._plan_out()
        if news.status or news.plan:
            self._status_out()

    def _stamp_ns(self) -> int:
        return self.session.stamp_ns or 0          # sim time before the first sample

    def _plan_out(self) -> None:
        from pip_rover_planner.messages import path_poses
        ns = self._stamp_ns()
        if ns == 0:
            return
        # The poses as the path message carries them (a yaw through its quaternion),
        # without building its ~400 PoseStamped (which costs more than the mission's
        # planning does).
        self.log.take_path(ns, [(p.x, p.y, carried_yaw(p.yaw))
                                for p in path_poses(self.session.expected_path)])

    def _status_out(self) -> None:
        from pip_rover_planner.messages import session_status_fields
        fields = session_status_fields(self.session, self.frame_id, self._stamp_ns())
        if fields['finished']:
            self.log.feed('/plan/status', _status_message(fields))
        else:                                   # built only if no newer status replaces it
            self.log.defer_status(lambda: _status_message(fields))

    # --- one tick -----------------------------------------------------------------------
    def tick(self, k: int) -> None:
        sample = self.loop.sample(Tick(k=k, deadline=0.0, lateness=0.0, missed=0))
        stamp = sample.stamp_ns
        tx, ty, tyaw, _, _, applied_l, applied_r, k_sim, true_v, true_w = sample.extra  # EXTRA
        log = self.log
        speeds = tuple(sample.speeds)
        drive = (applied_l, applied_r)
        # The record: the sim's ground truth and joint states.
        log.truth = (tx, ty, carried_yaw(tyaw), true_v, true_w)
        log.truth_rows[stamp] = log.truth
        log.last_stamp = max(log.last_stamp, stamp)
        if log.first_stamp is None:
            log.first_stamp = stamp
        log.joint_rows[stamp] = (speeds[0], speeds[1], drive[0], drive[1])
        # The controllers take their speeds.
        for side, y in zip(self.sides, speeds, strict=True):
            self._commands(side, self.controllers[side].on_sample(y, stamp, stamp))
        # Odometry: the joint states, then the sample's fix.
        t = stamp * 1e-9
        wl, wr = self.rest(speeds[0], speeds[1], drive)
        odo = self.odometry
        rejected = odo.rejected
        pose = odo.update(wl, wr, t)
        log.odom_rows[stamp] = row = (pose.x, pose.y, carried_yaw(pose.yaw))
        # The pose's (x, y, yaw) covariance as the planner takes it from the message's 6 x 6
        # (the same values: PoseUncertainty.of reads that block back), without the 6 x 6.
        planner_pose = ((Pose2D(*row), odo.covariance().copy(), self.odom_frame)
                        if self.pose_topic == 'odom' else None)
        var_w = odo.twist_variance()[1]             # both pose messages carry odometry's twist
        if self.fusion is not None:
            if odo.rejected == rejected:
                self.fusion.predict(t, wl, wr)
            fused = self.fusion.pose
            log.fused_rows[stamp] = row = (fused.x, fused.y, carried_yaw(fused.yaw))
            if self.pose_topic == 'pose':
                planner_pose = (Pose2D(*row), self.fusion.P[:3, :3].copy(), self.map_frame)
        if self.takes_fixes:
            self._fix(int(k_sim), Pose2D(tx, ty, tyaw), stamp)
        # The planner: sample k's pose makes the references of sample k+1.
        if planner_pose is None:
            refs = self.session.on_sample(stamp, None, f'no publisher of {self.pose_topic}')
        else:
            p, cov, frame = planner_pose
            refs = self.session.on_sample(
                stamp, p, pose_problem(p, cov, frame, self.frame_id, 0.0, math.inf),
                PoseUncertainty(cov, var_w))
        if refs is not None:
            log.ref_rows[refs.stamp_ns] = (refs.omega_left, refs.omega_right)
            log.plan_rows[refs.stamp_ns] = refs.plan
            for side, w, stop in (('left', refs.omega_left, refs.stop[0]),
                                  ('right', refs.omega_right, refs.stop[1])):
                self._commands(side, self.controllers[side].on_reference(
                    w, refs.stamp_ns, stamp, PLANNER, stop))
        self._flush()
        if not self.loop.answered:
            raise RuntimeError(f'sample {k}: a controller did not answer (its reference for '
                               'this sample never came): the lock step cannot go on')
        self.loop.actuate(k)

    def _fix(self, k: int, truth: Pose2D, stamp_ns: int) -> None:
        """The sim's fixes out at sample ``k``; odometry takes each as its message gives it
        (the yaw through its quaternion; another frame refused, as a bad covariance)."""
        for fix_stamp, pose, covariance in self.fixes.step(k, truth, stamp_ns):
            if self.fix_frame != self.map_frame:
                continue
            try:
                fix = Fix.from_pose_covariance(fix_stamp * 1e-9, Pose2D(pose.x, pose.y,
                                                                         carried_yaw(pose.yaw)),
                                               covariance)
            except ValueError:
                continue
            self.fusion.add_fix(fix)


def _status_message(fields: dict):
    """The PlanStatus of ``fields`` (:func:`~pip_rover_planner.messages.session_status_fields`)
    as a reader gets it: the obstacle's vertices through geometry_msgs/Point32's float32."""
    import numpy as np

    from pip_rover_planner.messages import plan_status
    msg = plan_status(**fields)
    for point in msg.obstacle.points:
        point.x, point.y = float(np.float32(point.x)), float(np.float32(point.y))
    return msg


def run_headless(data: dict, *, config: str, max_sim_time: float | None = None,
                 progress: Callable[[Any, float], None] | None = None,
                 wall_timeout_s: float = math.inf) -> HeadlessResult:
    """Run the mission of the params ``data`` to its end (the plan finished, or
    ``max_sim_time`` of sim time) and return its record, as :func:`.mission.run_mission`
    gathers it.  ValueError (one line) for a configuration the nodes would refuse;
    RuntimeError if it has not finished after ``wall_timeout_s``."""
    from .mission_report import mission_metadata
    t_start = time.monotonic()
    m = HeadlessMission(data)
    log = m.log
    ended, end_stamp = 'at rest', None
    k = 0
    last_print = t_start
    while True:
        m.tick(k)
        k += 1
        if max_sim_time is not None and log.sim_time_s >= max_sim_time:
            ended = 'max sim time'
            end_stamp = log.first_stamp + int(round(max_sim_time * 1e9))
            break
        if log.at_rest():
            end_stamp = log.finished_stamp
            while log.last_stamp < end_stamp:    # the sample it names may be the next one
                m.tick(k)
                k += 1
            break
        if k % 200 == 0:
            now = time.monotonic()
            if now - t_start > wall_timeout_s:
                raise RuntimeError(f'not finished after {wall_timeout_s:g} s of wall time '
                                   f'({log.sim_time_s:.1f} s of sim time)')
            if progress is not None and now - last_print >= 0.5:
                last_print = now
                progress(log, now - t_start)
    wall = time.monotonic() - t_start
    metadata = mission_metadata(params=data, config=config, ended=ended, end_stamp_ns=end_stamp,
                                wall_time_s=wall, fast=True)
    log.lock_step_timeouts = 0
    return HeadlessResult(log=log, metadata=metadata, samples=k, wall_time_s=wall)
