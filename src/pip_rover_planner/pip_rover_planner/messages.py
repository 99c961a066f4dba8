"""The planner's own messages: its status (``pip_rover_interfaces/PlanStatus``) and its
markers for rviz2 or Foxglove (``visualization_msgs/MarkerArray``).

Shared conversions (poses, paths, polygons, the wheel loop's JointStates) are in
:mod:`pip_rover_common.msgs`; what only the planner publishes is built here.
"""

from __future__ import annotations

import copy
import math
from typing import Sequence

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Point32
from pip_rover_interfaces.msg import PlanSample, PlanStatus
from visualization_msgs.msg import Marker, MarkerArray

from pip_rover_common import msgs
from pip_rover_common.kinematics import Pose2D

from .cascade import TrackingDesign
from .planner import Plan
from .tracking import TrackingStatus

#: The plan's start as PlanStatus says it: initial_pose.*, the pose topic at start, or a replan.
START_SOURCES = (PlanStatus.START_PARAMETERS, PlanStatus.START_POSE, PlanStatus.START_REPLAN)
_GOAL = {None: PlanStatus.GOAL_UNKNOWN, False: PlanStatus.GOAL_MISSED, True: PlanStatus.GOAL_REACHED}


def _nan(x: float | None) -> float:
    return math.nan if x is None else float(x)


def session_status(session, frame_id: str, stamp_ns: int) -> PlanStatus:
    """The PlanStatus of a :class:`~.session.PlanSession` now, stamped ``stamp_ns`` (its
    finishing sample once it has finished)."""
    return plan_status(**session_status_fields(session, frame_id, stamp_ns))


def session_status_fields(session, frame_id: str, stamp_ns: int) -> dict:
    """What :func:`plan_status` makes the session's PlanStatus of, as it is now (the
    tracking status copied; the rest does not change in place), so that the message can
    be built later, as it would have been now."""
    s = session
    return dict(
        stamp_ns=s.finished_ns if s.finished else stamp_ns, frame_id=frame_id,
        plan_id=s.plan_id, plan=s.plan, start=s.plan.start, start_source=s.plan_start_source,
        goal=s.goal, obstacle=s.obstacle.vertices if s.obstacle else (),
        rover_half_width_m=s.cfg.rover_half_width_m, clearance_m=s.cfg.clearance_m,
        expected_min_clearance_m=s.expected_min_clearance_m, tracking=copy.copy(s.status),
        finished=s.finished, design=s.design, pose_wait_timeouts=s.pose_timeouts)


class PlanSampleMessage:
    """The plan at one sample, as ``plan/sample`` carries it (see the message): one
    message, set in place every sample, as :class:`pip_rover_common.msgs.WheelMessage`
    does for the wheel loop's publishers (building one costs more than publishing it)."""

    def __init__(self, frame_id: str) -> None:
        self.msg = PlanSample()
        self.msg.header.frame_id = frame_id
        self._stamp = self.msg.header.stamp

    def __call__(self, stamp_ns: int, plan_id: int,
                 plan: tuple[float, float, float, float, float]) -> PlanSample:
        m = self.msg
        self._stamp.sec, self._stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
        m.plan_id = int(plan_id)
        m.x, m.y, m.yaw, m.v, m.w = plan
        return m


def path_poses(rows) -> list[Pose2D]:
    """The poses ``planned_path`` carries of a path's rows (x, y, yaw): about 400, and
    the last."""
    return [Pose2D(*row) for row in rows[:: max(1, len(rows) // 400)]] + [Pose2D(*rows[-1])]


def plan_status(*, stamp_ns: int, frame_id: str, plan_id: int, plan: Plan, start: Pose2D,
                start_source: str, goal: Pose2D, obstacle: Sequence[Sequence[float]],
                rover_half_width_m: float, clearance_m: float,
                expected_min_clearance_m: float | None, tracking: TrackingStatus,
                finished: bool, design: TrackingDesign | None,
                pose_wait_timeouts: int) -> PlanStatus:
    """The planner's PlanStatus (see the message for the fields' meaning)."""
    if start_source not in START_SOURCES + ('',):
        raise ValueError(f'start_source must be one of {START_SOURCES}, found {start_source!r}')
    m = PlanStatus()
    m.header.stamp = msgs.ns_to_stamp(max(0, stamp_ns))
    m.header.frame_id = frame_id
    m.plan_id = int(plan_id)
    m.kind = plan.status
    m.message = plan.message
    m.start = msgs.pose(start)
    m.start_source = start_source
    m.goal = msgs.pose(goal)
    m.end = msgs.pose(plan.end_pose)
    m.length_m = plan.length_m
    m.duration_s = float(plan.t[-1])
    m.samples = len(plan.t)
    m.obstacle.points = [Point32(x=float(x), y=float(y), z=0.0) for x, y in obstacle]
    m.rover_half_width_m = float(rover_half_width_m)
    m.clearance_m = float(clearance_m)
    m.min_clearance_m = float(plan.min_clearance_m)
    m.expected_min_clearance_m = _nan(expected_min_clearance_m)
    t = tracking
    m.tracking_mode, m.phase, m.weight = t.mode, t.phase, float(t.weight)
    m.pose_problem = t.pose_problem
    m.along_track_m, m.cross_track_m, m.heading_rad = (float(t.along_track_m),
                                                       float(t.cross_track_m), float(t.heading_rad))
    m.max_along_track_m, m.max_cross_track_m, m.max_heading_rad = (
        float(t.max_along_track_m), float(t.max_cross_track_m), float(t.max_heading_rad))
    m.limited_samples, m.replans = int(t.limited_ticks), int(t.replans)
    m.goal_reached = _GOAL[t.goal_reached]
    m.goal_error_m, m.goal_heading_error_rad = (float(t.goal_error_m),
                                                float(t.goal_heading_error_rad))
    m.stop_reason = t.stop_reason
    m.finished = bool(finished)
    if design is not None:
        g = design.gains
        m.slow_wheel, m.bandwidth_rad_s = design.slow, float(design.bandwidth_rad_s)
        m.k_x, m.k_y, m.k_theta = float(g.k_x), float(g.k_y), float(g.k_theta)
        m.spectral_radius = float(design.spectral_radius)
    else:
        m.bandwidth_rad_s = m.k_x = m.k_y = m.k_theta = m.spectral_radius = math.nan
    m.pose_wait_timeouts = int(pose_wait_timeouts)
    return m


#: The markers' namespace in rviz2's display list.
MARKER_NAMESPACE = 'pip_rover'


def plan_markers(vertices: Sequence[Sequence[float]] | None, path_poses: Sequence[Pose2D],
                 goal: Pose2D, stamp: Time, frame_id: str) -> MarkerArray:
    """rviz2/Foxglove markers of a plan: the obstacle as a box (its footprint's bounding
    box, as tall as it is wide, as the paper's cube) and its outline, the path as a line
    strip and the goal as an arrow.  Each marker replaces the one of the same id."""
    out = MarkerArray()

    def marker(mid: int, kind: int, rgba: tuple[float, float, float, float]) -> Marker:
        m = Marker()
        m.header.stamp = stamp
        m.header.frame_id = frame_id
        m.ns, m.id, m.type = MARKER_NAMESPACE, mid, kind
        m.action = Marker.ADD
        m.pose.orientation.w = 1.0
        m.color.r, m.color.g, m.color.b, m.color.a = rgba
        return m
    if vertices:
        xs, ys = [float(x) for x, _ in vertices], [float(y) for _, y in vertices]
        box = marker(0, Marker.CUBE, (0.6, 0.6, 0.6, 0.8))
        side = max(max(xs) - min(xs), max(ys) - min(ys))
        box.pose.position.x, box.pose.position.y = (max(xs) + min(xs)) / 2, (max(ys) + min(ys)) / 2
        box.pose.position.z = side / 2
        box.scale.x, box.scale.y, box.scale.z = max(xs) - min(xs), max(ys) - min(ys), side
        outline = marker(1, Marker.LINE_STRIP, (0.9, 0.2, 0.2, 1.0))
        outline.scale.x = 0.03
        outline.points = [Point(x=x, y=y, z=0.0) for x, y in zip(xs + xs[:1], ys + ys[:1],
                                                                 strict=True)]
        out.markers += [box, outline]
    else:
        for mid in (0, 1):
            gone = marker(mid, Marker.CUBE, (0.0, 0.0, 0.0, 0.0))
            gone.action = Marker.DELETE
            out.markers.append(gone)
    line = marker(2, Marker.LINE_STRIP, (0.1, 0.4, 0.9, 1.0))
    line.scale.x = 0.03
    line.points = [Point(x=float(p.x), y=float(p.y), z=0.0) for p in path_poses]
    arrow = marker(3, Marker.ARROW, (0.1, 0.7, 0.2, 1.0))
    arrow.pose.position.x, arrow.pose.position.y = float(goal.x), float(goal.y)
    arrow.pose.orientation = msgs.yaw_to_quaternion(goal.yaw)
    arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.6, 0.08, 0.08
    out.markers += [line, arrow]
    return out
