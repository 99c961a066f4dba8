"""rover_sim's plant: the reality gaps (radius, slip, tachometer gain and bias, static
friction) against closed forms, and their parameters changed live on the node."""

import math

import numpy as np
import pytest

from helpers import make_node, spin_until
from pip_rover_common.kinematics import DriveGeometry, Pose2D
from pip_rover_control.tdc.model import Y_UNITS_TO_RAD_S
from pip_rover_sim.plant import PAPER_MODELS, MotorConfig, RoverPlant, SimConfig

RPM = Y_UNITS_TO_RAD_S['rpm']


def _steady(plant, u, n=400):
    for _ in range(n):
        plant.step({'left': u[0], 'right': u[1]})


def test_per_wheel_radius_and_slip_drive_the_closed_form_arc():
    """At constant wheel speed w: V = w (r_l (1 - s_l) + r_r (1 - s_r)) / 2 and
    Omega = w (r_r (1 - s_r) - r_l (1 - s_l)) / H, so the pose runs round a circle."""
    model = PAPER_MODELS['left']
    cfg = SimConfig(left=MotorConfig(model, radius_m=0.1, slip=0.05),
                    right=MotorConfig(model, radius_m=0.102),
                    geometry=DriveGeometry(0.1, 0.5))
    plant = RoverPlant(cfg)
    _steady(plant, (30.0, 30.0))
    w = plant.true_speed_rad_s('left')
    assert w == pytest.approx(plant.true_speed_rad_s('right'))
    assert w == pytest.approx(30.0 * model.dc_gain * RPM, rel=1e-9)
    vl, vr = 0.1 * w * 0.95, 0.102 * w
    V, W = plant.twist()
    assert V == pytest.approx((vl + vr) / 2) and W == pytest.approx((vr - vl) / 0.5)
    # From here on the pose follows the circle exactly (constant twist, exact arcs).
    p0, n, T = plant.pose, 200, 0.05
    _steady(plant, (30.0, 30.0), n)
    R, dth = V / W, W * n * T
    want = Pose2D(p0.x + R * (math.sin(p0.yaw + dth) - math.sin(p0.yaw)),
                  p0.y - R * (math.cos(p0.yaw + dth) - math.cos(p0.yaw)), p0.yaw + dth)
    assert (plant.pose.x, plant.pose.y, plant.pose.yaw) == pytest.approx(
        (want.x, want.y, want.yaw), abs=1e-9)


def test_tachometer_gain_and_bias_and_quantisation():
    model = PAPER_MODELS['right']
    cfg = SimConfig(left=MotorConfig(PAPER_MODELS['left'], tach_gain=1.02, tach_bias_rad_s=-0.1),
                    right=MotorConfig(model), tach_quantum_rad_s=0.1)
    plant = RoverPlant(cfg)
    _steady(plant, (20.0, 20.0))
    wl = plant.true_speed_rad_s('left')
    assert plant.measured['left'] == pytest.approx(0.1 * round((1.02 * wl - 0.1) / 0.1))
    assert plant.measured['right'] == pytest.approx(0.1 * round(plant.true_speed_rad_s('right') / 0.1))


def test_dead_zone_subtracts_as_static_friction():
    cfg = SimConfig(left=MotorConfig(PAPER_MODELS['left'], dead_zone_percent=5.0),
                    right=MotorConfig(PAPER_MODELS['right'], dead_zone_percent=5.0))
    plant = RoverPlant(cfg)
    assert plant.actuate('left', 4.0) == 0.0
    assert plant.actuate('left', 30.0) == pytest.approx(25.0)
    assert plant.actuate('left', -30.0) == pytest.approx(-25.0) or cfg.left.u_min == 0.0
    _steady(plant, (30.0, 30.0))
    assert plant.true_speed_rad_s('left') == pytest.approx(25.0 * PAPER_MODELS['left'].dc_gain * RPM)


def test_sample_noise_is_a_function_of_the_sample_alone_and_standard_normal():
    """Read in any order, across blocks, from a fresh or a used stream: the same values;
    10^4 samples are standard normal, and streams, seeds and blocks are uncorrelated."""
    from scipy import stats

    from pip_rover_sim.plant import NOISE_BLOCK, SampleNoise
    ks = [0, 5, NOISE_BLOCK - 1, NOISE_BLOCK, 3 * NOISE_BLOCK + 7, 5]
    fresh = [SampleNoise(0, 2)(7, k) for k in ks]
    used = SampleNoise(0, 2)
    assert [used(7, k) for k in reversed(ks)] == fresh[::-1]
    n = 40 * NOISE_BLOCK
    tach, slip, other_seed = (np.array([SampleNoise(stream, 2)(seed, k) for k in range(n)])
                              for stream, seed in ((0, 7), (1, 7), (0, 8)))
    for z in (tach, slip, other_seed):
        assert stats.kstest(z.ravel(), 'norm').pvalue > 1e-3
    pairs = [(tach[:, 0], tach[:, 1]), (tach[:, 0], slip[:, 0]), (tach[:, 0], other_seed[:, 0]),
             (tach[:-NOISE_BLOCK, 0], tach[NOISE_BLOCK:, 0])]      # a block and the next
    for a, b in pairs:
        assert abs(np.corrcoef(a, b)[0, 1]) < 4.0 / math.sqrt(len(a))
    with pytest.raises(ValueError, match='0 or more'):
        used(7, -1)


def test_slip_noise_is_drawn_by_sample_and_bounded():
    cfg = SimConfig(left=MotorConfig(PAPER_MODELS['left'], slip=0.02), slip_noise_std=0.05, seed=3)
    a, b = RoverPlant(cfg), RoverPlant(cfg)
    assert a.slip(17) == b.slip(17) and a.slip(17) != a.slip(18)
    assert all(0.0 <= s <= 0.99 for k in range(200) for s in a.slip(k))
    with pytest.raises(ValueError, match='slip'):
        MotorConfig(PAPER_MODELS['left'], slip=1.0)


@pytest.mark.ros
def test_reality_gap_parameters_change_live_and_are_validated(executor):
    from rclpy.parameter import Parameter

    from pip_rover_sim.sim_node import RoverSimNode
    sim = make_node(executor, RoverSimNode, 'rover_sim', {'fast': True})
    spin_until(executor, lambda: sim.plant is not None)
    ok = sim.set_parameters([Parameter('left.radius_m', value=0.102),
                             Parameter('right.slip', value=0.05),
                             Parameter('left.tach_gain', value=1.02),
                             Parameter('right.tach_bias_rad_s', value=0.1),
                             Parameter('slip_noise_std', value=0.01)])
    assert all(r.successful for r in ok), [r.reason for r in ok]
    cfg = sim.plant.config
    assert cfg.radius('left') == 0.102 and cfg.radius('right') == 0.1
    assert cfg.right.slip == 0.05 and cfg.left.tach_gain == 1.02 and cfg.slip_noise_std == 0.01
    bad = sim.set_parameters([Parameter('right.slip', value=0.95)])       # outside its range
    assert not bad[0].successful
    assert sim.plant.config.right.slip == 0.05                             # nothing changed
    for p in sim.describe_parameters(['left.slip', 'left.radius_m', 'dead_zone_percent']):
        assert p.description and p.floating_point_range


def test_an_unstable_sim_model_is_blamed_on_its_own_parameter():
    """left.a [-3.0] is refused as left.a's own fault, not as 'pole_mismatch 1.0 makes the
    motor unstable'."""
    from pip_rover_control.tdc import TransferFunction
    from pip_rover_sim.plant import MotorConfig
    with pytest.raises(ValueError, match=r'^left.a \[-3.0\] has an open-loop pole at 3 '):
        MotorConfig(TransferFunction(a=[-3.0], b=[1.0]), side='left')
    with pytest.raises(ValueError, match=r'^right.pole_mismatch 5.0 makes the motor unstable'):
        MotorConfig(TransferFunction(a=[-0.25], b=[1.0]), pole_mismatch=5.0, side='right')
