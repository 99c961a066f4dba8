"""Identification core: PRBS, SRIV against LS, YIC selection, standard errors (Monte Carlo).

Oracles: the known systems that generate the data; scipy's max_len_seq properties.
Rates and ratios measured here are stated in the README.
"""

import zlib

import numpy as np
import pytest
import scipy.signal

from pip_rover_control.ident import (
    IdentificationError,
    PRBSSpec,
    Structure,
    least_squares,
    prbs,
    search,
    sriv,
)
from pip_rover_control.ident.sriv import best_controller_ready, parse_range

U = prbs(PRBSSpec(nbits=9, clock_period=2, operating_points=(0.0,), amplitude=1.0,
                  settle_samples=0, u_min=-1.0, u_max=1.0))            # 1022 samples, +-1
SYSTEMS = {
    'paper_right': ([-0.2507], [0.9572], 1),      # eq. (14)
    'first_delay3': ([-0.8], [0.5], 3),
    'second_delay2': ([-1.5, 0.7], [0.5, 0.3], 2),
}
M = 40


def simulate(name, noise, rel, rng):
    a, b, d = SYSTEMS[name]
    x = scipy.signal.lfilter(np.r_[np.zeros(d), b], np.r_[1.0, a], U)
    e = rng.normal(size=U.size)
    if noise == 'coloured':
        e = scipy.signal.lfilter([1.0], [1.0, -0.95], e)      # AR(1) output noise
    return x + e * rel * x.std() / e.std()


def monte_carlo(name, noise, rel, seed):
    a, b, d = SYSTEMS[name]
    s = Structure(len(a), len(b), d)
    rng = np.random.default_rng(seed)
    S, L, SE = [], [], []
    for _ in range(M):
        y = simulate(name, noise, rel, rng)
        est = sriv(U, y, s)
        S.append(est.theta)
        SE.append(est.std_errors)
        L.append(least_squares(U, y, s).theta)
    return np.r_[a, b], np.array(S), np.array(L), np.array(SE)


def test_prbs_is_a_maximum_length_sequence():
    spec = PRBSSpec(nbits=7, clock_period=3, operating_points=(30.0, 60.0), amplitude=10.0,
                    settle_samples=5)
    u = prbs(spec)
    assert u.size == spec.length == 2 * (5 + 127 * 3)
    seg = u[5:5 + 127 * 3]
    assert set(np.unique(seg)) == {20.0, 40.0}
    bits = seg[::3] > 30
    assert bits.sum() == 64                           # an m-sequence has 2^(n-1) ones
    # Its circular autocorrelation is two-valued: N at lag 0, -1 elsewhere.
    pm = np.where(bits, 1.0, -1.0)
    ac = np.array([pm @ np.roll(pm, k) for k in range(127)])
    assert ac[0] == 127 and np.all(ac[1:] == -1)
    assert np.all(u[:5] == 30.0) and np.all(u[5 + 381:5 + 381 + 5] == 60.0)
    with pytest.raises(ValueError, match='leaves the limits'):
        PRBSSpec(operating_points=(95.0,), amplitude=10.0)


def test_noise_free_data_recovers_the_system_exactly():
    for _name, (a, b, d) in SYSTEMS.items():
        x = scipy.signal.lfilter(np.r_[np.zeros(d), b], np.r_[1.0, a], U)
        est = sriv(U, x, Structure(len(a), len(b), d))
        np.testing.assert_allclose(est.theta, np.r_[a, b], atol=1e-8)
        assert est.rt2 == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize('name', list(SYSTEMS))
@pytest.mark.parametrize('noise, rel', [('white', 0.1), ('white', 0.3), ('coloured', 0.3)])
def test_sriv_monte_carlo_unbiased(name, noise, rel):
    truth, S, L, SE = monte_carlo(name, noise, rel, seed=zlib.crc32(f'{name}{noise}{rel}'.encode()))
    # The mean of M estimates lies within 3.5 of its own standard errors (sd / sqrt(M))
    # of the truth: SRIV is unbiased.  (3.5, not 2: some 30 means are tested, and at 2
    # one of them would stray by chance in a third of the seeds; checked with M = 400.)
    sem = S.std(0) / np.sqrt(M)
    assert np.all(np.abs(S.mean(0) - truth) <= 3.5 * sem), (S.mean(0), truth, sem)
    # And within 2 reported standard errors of a single estimate, comfortably.
    assert np.all(np.abs(S.mean(0) - truth) <= 2 * SE.mean(0))


@pytest.mark.parametrize('name', list(SYSTEMS))
def test_reported_standard_errors_match_the_spread_white_noise(name):
    truth, S, _, SE = monte_carlo(name, 'white', 0.2, seed=11)
    ratio = SE.mean(0) / S.std(0)
    assert np.all((ratio > 0.7) & (ratio < 1.4)), ratio


@pytest.mark.parametrize('name', ['paper_right', 'first_delay3', 'second_delay2'])
def test_ls_is_biased_and_sriv_spread_lower_with_coloured_noise(name):
    truth, S, L, SE = monte_carlo(name, 'coloured', 0.3, seed=5)
    rmse_s = np.sqrt(((S - truth) ** 2).mean(0))
    rmse_l = np.sqrt(((L - truth) ** 2).mean(0))
    # The a parameters carry the LS bias (its regressors contain the noisy past y).
    n = len(SYSTEMS[name][0])
    assert np.all(rmse_s[:n] < 0.6 * rmse_l[:n]), (rmse_s, rmse_l)
    ls_bias = np.abs(L.mean(0) - truth)[:n]
    assert np.any(ls_bias > 3 * SE.mean(0)[:n]), 'LS should be visibly biased here'


@pytest.mark.parametrize('name, noise, rel, min_rate', [
    ('paper_right', 'white', 0.1, 0.8),
    ('paper_right', 'white', 0.3, 0.8),
    ('first_delay3', 'white', 0.3, 0.8),
    ('first_delay3', 'coloured', 0.1, 0.5),
    ('second_delay2', 'white', 0.03, 0.8),
])
def test_yic_picks_the_true_structure_in_most_runs(name, noise, rel, min_rate):
    a, b, d = SYSTEMS[name]
    true = Structure(len(a), len(b), d)
    rng = np.random.default_rng(21)
    runs = 10
    hits = 0
    for _ in range(runs):
        y = simulate(name, noise, rel, rng)
        best = best_controller_ready(search(U, y, range(1, 3), range(1, 3), range(1, d + 2)))
        hits += best.structure == true
    assert hits / runs >= min_rate, f'{name} {noise} {rel}: {hits}/{runs}'


def test_yic_prefers_a_simpler_model_at_lower_snr():
    """Stated limit: at 10 % noise the second-order system's b2 is not well defined enough
    for YIC, which then prefers [2 1 2] although [2 2 2] fits better (higher R_T^2)."""
    rng = np.random.default_rng(1)
    y = simulate('second_delay2', 'white', 0.1, rng)
    entries = search(U, y, range(1, 3), range(1, 3), range(1, 4))
    best = best_controller_ready(entries)
    true = next(e.estimate for e in entries if e.structure == Structure(2, 2, 2))
    assert best.structure == Structure(2, 1, 2)
    assert true.rt2 > best.rt2


@pytest.mark.parametrize('u, y, words', [
    (U[:20], U[:20], 'too few samples'),
    (np.full(500, 3.0), np.ones(500), 'the input is constant'),
    (np.r_[U[:100], np.nan, U[101:]], U, 'non-finite'),
    (U, U[:-3], 'same length'),
    (np.sin(np.arange(1022) * 0.3), np.zeros(1022), 'not persistently exciting'),
])
def test_bad_data_is_a_clear_error(u, y, words):
    with pytest.raises(IdentificationError, match=words):
        sriv(u, y, Structure(2, 2, 1))


def test_unstable_estimate_is_an_error():
    # Data from an unstable system (pole 1.02), short enough to stay finite.
    u = U[:300]
    y = scipy.signal.lfilter([0, 0.5], [1, -1.02], u)
    with pytest.raises(IdentificationError, match='unstable'):
        sriv(u, y, Structure(1, 1, 1))


def test_search_flags_delay_zero_and_ranks_by_yic():
    x = scipy.signal.lfilter([0, 0.9572], [1, -0.2507], U)
    y = x + np.random.default_rng(2).normal(0, 0.05, U.size)
    entries = search(U, y, range(1, 2), range(1, 3), range(0, 2))
    ests = [e.estimate for e in entries if e.estimate is not None]
    assert [e.yic for e in ests] == sorted(e.yic for e in ests)
    assert all(not e.controller_ready for e in ests if e.structure.delay == 0)
    with pytest.raises(IdentificationError, match='delay 0'):
        next(e for e in ests if e.structure.delay == 0).to_model(sample_time_s=0.05)


def test_parse_range():
    assert list(parse_range('1:3', 'NA')) == [1, 2, 3]
    assert list(parse_range('2', 'NA')) == [2]
    with pytest.raises(ValueError, match='empty'):
        parse_range('3:1', 'NA')
    with pytest.raises(ValueError, match='integer or a range'):
        parse_range('x', 'NA')
