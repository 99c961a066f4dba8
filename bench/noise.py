#!/usr/bin/env python3
"""Noise benchmark: run with ``scripts/bench noise [--seeds N] [--jobs J]``.

Headless missions of ``config/rover.yaml`` with tachometer noise, one per seed
(``rover_sim.seed``), on ``--jobs`` processes:

* **the clearance rule**: at each of four noise levels without fixes, the smallest
  ground-truth clearance to the obstacle over the seeds, how many fell below 0.3 m, and
  how many missions stopped short (with their reasons), beside the margin the planner
  kept for the pose's uncertainty;
* **honest covariances**: at 0.05 and 0.2 rad/s, odometry's normalised estimation error
  squared (NEES, e' P^-1 e for the error e of (x, y, yaw) against the sim's truth) at
  t = 10, 20 and 30 s, averaged over the seeds, against the 95 % interval of that
  average for a consistent estimator (chi-square of 3 N degrees of freedom over N); with
  2 Hz fixes of 3 cm, the same for the fused pose;
* **precision at the goal with fixes** (2 Hz, 3 cm): at 0.05 and 0.1 rad/s, the 95th
  percentile over the seeds of the true final position and heading errors, and of the
  fused estimate's own error at the end, beside the heading floor: 1.96 times the
  smallest heading spread any estimator can hold with those fixes on a straight at
  0.4 and 0.1 m/s (:func:`heading_floor_deg`, scipy's DARE); and the same with the
  plan's final approach (:data:`FINAL_APPROACH`: its last 0.6 m at 0.1 m/s).

A figure (docs/benchmarks/noise-nees.png) draws the NEES against its interval.  Writes
results/bench_noise.json.
"""

import argparse
import math
import multiprocessing
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import ROOT, write_result  # noqa: E402  (the network rule)

#: Every seed counts at each one (a mission that ends sooner runs its estimators on at
#: rest up to the last); from
#: 10 s, when the fused pose has left its prior behind (the sim starts exactly where and
#: as the prior is centred, radii and track included, so the prior's spread is no error
#: of the filter's: at 5 s its NEES is 1.6-2.3, conservative).
CHECKPOINTS_S = (10.0, 20.0, 30.0)
CLEARANCE_LEVELS = (0.05, 0.1, 0.2, 0.3)
NEES_LEVELS = (0.05, 0.2)
PRECISION_LEVELS = (0.05, 0.1)
MAX_SIM_S = 150.0
#: The final approach of the precision runs that have one (path_planner's
#: final_approach_m, final_approach_speed_m_s).
FINAL_APPROACH = (0.6, 0.1)


def _nees(e: np.ndarray, P: np.ndarray) -> float:
    return float(e @ np.linalg.solve(P, e))


def one(task: tuple) -> dict:
    """One headless mission: its clearance, its end, and the NEES at the checkpoints."""
    noise, seed, fixes, approach = task
    from pip_rover_common.kinematics import wrap_angle
    from pip_rover_sim import mission
    from pip_rover_sim.headless import HeadlessMission
    overrides = {'rover_sim': {'tach_noise_std_rad_s': noise, 'seed': seed}}
    if fixes:
        for node, values in mission.pose_fix_overrides(2.0).items():
            overrides.setdefault(node, {}).update(values)
        overrides['rover_sim']['pose_fix.noise_std_m'] = 0.03
    if approach:
        overrides.setdefault('path_planner', {}).update(
            final_approach_m=FINAL_APPROACH[0], final_approach_speed_m_s=FINAL_APPROACH[1])
    with tempfile.TemporaryDirectory() as tmp:
        setup = mission.prepare(ROOT / 'config' / 'rover.yaml', overrides, Path(tmp))
        m = HeadlessMission(setup.data)
        checks = {round(t / m.period_s): t for t in CHECKPOINTS_S}
        nees: dict[str, dict[float, float]] = {'odometry': {}, 'fused': {}}
        k, end = 0, None
        # A mission that ends before the last checkpoint (a stop short of the obstacle)
        # is reported as it ends; its estimators run on at rest up to the checkpoint.
        while k * m.period_s < MAX_SIM_S and (end is None or k <= max(checks)):
            m.tick(k)
            if k in checks:
                x, y, yaw = m.log.truth[:3]
                odo = m.odometry
                e = np.array([x - odo.pose.x, y - odo.pose.y, wrap_angle(yaw - odo.pose.yaw)])
                nees['odometry'][checks[k]] = _nees(e, odo.covariance())
                if m.fusion is not None:
                    f = m.fusion.pose
                    e = np.array([x - f.x, y - f.y, wrap_angle(yaw - f.yaw)])
                    nees['fused'][checks[k]] = _nees(e, m.fusion.P[:3, :3])
            if end is None and m.log.at_rest() and m.log.last_stamp >= m.log.finished_stamp:
                end = _end_of(m, setup)
            k += 1
        if end is None:
            end = _end_of(m, setup)
    summary, fused, fused_yaw_std = end
    return {'noise': noise, 'seed': seed, 'fixes': fixes, 'approach': approach, 'nees': nees,
            'clearance_m': summary['min_obstacle_clearance_m'],
            'true_position_m': summary['true_final_position_error_m'],
            'true_heading_deg': summary['true_final_heading_error_deg'],
            'fused_error': fused, 'fused_yaw_std_deg': fused_yaw_std, 'margin_m': m.session.margin_m,
            'stopped': summary['stop_reason']}


def _end_of(m, setup) -> tuple[dict, tuple[float, float] | None, float | None]:
    """The mission's summary, and the fused pose's error and stated heading spread (deg),
    as they are now."""
    from pip_rover_common.kinematics import wrap_angle
    from pip_rover_sim.mission_report import mission_metadata, report
    meta = mission_metadata(params=setup.data, config=setup.label, ended='at rest',
                            end_stamp_ns=m.log.finished_stamp or m.log.last_stamp,
                            wall_time_s=0.0, fast=True)
    m.log.lock_step_timeouts = 0
    _rec, summary = report(m.log, meta)
    if m.fusion is None:
        return summary, None, None
    f = m.fusion.pose
    x, y, yaw = m.log.truth[:3]
    return (summary, (math.hypot(x - f.x, y - f.y), abs(math.degrees(wrap_angle(yaw - f.yaw)))),
            math.degrees(math.sqrt(m.fusion.P[2, 2])))


def heading_floor_deg(noise_std_rad_s: float, speed_m_s: float, fix_std_m: float = 0.03,
                      fix_every: int = 10) -> float:
    """The smallest heading standard deviation (deg) any estimator can hold with these
    fixes on a straight at ``speed_m_s``: the steady-state Kalman filter (scipy's DARE)
    of the lateral offset and heading, whose only heading information is the offset it
    makes, with the heading walking on the tachometers' noise (var Omega = 2 (r s)^2 /
    H^2, eqs. 3-4), taken just after a fix.  An oracle independent of the EKF."""
    import scipy.linalg
    from pip_rover_planner.planner import PlannerConfig
    cfg = PlannerConfig()
    geo, T = cfg.geometry, cfg.sample_time_s
    var_w = 2.0 * (geo.wheel_radius_m * noise_std_rad_s) ** 2 / geo.track_m ** 2
    F1 = np.array([[1.0, speed_m_s * T], [0.0, 1.0]])
    Q1 = np.diag([0.0, var_w * T * T])
    F, Q = np.eye(2), np.zeros((2, 2))
    for _ in range(fix_every):                         # fix to fix
        F, Q = F1 @ F, F1 @ Q @ F1.T + Q1
    H, R = np.array([[1.0, 0.0]]), np.array([[fix_std_m ** 2]])
    prior = scipy.linalg.solve_discrete_are(F.T, H.T, Q, R)
    post = prior - prior @ H.T @ np.linalg.solve(H @ prior @ H.T + R, H @ prior)
    return math.degrees(math.sqrt(post[1, 1]))


def label_of(kind: str, noise: float) -> str:
    return f'{kind}, {noise:g} rad/s'


def _interval(n: int, dof: int = 3) -> tuple[float, float]:
    import scipy.stats
    return (scipy.stats.chi2.ppf(0.025, dof * n) / n, scipy.stats.chi2.ppf(0.975, dof * n) / n)


def _plot(path: Path, nees: dict, n: int) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    lo, hi = _interval(n)
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, by_t in nees.items():
        ts = sorted(by_t)
        ax.plot(ts, [by_t[t] for t in ts], 'o-', label=label)
    ax.axhspan(lo, hi, color='0.85', label=f'95 % interval of the mean ({n} seeds)')
    ax.axhline(3.0, color='0.5', lw=0.8)
    ax.set_xlabel('mission time (s)')
    ax.set_ylabel('mean NEES (3 dof)')
    ax.set_title('Is the pose covariance honest? NEES against its interval')
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    from pip_rover_planner.session import problem_kind
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--seeds', type=int, default=100, help='seeds per case (default 100)')
    p.add_argument('--clearance-seeds', type=int, default=50,
                   help='seeds per clearance level (default 50)')
    p.add_argument('--precision-seeds', type=int, default=50,
                   help='seeds per precision level (default 50)')
    p.add_argument('--jobs', type=int, default=2)
    args = p.parse_args()
    tasks = ([(n, s, False, False) for n in CLEARANCE_LEVELS for s in range(args.clearance_seeds)]
             + [(n, s, False, False) for n in NEES_LEVELS
                for s in range(args.clearance_seeds, args.seeds)]
             + [(n, s, True, False) for n in sorted(set(NEES_LEVELS) | set(PRECISION_LEVELS))
                for s in range(max(args.seeds, args.precision_seeds))]
             + [(n, s, True, True) for n in PRECISION_LEVELS for s in range(args.precision_seeds)])
    t0 = time.monotonic()
    runs = []
    with multiprocessing.Pool(args.jobs) as pool:
        for i, r in enumerate(pool.imap_unordered(one, tasks, chunksize=4), 1):
            runs.append(r)
            if i % 20 == 0 or i == len(tasks):
                print(f'noise: {i}/{len(tasks)} missions, {time.monotonic() - t0:.0f} s',
                      flush=True)
    result: dict = {'missions': len(runs), 'wall_time_s': round(time.monotonic() - t0, 1)}
    clearance = {}
    for n in CLEARANCE_LEVELS:
        rs = [r for r in runs if r['noise'] == n and not r['fixes']
              and r['seed'] < args.clearance_seeds]
        c = np.array([r['clearance_m'] for r in rs], dtype=float)
        # Each kind of reason once: its numbers (where, how wide) differ from seed to seed.
        stops = sorted({problem_kind(r['stopped']) for r in rs if r['stopped']})
        clearance[f'{n:g} rad/s'] = {
            'seeds': len(rs), 'min_true_clearance_m': round(float(np.nanmin(c)), 3),
            'below_0.3_m': int(np.sum(c < 0.3)), 'stopped': sum(bool(r['stopped']) for r in rs),
            'stop_reasons': stops[:3],
            'margin_m_median': round(float(np.median([r['margin_m'] for r in rs])), 3)}
    result['clearance_without_fixes'] = clearance
    nees_table = {}
    plots = {}
    for n in NEES_LEVELS:
        for fixes, kind in ((False, 'odometry'), (True, 'fused')):
            rs = [r for r in runs if r['noise'] == n and r['fixes'] == fixes
                  and not r['approach'] and r['seed'] < args.seeds]
            at = {t: [r['nees'][kind][t] for r in rs if t in r['nees'][kind]]
                  for t in CHECKPOINTS_S}
            if min(len(v) for v in at.values()) < len(rs):
                raise SystemExit(f'noise: some {label_of(kind, n)} missions ended before '
                                 f'{CHECKPOINTS_S[-1]:g} s: the NEES would not be over every '
                                 f'seed; move the checkpoints earlier')
            by_t = {t: float(np.mean(v)) for t, v in at.items()}
            lo, hi = _interval(len(rs))
            label = label_of(kind, n)
            plots[label] = by_t
            nees_table[label] = {'seeds': len(rs), 'interval': [round(lo, 2), round(hi, 2)],
                                 **{f'{t:g} s': round(v, 2) for t, v in by_t.items()},
                                 'in_interval': all(lo <= v <= hi for v in by_t.values())}
    result['nees'] = nees_table
    precision = {}
    for n, approach in ((n, a) for a in (False, True) for n in PRECISION_LEVELS):
        rs = [r for r in runs if r['noise'] == n and r['fixes'] and r['approach'] == approach
              and r['seed'] < args.precision_seeds]
        pos = np.array([r['true_position_m'] for r in rs])
        head = np.array([r['true_heading_deg'] for r in rs])
        fpos = np.array([r['fused_error'][0] for r in rs])
        fhead = np.array([r['fused_error'][1] for r in rs])
        label = (f'{n:g} rad/s, final approach {FINAL_APPROACH[0]:g} m at '
                 f'{FINAL_APPROACH[1]:g} m/s' if approach else f'{n:g} rad/s')
        precision[label] = {
            'seeds': len(rs), 'true_position_p95_m': round(float(np.percentile(pos, 95)), 4),
            'true_heading_p95_deg': round(float(np.percentile(head, 95)), 3),
            'fused_estimate_position_error_p95_m': round(float(np.percentile(fpos, 95)), 4),
            'fused_estimate_heading_error_p95_deg': round(float(np.percentile(fhead, 95)), 3),
            'fused_stated_heading_std_median_deg': round(float(np.median(
                [r['fused_yaw_std_deg'] for r in rs])), 3),
            'heading_floor_p95_deg': {
                f'{v:g} m/s': round(1.96 * heading_floor_deg(n, v), 3) for v in (0.4, 0.1)},
            'targets': '<= 0.05 m and <= 0.5 deg'}
    result['precision_with_fixes'] = precision
    figure = ROOT / 'docs' / 'benchmarks' / 'noise-nees.png'
    _plot(figure, plots, args.seeds)
    write_result('noise', result, '![NEES against its interval](noise-nees.png)\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
