"""eq:schedule, eq:band, eq:windows and the Chua oscillator (eq:chua)."""

import numpy as np

from chua_mission.mission import load_mission
from chua_mission.model.oscillator import (
    ChuaParams,
    ChuaStepper,
    chua_f,
    chua_rhs,
    rk4_step,
    state_bank,
)
from chua_mission.model.schedule import RateParams, band, rate, windows

P = ChuaParams(15.6, 28.0, -1.143, -0.714, 12.0)


def test_rate_saturates_inside_band_and_stops():
    rp = RateParams(2.0, 0.5, 2.5, 130.0)
    xi1 = np.linspace(-10, 10, 1001)
    r = rate(0.0, 0.0, xi1, rp)
    assert r.min() == 1.0 and r.max() == 3.0
    assert rate(0.0, 10.0, 1.25, rp) == 2.5  # 2 (1 + 0.5 * 0.5)
    assert rate(5.0, 130.0, 1.25, rp) == 0.0  # stopped at s >= D
    assert rate(5.0, 129.999, -1.25, rp) == 1.5
    assert band(rp) == (1.0, 3.0)
    assert rate(0.0, 0.0, 2.0, RateParams(2.0, 0.0, 2.5, 130.0)) == 2.0  # kappa = 0 baseline


def test_windows_paper():
    w = windows(RateParams(2.0, 0.5, 2.5, 130.0), 55.0)
    np.testing.assert_allclose(w["entry"], (25.0, 75.0))
    np.testing.assert_allclose(w["arrival"], (130 / 3, 130.0))


def test_rate_broadcasts_per_trial_kappa():
    rp = RateParams(2.0, np.array([0.5, 0.0]), 2.5, 130.0)
    np.testing.assert_allclose(rate(0.0, np.zeros(2), np.array([2.5, 2.5]), rp), [3.0, 2.0])


def test_chua_f_is_the_papers_piecewise_linear_function():
    x = np.linspace(-3, 3, 61)
    expect = np.where(np.abs(x) <= 1, -1.143 * x, -0.714 * x + np.sign(x) * (-1.143 + 0.714))
    np.testing.assert_allclose(chua_f(x, -1.143, -0.714), expect, atol=1e-12)


def test_fast_stepper_equals_textbook_rk4():
    rng = np.random.default_rng(0)
    xi = rng.normal(0, 1.5, (50, 3))
    st = ChuaStepper(P, 0.005)
    fast, stages = st.step(xi)
    np.testing.assert_allclose(fast, rk4_step(xi, 0.005, P), atol=1e-13, rtol=0)
    np.testing.assert_allclose(stages[:, 0], xi[:, 0])
    k1 = chua_rhs(xi, P)
    np.testing.assert_allclose(stages[:, 1], xi[:, 0] + 0.0025 * k1[:, 0], atol=1e-14)


def test_bank_is_double_scroll_and_deterministic():
    m = load_mission("missions/paper-30.toml")
    b = m.trials.bank
    bank = state_bank(m.oscillator, b.xi0, b.discard, b.count, b.spacing, b.step)
    assert bank.shape == (40, 3)
    # on the attractor, both scrolls visited: xi_1 of both signs, bounded by ~2.5
    assert (bank[:, 0] > 0.5).any() and (bank[:, 0] < -0.5).any()
    assert np.abs(bank[:, 0]).max() < 3.0
    np.testing.assert_array_equal(bank, state_bank(m.oscillator, b.xi0, b.discard, b.count,
                                                   b.spacing, b.step))


def test_one_run_step_is_the_general_step_bit_for_bit():
    """The generating leader steps one run every period (its own path in step_T, one
    region's map): the same bits as the general path on that run, inside, outside and
    across |xi_1| = 1 (the textbook fallback)."""
    rng = np.random.default_rng(1)
    edge = rng.uniform(0.995, 1.005, 200) * rng.choice([-1, 1], 200)
    xs = np.concatenate([rng.normal(0, 1.5, (400, 3)),
                         np.column_stack([edge, rng.normal(0, 1, (200, 2))])])
    st = ChuaStepper(P, 0.005)
    crossed = 0
    a = xs[-1].reshape(3, 1)
    for x in list(xs) + [None] * 3000:  # the random states, then a trajectory from the last
        xT = np.ascontiguousarray((x if x is not None else a[:, 0]).reshape(3, 1))
        a, stages = st.step_T(xT)
        b, stages_b = st._step_many(xT)
        assert a.tobytes() == b.tobytes() and stages.tobytes() == stages_b.tobytes()
        crossed += bool((np.abs(stages) > 1).any() and (np.abs(stages) <= 1).any())
    assert crossed > 20  # the textbook fallback was taken
