"""The mission's record, summary and figures (numpy and matplotlib, no rclpy).

One row per sample k holds the values in force at that sample: true pose and
twist, odometry pose, both references, speeds and commands.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pip_rover_common.fileio import atomic_open
from pip_rover_common.kinematics import DriveGeometry, body_velocity, wrap_angle
from pip_rover_planner.planner import Obstacle

COLUMNS = ('t', 'true_x', 'true_y', 'true_yaw', 'true_v', 'true_w', 'odom_x', 'odom_y',
           'odom_yaw', 'ref_left', 'ref_right', 'speed_left', 'speed_right', 'cmd_left',
           'cmd_right')
SUMMARY_KEYS = ('final_position_error_m', 'final_heading_error_deg', 'true_final_position_error_m',
                'true_final_heading_error_deg', 'min_obstacle_clearance_m', 'settling_samples',
                'wheel_speed_iae', 'peak_command', 'saturation_count', 'wall_time_s',
                'real_time_factor', 'ended', 'lock_step_timeouts', 'config',
                'cross_track_error_max_m', 'cross_track_error_rms_m', 'goal_reached',
                'tracking_mode', 'fused_final_position_error_m', 'fused_final_heading_error_deg')


@dataclass
class MissionRecord:
    rows: np.ndarray                         # N x len(COLUMNS)
    plan_status: dict[str, Any]
    planned_path: np.ndarray                 # M x 3
    sample_time_s: float
    geometry: DriveGeometry

    def col(self, name: str) -> np.ndarray:
        return self.rows[:, COLUMNS.index(name)]


def trim_idle_tail(rows: np.ndarray, *, keep: int = 20, eps: float = 1e-4) -> np.ndarray:
    """Drop the samples after the rover came to rest for good (the sim keeps stepping
    while the recorder catches up), keeping ``keep`` samples of rest."""
    moving = (np.abs(rows[:, COLUMNS.index('true_v')]) > eps) \
        | (np.abs(rows[:, COLUMNS.index('true_w')]) > eps) \
        | (np.abs(rows[:, COLUMNS.index('ref_left')]) > 0) | (np.abs(rows[:, COLUMNS.index('ref_right')]) > 0)
    last = int(np.flatnonzero(moving)[-1]) if moving.any() else 0
    return rows[: min(rows.shape[0], last + 1 + keep)]


def summarize(rec: MissionRecord, *, controllers: dict[str, dict[str, str]],
              limits: dict[str, tuple[float, float]], wall_time_s: float,
              config: str, ended: str = 'at rest', lock_step_timeouts: int | None = None,
              fused: tuple[float, float, float] | None = None) -> dict[str, Any]:
    """The summary.json of the mission (exactly ``SUMMARY_KEYS``).

    ``ended`` says how the run ended: ``'at rest'`` (the plan finished and the
    rover stopped) or ``'max sim time'`` (cut short by ``--max-sim-time``).
    ``lock_step_timeouts`` is rover_sim's count of ticks that went on without a
    command (fast mode; None in real time): a run with any is not reproducible.

    ``saturation_count`` counts wheel-samples whose command sat on an actuator
    limit while the wheel was asked to move (at rest, 0 % is no saturation).
    ``settling_samples`` is each running loop's 2 % step settling, as its
    controller reports it.  ``fused`` is the final fused pose (odometry with pose
    fixes), whose errors against the goal are reported like the odometry's (None
    without fixes).  ``cross_track_error_*`` are the true pose's distances to the
    planned path; ``goal_reached`` and ``tracking_mode`` are the planner's.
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
    clearance = None
    if rec.plan_status.get('obstacle'):
        obs = Obstacle(tuple(tuple(v) for v in rec.plan_status['obstacle']))
        pts = np.column_stack([rec.col('true_x'), rec.col('true_y')])
        clearance = float(obs.distance(pts).min() - rec.plan_status['rover_half_width_m'])
    cross = cross_track(np.column_stack([rec.col('true_x'), rec.col('true_y')]),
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
        'settling_samples': {s: int(controllers[s]['settling_samples']) for s in ('left', 'right')},
        'wheel_speed_iae': iae,
        'peak_command': float(np.nanmax(np.r_[rec.col('cmd_left'), rec.col('cmd_right')])),
        'saturation_count': saturated,
        'wall_time_s': float(wall_time_s),
        'real_time_factor': float(sim_time / wall_time_s) if wall_time_s > 0 else None,
        'ended': ended,
        'lock_step_timeouts': lock_step_timeouts,
        'config': config,
        'cross_track_error_max_m': None if cross is None else float(np.max(cross)),
        'cross_track_error_rms_m': None if cross is None else float(np.sqrt(np.mean(cross ** 2))),
        'goal_reached': tracking.get('goal_reached'),
        'tracking_mode': tracking.get('mode'),
        'fused_final_position_error_m': (None if fused is None else
                                         float(math.hypot(fused[0] - end[0], fused[1] - end[1]))),
        'fused_final_heading_error_deg': (None if fused is None else
                                          float(abs(math.degrees(wrap_angle(fused[2] - end[2]))))),
    }


def cross_track(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Each point's distance to the polyline ``path`` (the true rover against its plan)."""
    a, b = path[:-1], path[1:]
    ab = b - a
    denom = np.maximum(np.einsum('ij,ij->i', ab, ab), 1e-300)
    out = np.empty(points.shape[0])
    for i in range(0, points.shape[0], 512):          # blocks: bounded memory
        P = points[i:i + 512, None, :]
        t = np.clip(np.einsum('nmj,mj->nm', P - a, ab) / denom, 0.0, 1.0)
        d = np.linalg.norm(P - (a + t[..., None] * ab), axis=2)
        out[i:i + 512] = d.min(axis=1)
    return out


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
    ax.plot(pp[:, 0], pp[:, 1], 'k--', lw=1.2, label='planned')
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

    # Figure 12: resolved velocity components, reference against achieved.
    v_ref, w_ref = body_velocity(rec.col('ref_left'), rec.col('ref_right'), rec.geometry)
    yaw_ref = rec.col('true_yaw')[0] + np.concatenate([[0.0], np.cumsum(w_ref[:-1]) * rec.sample_time_s])
    v, yaw = rec.col('true_v'), rec.col('true_yaw')
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(10, 5.5))
    a1.plot(t, v_ref * np.cos(yaw_ref), 'k--', lw=1, label='reference')
    a1.plot(t, v * np.cos(yaw), 'C0', lw=1.2, label='achieved')
    a2.plot(t, v_ref * np.sin(yaw_ref), 'k--', lw=1, label='reference')
    a2.plot(t, v * np.sin(yaw), 'C3', lw=1.2, label='achieved')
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
