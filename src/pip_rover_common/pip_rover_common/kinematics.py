"""Differential-drive kinematics, eqs. (1)-(5) of the paper, and exact pose integration.

Pure numpy (no rclpy).  Signs: a turn radius ``R > 0`` turns left
(counter-clockwise), ``R < 0`` turns right, ``R = inf`` is straight.  With
``|R|`` this is the paper's sign rule: for a left turn the right wheel takes
the + sign of eq. (3) and the left wheel the - sign of eq. (4).

Frames follow REP-103: x forward, y left, yaw counter-clockwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pip_rover_common import validate as v
from pip_rover_common.params import check, setting

#: A pose covariance's heading variance (rad^2) at or above which the pose carries no
#: heading: what rover_sim puts in a fix without one, and what the fusion reads so.
NO_HEADING_VARIANCE = 1e4


@dataclass(frozen=True)
class Pose2D:
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0


@dataclass(frozen=True)
class DriveGeometry:
    """Wheel radius r and track H (distance between the driven wheels), in metres."""

    wheel_radius_m: float = setting(0.1, 'wheel radius r (the planner, twist_to_wheels, '
                                    'odometry and the sim take the same value)',
                                    unit='m', range=(1e-3, 10.0))
    track_m: float = setting(0.5, 'track H, the distance between the driven wheels',
                             unit='m', range=(1e-3, 100.0))

    def __post_init__(self) -> None:
        check(self)


def wheel_speeds(v_m_s: float, radius_m: float, geom: DriveGeometry) -> tuple[float, float]:
    """``(omega_L, omega_R)`` in rad/s for linear speed V on a path of turn radius R.

    Eqs. (3)-(5): ``omega_R = V/r + V H/(2 R r)``, ``omega_L = V/r - V H/(2 R r)``
    with signed R (eq. 5 when R is infinite).
    """
    if radius_m == 0:
        raise ValueError('radius_m must be non-zero (use inf for a straight line)')
    curvature = 0.0 if math.isinf(radius_m) else 1.0 / radius_m
    return wheels_from_twist(v_m_s, v_m_s * curvature, geom)


def wheels_from_twist(v_m_s: float, omega_rad_s: float, geom: DriveGeometry) -> tuple[float, float]:
    """``(omega_L, omega_R)`` for a body twist (V, Omega): eqs. (3)-(4) with Omega = V/R."""
    r, half = geom.wheel_radius_m, geom.track_m / 2.0
    return (v_m_s - omega_rad_s * half) / r, (v_m_s + omega_rad_s * half) / r


def body_velocity(omega_l: float, omega_r: float, geom: DriveGeometry) -> tuple[float, float]:
    """Forward kinematics: ``(V, Omega)`` from wheel speeds (the inverse of eqs. 3-4)."""
    r, H = geom.wheel_radius_m, geom.track_m
    return r * (omega_r + omega_l) / 2.0, r * (omega_r - omega_l) / H


def integrate_pose(pose: Pose2D, v_m_s: float, omega_rad_s: float, dt_s: float) -> Pose2D:
    """Move ``pose`` for ``dt_s`` at constant (V, Omega): the exact arc, not an Euler step."""
    dtheta = omega_rad_s * dt_s
    if abs(dtheta) < 1e-9:
        # Straight (second-order series of the arc, exact to rounding).
        c = math.cos(pose.yaw + dtheta / 2.0)
        s = math.sin(pose.yaw + dtheta / 2.0)
        ds = v_m_s * dt_s
        return Pose2D(pose.x + ds * c, pose.y + ds * s, pose.yaw + dtheta)
    radius = v_m_s / omega_rad_s
    yaw1 = pose.yaw + dtheta
    return Pose2D(pose.x + radius * (math.sin(yaw1) - math.sin(pose.yaw)),
                  pose.y - radius * (math.cos(yaw1) - math.cos(pose.yaw)),
                  yaw1)


def integrate_poses(start: Pose2D, v_m_s: NDArray[np.float64], omega_rad_s: NDArray[np.float64],
                    dt_s: float) -> NDArray[np.float64]:
    """The poses (N+1 x 3: x, y, yaw) of :func:`integrate_pose` applied sample after
    sample from ``start`` at the N speeds given: the same arithmetic in the same order,
    in arrays (each sum a sequential accumulation), so the poses are the loop's to the
    bit where numpy's sin and cos are the C library's, as on this project's hosts."""
    v_m_s, omega_rad_s = np.asarray(v_m_s, dtype=float), np.asarray(omega_rad_s, dtype=float)
    n = v_m_s.size
    dtheta = omega_rad_s * dt_s
    yaw = np.empty(n + 1)
    yaw[0] = start.yaw
    yaw[1:] = dtheta
    np.cumsum(yaw, out=yaw)
    straight = np.abs(dtheta) < 1e-9
    ds = v_m_s * dt_s
    mid = yaw[:-1] + dtheta / 2.0
    radius = np.divide(v_m_s, omega_rad_s, out=np.zeros(n), where=~straight)
    dx = np.where(straight, ds * np.cos(mid), radius * (np.sin(yaw[1:]) - np.sin(yaw[:-1])))
    dy = np.where(straight, ds * np.sin(mid), -(radius * (np.cos(yaw[1:]) - np.cos(yaw[:-1]))))
    poses = np.empty((n + 1, 3))
    poses[:, 2] = yaw
    for col, start_value, steps in ((0, start.x, dx), (1, start.y, dy)):
        poses[0, col] = start_value
        poses[1:, col] = steps
        poses[:, col] = np.cumsum(poses[:, col])
    return poses


def advance_wheels(pose: Pose2D, omega_l: tuple[float, float], omega_r: tuple[float, float],
                   dt_s: float, geom: DriveGeometry) -> Pose2D:
    """Advance over one sample with wheel speeds going from ``(start, end)`` of the interval.

    The speeds are taken as their interval means (trapezoid), then the arc is exact.
    """
    v, w = body_velocity(0.5 * (omega_l[0] + omega_l[1]), 0.5 * (omega_r[0] + omega_r[1]), geom)
    return integrate_pose(pose, v, w, dt_s)


def frame_between(in_parent: Pose2D, in_child: Pose2D) -> Pose2D:
    """The planar transform ``T_parent_child`` given one body's pose in both frames:
    ``T_parent_child = T_parent_body (T_child_body)^-1`` (the map -> odom transform from the
    fused pose in map and the odometry in odom, as robot_localization publishes it)."""
    yaw = wrap_angle(in_parent.yaw - in_child.yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    return Pose2D(in_parent.x - (c * in_child.x - s * in_child.y),
                  in_parent.y - (s * in_child.x + c * in_child.y), yaw)


def wrap_angle(a: float) -> float:
    """Angle in (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


def quaternion_to_yaw(q) -> float:
    """The yaw of a unit quaternion ``q`` (anything with ``x``, ``y``, ``z``, ``w``: a
    geometry_msgs Quaternion, live or decoded from a bag).

    Examples
    --------
    >>> from types import SimpleNamespace
    >>> round(quaternion_to_yaw(SimpleNamespace(x=0.0, y=0.0, z=math.sin(0.5), w=math.cos(0.5))), 12)
    1.0
    """
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
