"""The mission's record, summary and figures (numpy and matplotlib, no rclpy).

One row per sample k holds the values in force at that sample: true pose and
twist, odometry pose, both references, speeds and commands.  The record is
built by :class:`MissionLog` from the graph's messages, live in the mission or
read back from its bag; ``mission_report BAG.mcap`` does the second and writes
the same summary.json, mission.csv and figures as the mission did.
"""

from __future__ import annotations

import itertools
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import yaml

from pip_rover_common.fileio import atomic_open, node_parameters
from pip_rover_common.kinematics import DriveGeometry, body_velocity, quaternion_to_yaw, wrap_angle
from pip_rover_planner.planner import Obstacle

from .plant import SIDES

COLUMNS = ('t', 'true_x', 'true_y', 'true_yaw', 'true_v', 'true_w', 'odom_x', 'odom_y',
           'odom_yaw', 'ref_left', 'ref_right', 'speed_left', 'speed_right', 'cmd_left',
           'cmd_right', 'plan_x', 'plan_y', 'plan_yaw', 'plan_v', 'plan_w')
SUMMARY_KEYS = ('final_position_error_m', 'final_heading_error_deg', 'true_final_position_error_m',
                'true_final_heading_error_deg', 'min_obstacle_clearance_m', 'settling_samples',
                'wheel_speed_iae', 'peak_command', 'saturation_count', 'wall_time_s',
                'real_time_factor', 'ended', 'lock_step_timeouts', 'config',
                'cross_track_error_max_m', 'cross_track_error_rms_m', 'goal_reached',
                'tracking_mode', 'fused_final_position_error_m', 'fused_final_heading_error_deg',
                'stop_reason')


@dataclass
class MissionRecord:
    rows: np.ndarray                         # N x len(COLUMNS)
    plan_status: dict[str, Any]
    planned_path: np.ndarray                 # M x 3
    sample_time_s: float
    geometry: DriveGeometry
    #: When the last planned path took over (s on the record's clock ``t``).
    planned_path_since_s: float = 0.0

    def col(self, name: str) -> np.ndarray:
        return self.rows[:, COLUMNS.index(name)]


#: The topics a mission's record is built from (as recorded: full names), with their types.
LOG_TOPICS = {
    '/sim/ground_truth': 'nav_msgs/msg/Odometry',
    '/joint_states': 'sensor_msgs/msg/JointState',
    '/odom': 'nav_msgs/msg/Odometry',
    '/pose': 'nav_msgs/msg/Odometry',
    '/plan/wheel_reference': 'sensor_msgs/msg/JointState',
    '/plan/sample': 'pip_rover_interfaces/msg/PlanSample',
    '/plan/status': 'pip_rover_interfaces/msg/PlanStatus',
    '/planned_path': 'nav_msgs/msg/Path',
    '/wheel/left/closed_loop': 'pip_rover_interfaces/msg/ClosedLoop',
    '/wheel/right/closed_loop': 'pip_rover_interfaces/msg/ClosedLoop',
    '/sim/lock_step': 'pip_rover_interfaces/msg/LockStep',
}
#: The bag's metadata record of the mission: what its summary needs beyond the messages.
MISSION_METADATA = 'pip_rover_mission'
#: How a mission ended whose bag ends before it did (``mission_report --recover``).
CUT_SHORT = 'cut short (the bag ends before the mission did)'


def _ns(stamp) -> int:
    # pip_rover_common.msgs.stamp_to_ns, which this module cannot import and stay free of
    # rclpy (msgs loads the message packages, and they load rclpy).
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class MissionLog:
    """What the mission's messages say, gathered by stamp (like ``ros2 topic echo``).

    Everything it takes is stamped (ground truth, joint states with the applied drive
    as effort, odometry, the fused pose, the planner's stamped references), so it is
    joined by stamp afterwards, whatever order the messages came in; the latched plan
    and the status messages (the plan's, the wheel loops', the lock step's) are kept
    as last heard.  Fed message by message
    (:meth:`feed`), live or from a bag, with the messages of :data:`LOG_TOPICS`.
    """

    def __init__(self) -> None:
        self.truth_rows: dict[int, tuple] = {}
        self.joint_rows: dict[int, tuple] = {}
        self.odom_rows: dict[int, tuple] = {}
        self.ref_rows: dict[int, tuple] = {}
        self.plan_rows: dict[int, tuple] = {}    # the plan at the sample: x, y, yaw, v, w
        self.fused_rows: dict[int, tuple[float, float, float]] = {}
        self.truth = (0.0, 0.0, 0.0, 0.0, 0.0)
        self.last_stamp = 0
        self.first_stamp: int | None = None
        self._plan_status: dict | None = None
        self._deferred_status: Callable[[], Any] | None = None
        self.planned_path = np.zeros((0, 3))
        self.planned_path_stamp = 0                # the sample the last path starts at
        self.finished_stamp: int | None = None
        self.settling_samples: dict[str, int] = {}
        self.lock_step_timeouts: int | None = None
        self.lock_step_ticks: list[tuple[int, int]] = []       # (tick, timeouts) as reported
        self.handlers: dict[str, Callable[[Any], None]] = {
            '/sim/ground_truth': self._on_truth, '/joint_states': self._on_joints,
            '/odom': self._on_odom, '/pose': self._on_fused,
            '/plan/wheel_reference': self._on_ref, '/plan/sample': self._on_plan_sample,
            '/plan/status': self._on_status,
            '/planned_path': self._on_path,
            '/wheel/left/closed_loop': self._on_loop, '/wheel/right/closed_loop': self._on_loop,
            '/sim/lock_step': self._on_lock_step}
        assert set(self.handlers) == set(LOG_TOPICS)

    def feed(self, topic: str, msg: Any) -> None:
        self.handlers[topic](msg)

    def defer_status(self, make: Callable[[], Any]) -> None:
        """A plan status that is not finished, whose message ``make()`` builds: each status
        replaces the last in the record, so it is built only if none comes after it
        (headless: a status's message costs several times a sample's tracking, and they
        come at 1 Hz)."""
        self._deferred_status = make

    @property
    def plan_status(self) -> dict | None:
        """The last plan status, as :func:`plan_status_dict` gives it."""
        if self._deferred_status is not None:
            make, self._deferred_status = self._deferred_status, None
            self._plan_status = plan_status_dict(make())
        return self._plan_status

    @plan_status.setter
    def plan_status(self, value: dict | None) -> None:
        self._deferred_status = None
        self._plan_status = value

    def _on_joints(self, msg) -> None:
        if len(msg.velocity) >= 2:
            eff = tuple(msg.effort[:2]) if len(msg.effort) >= 2 else (math.nan, math.nan)
            self.joint_rows[_ns(msg.header.stamp)] = (msg.velocity[0], msg.velocity[1], *eff)

    def _on_ref(self, msg) -> None:
        self.ref_rows[_ns(msg.header.stamp)] = (msg.velocity[0], msg.velocity[1])

    def _on_plan_sample(self, msg) -> None:
        self.plan_rows[_ns(msg.header.stamp)] = (msg.x, msg.y, msg.yaw, msg.v, msg.w)

    def _on_odom(self, msg) -> None:
        p = msg.pose.pose
        self.odom_rows[_ns(msg.header.stamp)] = (p.position.x, p.position.y,
                                                 quaternion_to_yaw(p.orientation))

    def _on_fused(self, msg) -> None:
        p = msg.pose.pose
        self.fused_rows[_ns(msg.header.stamp)] = (p.position.x, p.position.y,
                                                 quaternion_to_yaw(p.orientation))

    def _on_truth(self, msg) -> None:
        p = msg.pose.pose
        self.truth = (p.position.x, p.position.y, quaternion_to_yaw(p.orientation),
                      msg.twist.twist.linear.x, msg.twist.twist.angular.z)
        ns = _ns(msg.header.stamp)
        self.truth_rows[ns] = self.truth
        self.last_stamp = max(self.last_stamp, ns)
        if self.first_stamp is None:
            self.first_stamp = ns

    def _on_status(self, msg) -> None:
        self._deferred_status = None
        self._plan_status = plan_status_dict(msg)
        if msg.finished and self.finished_stamp is None:
            self.finished_stamp = _ns(msg.header.stamp)

    def _on_path(self, msg) -> None:
        self.take_path(_ns(msg.header.stamp), [
            (p.pose.position.x, p.pose.position.y, quaternion_to_yaw(p.pose.orientation))
            for p in msg.poses])

    def take_path(self, stamp_ns: int, poses: Sequence[tuple[float, float, float]]) -> None:
        """The planned path from sample ``stamp_ns`` on: its poses (x, y, yaw) as a reader
        of ``planned_path`` gets them."""
        self.planned_path_stamp = stamp_ns
        self.planned_path = np.array(poses, dtype=float).reshape(-1, 3)

    def _on_loop(self, msg) -> None:
        self.settling_samples[msg.wheel] = int(msg.settling_samples)

    def _on_lock_step(self, msg) -> None:
        self.lock_step_timeouts = int(msg.timeouts)
        self.lock_step_ticks.append((int(msg.tick), int(msg.timeouts)))

    def lock_step_stalled(self, in_a_row: int) -> bool:
        """The last ``in_a_row`` ticks each went on without their commands: the lock step
        is not progressing (a controller waits for references no node sends, or is gone)."""
        t = self.lock_step_ticks[-in_a_row:]
        return (len(t) == in_a_row and t[-1][1] - t[0][1] == in_a_row - 1
                and t[-1][0] - t[0][0] == in_a_row - 1 and t[0][1] > 0)

    def at_rest(self) -> bool:
        """The planner says finished: its references are 0 for good and both controllers
        have reported standstill since (their state, not a threshold on noisy speeds); at
        the sample :attr:`finished_stamp`."""
        return self.finished_stamp is not None

    def complete(self, stamp: int | None, fast: bool) -> bool:
        """Every recorded signal has come up to the sample ``stamp`` (each topic arrives in
        order, so the last one means all before it), and each node's status (the plan's,
        both wheel loops' and, in fast mode, the lock step's)."""
        reports = (self.plan_status is not None and set(self.settling_samples) == set(SIDES)
                   and (self.lock_step_timeouts is not None or not fast))
        if stamp is None:
            return reports
        # The fused pose too, once it comes (with fixes): /pose is a topic of its own, which
        # DDS does not order against /odom, and the summary reads it at the end.
        return (reports and stamp in self.joint_rows and stamp in self.odom_rows
                and (not self.fused_rows or stamp in self.fused_rows)
                and max(self.ref_rows, default=-1) >= stamp)

    @property
    def sim_time_s(self) -> float:
        return 0.0 if self.first_stamp is None else (self.last_stamp - self.first_stamp) * 1e-9

    def lost_samples(self, until_ns: int | None, period_ns: int) -> int:
        """Samples up to ``until_ns`` the record lacks: ticks missing from the ground truth
        between its first and its last, and ticks whose joint states did not come (in fast
        mode the sim publishes both every tick, so any is a message the recorder lost)."""
        stamps = sorted(t for t in self.truth_rows if until_ns is None or t <= until_ns)
        if len(stamps) < 2:
            return 0
        ticks = round((stamps[-1] - stamps[0]) / period_ns) + 1
        return ticks - len(stamps) + sum(1 for t in stamps if t not in self.joint_rows)

    def fused(self, until_ns: int | None = None) -> tuple[float, float, float] | None:
        """The newest fused pose stamped at or before ``until_ns`` (None without fixes)."""
        stamps = [t for t in self.fused_rows if until_ns is None or t <= until_ns]
        return self.fused_rows[max(stamps)] if stamps else None

    def rows(self, until_ns: int | None = None) -> np.ndarray:
        """One row per ground-truth sample, the other signals joined by stamp.

        Odometry and joint states share the sample's stamp; the command of sample k
        is the effort reported with sample k + 1; the reference, and the plan, are the
        ones stamped for the sample (the latest at or before it, where one is missing;
        NaN for the plan before its first sample).
        """
        stamps = sorted(t for t in self.truth_rows if until_ns is None or t <= until_ns)
        ref_t = sorted(self.ref_rows)
        plan_t = sorted(self.plan_rows)
        # Each sample's latest reference and plan at or before it: one search for all.
        at = np.array(stamps, dtype=np.int64)
        ref_j = (np.searchsorted(np.array(ref_t, dtype=np.int64), at, side='right') - 1).tolist()
        plan_j = (np.searchsorted(np.array(plan_t, dtype=np.int64), at, side='right')
                  - 1).tolist()
        out = []
        nan3 = (math.nan,) * 3
        nan5 = (math.nan,) * 5
        for i, ns in enumerate(stamps):
            j, jp = ref_j[i], plan_j[i]
            ref = self.ref_rows[ref_t[j]] if j >= 0 else (0.0, 0.0)
            plan = self.plan_rows[plan_t[jp]] if jp >= 0 else nan5
            js = self.joint_rows.get(ns, (math.nan,) * 4)
            nxt = self.joint_rows.get(stamps[i + 1]) if i + 1 < len(stamps) else None
            cmd = nxt[2:4] if nxt else (math.nan, math.nan)
            out.append([(ns - stamps[0]) * 1e-9, *self.truth_rows[ns], *self.odom_rows.get(ns, nan3),
                        *ref, js[0], js[1], *cmd, *plan])
        return np.array(out)


def _pose(p) -> list[float]:
    return [p.position.x, p.position.y, quaternion_to_yaw(p.orientation)]


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def plan_status_dict(msg) -> dict[str, Any]:
    """A ``pip_rover_interfaces/PlanStatus`` as the plain values the report uses (None
    where the message says NaN, or unknown)."""
    goal = {-1: None, 0: False, 1: True}[int(msg.goal_reached)]
    return {
        'plan_id': int(msg.plan_id), 'status': msg.kind, 'message': msg.message,
        'start': _pose(msg.start), 'start_source': msg.start_source,
        'goal': _pose(msg.goal), 'end_pose': _pose(msg.end), 'length_m': float(msg.length_m),
        'duration_s': float(msg.duration_s), 'samples': int(msg.samples),
        'obstacle': [[p.x, p.y] for p in msg.obstacle.points] or None,
        'rover_half_width_m': float(msg.rover_half_width_m),
        'clearance_m': float(msg.clearance_m), 'min_clearance_m': _num(msg.min_clearance_m),
        'expected_min_clearance_m': _num(msg.expected_min_clearance_m),
        'tracking': {'mode': msg.tracking_mode, 'phase': msg.phase, 'weight': float(msg.weight),
                     'pose_problem': msg.pose_problem,
                     'cross_track_m': _num(msg.cross_track_m),
                     'max_cross_track_m': float(msg.max_cross_track_m),
                     'replans': int(msg.replans), 'goal_reached': goal,
                     'stop_reason': msg.stop_reason},
        'finished': bool(msg.finished),
        'pose_wait_timeouts': int(msg.pose_wait_timeouts),
    }


def param(data: dict, node: str, name: str):
    """A mission node's parameter from a params file's contents, else its spec's default
    (never a default of its own)."""
    from pip_rover_common.params import resolve

    from .mission import node_renamed, node_specs
    values = resolve(node_specs()[node], node_parameters(data, node), node,
                     node_renamed().get(node, ()), warn=lambda _message: None)
    return values[name]


def mission_metadata(*, params: dict, config: str, ended: str, end_stamp_ns: int | None,
                     wall_time_s: float | None, fast: bool) -> dict[str, str]:
    """The bag's :data:`MISSION_METADATA` record: the params every node had, and how the
    run went (what :func:`report` needs beyond the messages).  The mission writes it as
    it starts, ``ended`` empty and no wall time, and again when it ends."""
    return {'params': yaml.safe_dump(params, sort_keys=False), 'config': config, 'ended': ended,
            'end_stamp_ns': '' if end_stamp_ns is None else str(end_stamp_ns),
            'wall_time_s': '' if wall_time_s is None else repr(float(wall_time_s)),
            'fast': 'true' if fast else 'false'}


def report(log: MissionLog, meta: dict[str, str]) -> tuple[MissionRecord, dict[str, Any]]:
    """The mission's record and summary from its messages and its metadata record (the
    one way, live and from a bag).  ValueError if the messages are too few to say."""
    data = yaml.safe_load(meta['params'])
    fast = meta['fast'] == 'true'
    end_stamp = int(meta['end_stamp_ns']) if meta['end_stamp_ns'] else None
    rows = trim_idle_tail(log.rows(until_ns=end_stamp))
    if log.plan_status is None or len(rows) < 2 or set(log.settling_samples) != set(SIDES):
        raise ValueError('the mission recorded too little')
    rate_hz = param(data, 'rover_sim', 'sample_rate_hz')
    lost = log.lost_samples(end_stamp, round(1e9 / rate_hz)) if fast else 0
    if lost:
        raise ValueError(f'the recorder lost the messages of {lost} samples (it fell behind the '
                         'lock step), so the record would have gaps')
    geometry = DriveGeometry(param(data, 'rover_sim', 'wheel_radius_m'),
                             param(data, 'rover_sim', 'track_m'))
    since = (0.0 if log.first_stamp is None
             else max(0.0, (log.planned_path_stamp - log.first_stamp) * 1e-9))
    rec = MissionRecord(rows=rows, plan_status=log.plan_status, planned_path=log.planned_path,
                        sample_time_s=1.0 / rate_hz,
                        geometry=geometry, planned_path_since_s=since)
    limits = {s: (param(data, f'{s}_pip', 'limits.u_min'),
                  param(data, f'{s}_pip', 'limits.u_max')) for s in SIDES}
    # Ticks that went on without a command (rover_sim) or without their pose (the planner).
    timeouts = (log.lock_step_timeouts + log.plan_status['pose_wait_timeouts']
                if fast and log.lock_step_timeouts is not None else None)
    tolerance = (param(data, 'path_planner', 'tracking.xy_goal_tolerance_m'),
                 param(data, 'path_planner', 'tracking.yaw_goal_tolerance_rad'))
    summary = summarize(rec, settling_samples=log.settling_samples, limits=limits,
                        goal_tolerance=tolerance,
                        wall_time_s=float(meta['wall_time_s']) if meta['wall_time_s'] else None,
                        fused=log.fused(end_stamp), config=meta['config'],
                        ended=meta['ended'] or CUT_SHORT, lock_step_timeouts=timeouts)
    assert tuple(summary) == SUMMARY_KEYS
    return rec, summary


def trim_idle_tail(rows: np.ndarray, *, keep: int = 20, eps: float = 1e-4) -> np.ndarray:
    """Drop the samples after the rover came to rest for good (the sim keeps stepping
    while the recorder catches up), keeping ``keep`` samples of rest."""
    moving = (np.abs(rows[:, COLUMNS.index('true_v')]) > eps) \
        | (np.abs(rows[:, COLUMNS.index('true_w')]) > eps) \
        | (np.abs(rows[:, COLUMNS.index('ref_left')]) > 0) | (np.abs(rows[:, COLUMNS.index('ref_right')]) > 0)
    last = int(np.flatnonzero(moving)[-1]) if moving.any() else 0
    return rows[: min(rows.shape[0], last + 1 + keep)]


def summarize(rec: MissionRecord, *, settling_samples: dict[str, int],
              limits: dict[str, tuple[float, float]], wall_time_s: float | None,
              config: str, goal_tolerance: tuple[float, float],
              ended: str = 'at rest', lock_step_timeouts: int | None = None,
              fused: tuple[float, float, float] | None = None) -> dict[str, Any]:
    """The summary.json of the mission (exactly ``SUMMARY_KEYS``).

    ``ended`` says how the run ended: ``'at rest'`` (the plan finished and the
    rover stopped), ``'max sim time'`` (cut short by ``--max-sim-time``) or
    :data:`CUT_SHORT` (the bag ends before the mission did; its wall time is None).
    ``lock_step_timeouts`` is rover_sim's count of ticks that went on without a
    command (fast mode; None in real time): a run with any is not reproducible.

    ``saturation_count`` counts wheel-samples whose command sat on an actuator
    limit while the wheel was asked to move (at rest, 0 % is no saturation).
    ``settling_samples`` is each running loop's 2 % step settling, as its
    controller reports it.  ``fused`` is the final fused pose (odometry with pose
    fixes), whose errors against the goal are reported like the odometry's (None
    without fixes).  ``cross_track_error_*`` are the true pose's distances to the
    planned path in force at the end, from when it took over.  ``goal_reached`` says whether the rover's own final pose estimate
    (fused if there are fixes, else odometry's) is within ``goal_tolerance`` (metres,
    radians: the planner's) of the goal, as the reported errors are; the true errors say
    how far the rover really is.  ``tracking_mode`` is the planner's.  ``stop_reason``
    is '' for a mission that ran its plan to the goal; otherwise why the rover stopped
    short (a stop plan before an obstacle it could not pass, or a stop of the tracker),
    and the errors are then against where it meant to stop.
    """
    # The goal: where the plan is meant to end (its references end short of it when they
    # are trimmed for the wheel loops' lag).
    end = rec.plan_status.get('goal') or rec.plan_status['end_pose']

    def errors(prefix: str) -> tuple[float, float]:
        ok = np.flatnonzero(np.isfinite(rec.col(f'{prefix}_x')))
        i = int(ok[-1])
        x, y, yaw = rec.col(f'{prefix}_x')[i], rec.col(f'{prefix}_y')[i], rec.col(f'{prefix}_yaw')[i]
        return (float(math.hypot(x - end[0], y - end[1])),
                float(abs(math.degrees(wrap_angle(yaw - end[2])))))

    pos, head = errors('odom')
    tpos, thead = errors('true')
    fpos, fhead = ((None, None) if fused is None else
                   (float(math.hypot(fused[0] - end[0], fused[1] - end[1])),
                    float(abs(math.degrees(wrap_angle(fused[2] - end[2]))))))
    own_pos, own_head = (pos, head) if fused is None else (fpos, fhead)
    clearance = None
    if rec.plan_status.get('obstacle'):
        obs = Obstacle(tuple(tuple(v) for v in rec.plan_status['obstacle']))
        pts = np.column_stack([rec.col('true_x'), rec.col('true_y')])
        clearance = float(obs.distance(pts).min() - rec.plan_status['rover_half_width_m'])
    # Against the last plan, from when it took over (a replan starts it where the rover is).
    after = rec.col('t') >= rec.planned_path_since_s - 1e-9
    cross = cross_track(np.column_stack([rec.col('true_x'), rec.col('true_y')])[after],
                        rec.planned_path[:, :2]) if rec.planned_path.shape[0] >= 2 else None
    tracking = rec.plan_status.get('tracking') or {}
    T = rec.sample_time_s
    iae = {s: float(np.nansum(np.abs(rec.col(f'ref_{s}') - rec.col(f'speed_{s}'))) * T)
           for s in ('left', 'right')}
    sim_time = rec.rows.shape[0] * T
    saturated = 0
    for s in ('left', 'right'):
        u, r = rec.col(f'cmd_{s}'), rec.col(f'ref_{s}')
        lo, hi = limits[s]
        saturated += int(np.sum((u >= hi) | ((u <= lo) & (np.abs(r) > 0))))
    return {
        'final_position_error_m': pos,
        'final_heading_error_deg': head,
        'true_final_position_error_m': tpos,
        'true_final_heading_error_deg': thead,
        'min_obstacle_clearance_m': clearance,
        'settling_samples': {s: settling_samples[s] for s in SIDES},
        'wheel_speed_iae': iae,
        'peak_command': float(np.nanmax(np.r_[rec.col('cmd_left'), rec.col('cmd_right')])),
        'saturation_count': saturated,
        'wall_time_s': None if wall_time_s is None else float(wall_time_s),
        'real_time_factor': (float(sim_time / wall_time_s) if wall_time_s is not None
                             and wall_time_s > 0 else None),
        'ended': ended,
        'lock_step_timeouts': lock_step_timeouts,
        'config': config,
        'cross_track_error_max_m': None if cross is None else float(np.max(cross)),
        'cross_track_error_rms_m': None if cross is None else float(np.sqrt(np.mean(cross ** 2))),
        'goal_reached': bool(own_pos <= goal_tolerance[0]
                             and math.radians(own_head) <= goal_tolerance[1]),
        'tracking_mode': tracking.get('mode'),
        'fused_final_position_error_m': fpos,
        'fused_final_heading_error_deg': fhead,
        'stop_reason': stop_reason(rec.plan_status),
    }


def stop_reason(plan_status: Mapping[str, Any]) -> str:
    """Why the mission stopped short of its goal ('' if it did not), from the planner's
    last status: the tracker's stop, or a plan that stops before the obstacle."""
    why = (plan_status.get('tracking') or {}).get('stop_reason') or ''
    if not why and plan_status.get('status') == 'stop':
        why = plan_status.get('message') or 'a plan that stops before the obstacle'
    return why


def cross_track(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Each point's distance to the polyline ``path`` (the true rover against its plan).

    Only the segments that can be nearest are measured: a segment whose midpoint is
    within ``U + h`` of the point, where ``U`` is the point's distance to the segment of
    its nearest midpoint (scipy's k-d tree finds both) and ``h`` the longest half
    segment.  The nearest segment is among them (its midpoint is within its distance
    plus its half length), so the least of their distances is the least of all, and
    each distance is the same arithmetic as every pair's would be (the same value to the
    bit): a few segments a point rather than the path's hundreds."""
    from scipy.spatial import cKDTree
    ax, ay = path[:-1, 0], path[:-1, 1]
    bx, by = path[1:, 0] - ax, path[1:, 1] - ay
    denom = np.maximum(bx * bx + by * by, 1e-300)
    n = points.shape[0]
    out = np.empty(n)
    if n == 0:
        return out
    tree = cKDTree(np.column_stack([ax + 0.5 * bx, ay + 0.5 * by]))
    _, nearest = tree.query(points)
    reach = np.sqrt(_squares_to_segments(points, np.arange(n), nearest, ax, ay, bx, by, denom))
    reach += 0.5 * float(np.sqrt(bx * bx + by * by).max())
    reach += 1e-9 * (1.0 + reach)              # rounding: never short of the nearest
    for i in range(0, n, 512):                 # blocks: bounded memory for far points
        near = tree.query_ball_point(points[i:i + 512], reach[i:i + 512])
        counts = np.fromiter(map(len, near), np.intp, len(near))
        segments = np.fromiter(itertools.chain.from_iterable(near), np.intp, int(counts.sum()))
        of = np.repeat(np.arange(i, i + len(near)), counts)
        starts = np.zeros(len(near), dtype=np.intp)
        np.cumsum(counts[:-1], out=starts[1:])
        out[i:i + 512] = np.sqrt(np.minimum.reduceat(
            _squares_to_segments(points, of, segments, ax, ay, bx, by, denom), starts))
    return out


def _squares_to_segments(points: np.ndarray, of: np.ndarray, segments: np.ndarray,
                         ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray,
                         denom: np.ndarray) -> np.ndarray:
    """The squared distance from each ``points[of]`` to its segment ``segments`` (from
    ``(ax, ay)`` along ``(bx, by)``, ``denom`` its squared length), pair by pair, in
    place: the nearest point of the segment, and the square of the distance to it."""
    qx, qy = points[of, 0], points[of, 1]
    ax, ay, bx, by = ax[segments], ay[segments], bx[segments], by[segments]
    t = (qx - ax) * bx
    t += (qy - ay) * by
    t /= denom[segments]
    np.clip(t, 0.0, 1.0, out=t)
    dx, dy = t * bx, t * by                       # the nearest point, less the vertex
    dx += ax
    dy += ay
    np.subtract(qx, dx, out=dx)
    np.subtract(qy, dy, out=dy)
    dx *= dx
    dy *= dy
    dx += dy
    return dx


def table(summary: dict[str, Any]) -> str:
    def fmt(v: Any) -> str:
        if isinstance(v, dict):
            return ', '.join(f'{k} {fmt(x)}' for k, x in v.items())
        if isinstance(v, float):
            return f'{v:.4g}'
        return str(v)
    width = max(len(k) for k in summary)
    return '\n'.join(f'  {k:<{width}}  {fmt(v)}' for k, v in summary.items())


def write_outputs(out: Path, rec: MissionRecord, summary: dict[str, Any]) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    with atomic_open(out / 'summary.json') as fh:
        json.dump(summary, fh, indent=2)
    with atomic_open(out / 'mission.csv') as fh:
        fh.write(','.join(COLUMNS) + '\n')
        np.savetxt(fh, rec.rows, delimiter=',', fmt='%.9g')
    files = [out / 'summary.json', out / 'mission.csv']
    files += plot_all(out, rec)
    return files


def plan_velocity(rec: MissionRecord) -> tuple[np.ndarray, np.ndarray]:
    """The plan's velocity at each sample resolved in the world frame, ``(V_x, V_y)``."""
    v, yaw = rec.col('plan_v'), rec.col('plan_yaw')
    return v * np.cos(yaw), v * np.sin(yaw)


def true_velocity(rec: MissionRecord) -> tuple[np.ndarray, np.ndarray]:
    """The rover's true velocity at each sample resolved in the world frame."""
    v, yaw = rec.col('true_v'), rec.col('true_yaw')
    return v * np.cos(yaw), v * np.sin(yaw)


def plot_all(out: Path, rec: MissionRecord) -> list[Path]:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    t = rec.col('t')
    paths = []
    # Figure 11: planned against achieved trajectory, with the obstacle.
    fig, ax = plt.subplots(figsize=(10, 4.5))
    pp = rec.planned_path
    ax.plot(rec.col('plan_x'), rec.col('plan_y'), 'k--', lw=1.2, label='planned')
    ax.plot(pp[:, 0], pp[:, 1], '0.5', lw=0.8, ls=(0, (1, 2)),
            label='expected (the wheel loops\' lag)')
    ax.plot(rec.col('true_x'), rec.col('true_y'), 'C0', lw=1.5, label='achieved (ground truth)')
    ax.plot(rec.col('odom_x'), rec.col('odom_y'), 'C1:', lw=1.5, label='rebuilt by odometry')
    if rec.plan_status.get('obstacle'):
        ax.add_patch(Polygon(np.asarray(rec.plan_status['obstacle']), closed=True, color='0.6',
                             alpha=0.7, label='obstacle'))
    # The goal: where the plan is meant to end (its references end short of it when they
    # are trimmed for the wheel loops' lag).
    end = rec.plan_status.get('goal') or rec.plan_status['end_pose']
    ax.plot([pp[0, 0]], [pp[0, 1]], 'go', label='start')
    ax.plot([end[0]], [end[1]], 'rx', ms=10, label='goal')
    ax.set_aspect('equal', adjustable='datalim')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title('Planned versus achieved trajectory (cf. the paper\'s Figure 11)')
    ax.legend(loc='best', fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    paths.append(out / 'trajectory.png')
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)

    # Figure 10: wheel speeds against references, and the commands.
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(10, 6))
    for s, c in (('left', 'C0'), ('right', 'C3')):
        a1.plot(t, rec.col(f'ref_{s}'), c + '--', lw=1, label=f'{s} reference')
        a1.plot(t, rec.col(f'speed_{s}'), c, lw=1.2, label=f'{s} speed')
        a2.step(t, rec.col(f'cmd_{s}'), c, where='post', lw=1, label=f'{s} command')
    a1.set_ylabel('wheel speed [rad/s]')
    a2.set_ylabel('command [% of voltage]')
    a2.set_xlabel('time [s]')
    a1.legend(fontsize=8, ncol=2)
    a2.legend(fontsize=8)
    a1.set_title('Wheel speeds and commands (cf. the paper\'s Figure 10)')
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    paths.append(out / 'wheels.png')
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)

    # Figure 12: resolved velocity components, the plan's against the achieved.
    (vx_ref, vy_ref), (vx, vy) = plan_velocity(rec), true_velocity(rec)
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(10, 5.5))
    a1.plot(t, vx_ref, 'k--', lw=1, label='plan')
    a1.plot(t, vx, 'C0', lw=1.2, label='achieved')
    a2.plot(t, vy_ref, 'k--', lw=1, label='plan')
    a2.plot(t, vy, 'C3', lw=1.2, label='achieved')
    a1.set_ylabel('V_x [m/s]')
    a2.set_ylabel('V_y [m/s]')
    a2.set_xlabel('time [s]')
    a1.set_title('Resolved velocity components (cf. the paper\'s Figure 12)')
    for a in (a1, a2):
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.tight_layout()
    paths.append(out / 'velocity.png')
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)
    return paths


def read_bag(path: Path, recover: bool = False) -> tuple[MissionLog, dict[str, str], str]:
    """A mission bag's messages, fed to a :class:`MissionLog` in the order they were
    written (so in the order the mission heard them), its mission metadata, and a line
    on what was lost ('' for a complete bag).  ValueError (one line) if it is not a
    complete mission bag; with ``recover``, a bag that was not closed or is damaged is
    read up to its last whole, undamaged chunk (:func:`~pip_rover_sim.bag.salvage`)."""
    from rclpy.serialization import deserialize_message

    from .bag import check_bag, read_messages, read_metadata, salvage
    from .record import message_class
    lost = ''
    try:
        check_bag(path)                 # complete, and every CRC right: else one line
        meta = read_metadata(path).get(MISSION_METADATA)
        messages = read_messages(path, topics=list(LOG_TOPICS))
    except ValueError as exc:
        if not recover:
            raise ValueError(f'{exc}; --recover reads what it holds') from None
        saved = salvage(path)
        meta, lost = saved.metadata.get(MISSION_METADATA), saved.lost(path)
        messages = iter([m for m in saved.messages if m[0] in LOG_TOPICS])
    if meta is None:
        raise ValueError(f'{path} has no {MISSION_METADATA} record: it is not a mission\'s bag '
                         '(scripts/mission writes one)')
    log = MissionLog()
    classes: dict[str, Any] = {}
    for topic, type_name, data, _log_time in messages:
        if type_name != LOG_TOPICS[topic]:
            raise ValueError(f'{path}: {topic} is {type_name}, expected {LOG_TOPICS[topic]}')
        cls = classes.get(type_name) or classes.setdefault(type_name, message_class(type_name))
        log.feed(topic, deserialize_message(data, cls))
    return log, meta, lost


def main(argv: Sequence[str] | None = None) -> int:
    """``mission_report BAG.mcap``: the mission's summary.json, mission.csv and figures,
    redrawn from its bag."""
    from pip_rover_common.cli import OneLineParser
    from pip_rover_common.cli import run as run_cli

    def body(a: Sequence[str] | None) -> int:
        p = OneLineParser(prog='mission_report', description='redraw a mission\'s summary.json, '
                          'mission.csv and figures from its bag')
        p.add_argument('bag', type=Path, help="a mission's bag (results/mission.mcap)")
        p.add_argument('--out', type=Path, default=None,
                       help='where to write (default: the bag\'s folder)')
        p.add_argument('--recover', action='store_true',
                       help='read a bag that was not closed (killed, disk full) or is damaged '
                       'up to its last whole chunk, and say what was lost')
        args = p.parse_args(a)
        if not args.bag.is_file():
            p.error(f'{args.bag}: no such file')
        log, meta, lost = read_bag(args.bag, recover=args.recover)
        if lost:
            print(f'mission_report: warning: {lost}', file=sys.stderr)
        rec, summary = report(log, meta)
        files = write_outputs(args.out or args.bag.parent, rec, summary)
        print(f'mission_report: {args.bag}, {rec.rows.shape[0]} samples, ended {summary["ended"]}')
        print(table(summary))
        print('mission_report: wrote ' + ', '.join(str(f) for f in files))
        return 0

    return run_cli('mission_report', body, argv)


if __name__ == '__main__':
    sys.exit(main())
