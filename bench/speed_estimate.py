#!/usr/bin/env python3
"""Model-based wheel-speed estimates against the raw tachometer, for odometry: run with
``scripts/bench speed_estimate [--seeds N] [--jobs J]``.

Both of the paper's wheels under their PIP controllers (the paper's gains), a ramp to
4 rad/s (0.4 m/s) and 40 s straight, the tachometers with white noise of 0.05 and
0.2 rad/s, the motors exact or 5 % off their models' gains (left +5 %, right -5 %).
Odometry (:class:`pip_rover_planner.odometry.OdometryIntegrator`) integrates, side by
side in each run, the raw readings, the Kalman estimate on the model
(:class:`pip_rover_control.tdc.estimator.SpeedKalman`, process variance 1 % of the
reading's) and the same with a bias state (random walk of 0.01 % of it per sample); the
truth is the same integrator on the true speeds.  Reports the RMS over the seeds of the
final position and heading errors, each estimate's share of a constant reading error
that reaches it (its noise DC gain), and, with the controllers fed the estimate instead
of the reading, nothing: the law's integral action would hold the estimate, not the
wheel, at the reference, which a model error then biases as it biases the odometry.
Writes results/bench_speed_estimate.json.
"""

import argparse
import math
import multiprocessing

import numpy as np
from _common import write_result  # noqa: E402  (the network rule)

NOISE = (0.05, 0.2)
ERRORS = {'exact': (1.0, 1.0), '5 % gain error': (1.05, 0.95)}
KINDS = ('raw', 'kalman', 'kalman_with_bias')
SAMPLES = 840
Q_SHARE, BIAS_SHARE = 0.01, 1e-4


def one(task: tuple) -> dict:
    sigma, error, seed = task
    from pip_rover_common.kinematics import DriveGeometry, Pose2D
    from pip_rover_control.tdc import PAPER_MODELS, TransferFunction
    from pip_rover_control.tdc.estimator import SpeedKalman
    from pip_rover_control.tdc.model import ModelSimulator
    from pip_rover_control.wheel import ControllerConfig, DesignSpec, WheelController
    from pip_rover_planner.odometry import OdometryConfig, OdometryIntegrator
    designs = {'left': DesignSpec(q=(50.0, 1.0), r=1.0), 'right': DesignSpec(q=(700.0, 1.0), r=10.0)}
    geometry = DriveGeometry(0.1, 0.5)
    T, T_NS = 0.05, 50_000_000
    rng = np.random.default_rng(seed)
    wheels = {}
    for side, gain in zip(('left', 'right'), ERRORS[error], strict=True):
        m = PAPER_MODELS[side]
        c = WheelController(ControllerConfig(wheel=side, model=m, design=designs[side]))
        to = c.config.rad_s_per_y
        R = (sigma / to) ** 2
        wheels[side] = (c, ModelSimulator(TransferFunction(
            a=m.a, b=np.asarray(m.b) * gain, delay=m.delay, sample_time_s=T, y_unit=m.y_unit)),
            SpeedKalman(m, R, Q_SHARE * R),
            SpeedKalman(m, R, Q_SHARE * R, bias=True, bias_variance=BIAS_SHARE * R), to)
    odo = {k: OdometryIntegrator(OdometryConfig(geometry=geometry), Pose2D())
           for k in ('truth',) + KINDS}
    for k in range(1, SAMPLES):
        speeds = {kind: [] for kind in odo}
        for side in ('left', 'right'):
            c, plant, kf, kfb, to = wheels[side]
            c.on_reference(4.0 * min(1.0, k / 40), k * T_NS, k * T_NS)
            true = plant.y * to
            y = true + sigma * rng.standard_normal()
            speeds['truth'].append(true)
            speeds['raw'].append(y)
            speeds['kalman'].append(kf.step(y / to) * to)
            speeds['kalman_with_bias'].append(kfb.step(y / to) * to)
            u = c.on_sample(y, k * T_NS, k * T_NS)[0].u
            kf.command(u)
            kfb.command(u)
            plant.advance(u)
        for kind, o in odo.items():
            o.update(*speeds[kind], k * T)
    truth = odo['truth'].pose
    out = {}
    for kind in KINDS:
        p = odo[kind].pose
        out[kind] = (math.hypot(p.x - truth.x, p.y - truth.y),
                     abs(math.degrees(math.remainder(p.yaw - truth.yaw, 2 * math.pi))))
    kf, kfb = wheels['left'][2], wheels['left'][3]
    return {'sigma': sigma, 'error': error, 'errors': out,
            'dc': {'raw': 1.0, 'kalman': kf.noise_dc_gain(), 'kalman_with_bias': kfb.noise_dc_gain()}}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--seeds', type=int, default=100)
    p.add_argument('--jobs', type=int, default=2)
    args = p.parse_args()
    tasks = [(s, e, seed) for s in NOISE for e in ERRORS for seed in range(args.seeds)]
    with multiprocessing.Pool(args.jobs) as pool:
        runs = []
        for i, r in enumerate(pool.imap_unordered(one, tasks, chunksize=8), 1):
            runs.append(r)
            if i % 50 == 0 or i == len(tasks):
                print(f'speed_estimate: {i}/{len(tasks)} runs', flush=True)
    result: dict = {'seeds': args.seeds, 'drive': '0.4 m/s straight, 42 s'}
    rows = ['| tachometer noise | motors | odometry on | position RMS (m) | heading RMS (deg) '
            '| noise DC gain |', '|---|---|---|---|---|---|']
    for s in NOISE:
        for e in ERRORS:
            rs = [r for r in runs if r['sigma'] == s and r['error'] == e]
            for kind in KINDS:
                pos = math.sqrt(np.mean([r['errors'][kind][0] ** 2 for r in rs]))
                head = math.sqrt(np.mean([r['errors'][kind][1] ** 2 for r in rs]))
                dc = rs[0]['dc'][kind]
                result[f'{s:g} rad/s, {e}, {kind}'] = {'position_rms_m': round(pos, 4),
                                                       'heading_rms_deg': round(head, 3),
                                                       'noise_dc_gain': round(dc, 4)}
                rows.append(f'| {s:g} rad/s | {e} | {kind} | {pos:.4f} | {head:.3f} | {dc:.3f} |')
    write_result('speed_estimate', result, '\n'.join(rows) + '\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
