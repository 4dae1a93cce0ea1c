"""The identified vehicle models: the fit, the shipped profiles and their data."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from chua_mission.errors import ConfigError
from chua_mission.model.identify import evaluate, fit_response, parse_steps, predict, tolerance
from chua_mission.model.response import ResponseModel, Setpoints, simulate
from chua_mission.profiles import load_profile, resolve_profile

VEHICLES = Path(__file__).resolve().parents[2] / "vehicles"
SHIPPED = ("px4-sih", "arducopter-sitl")


def _series(name: str):
    prof = resolve_profile(name)
    return prof, parse_steps((VEHICLES / prof.response_data).read_text(), prof.response_data)


# ArduCopter's dead time is chosen by a grid search (one fit per grid point): slow
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow)
                                  if n == "arducopter-sitl" else n for n in SHIPPED])
def test_refit_of_the_shipped_data_gives_the_shipped_numbers(name):
    prof, series = _series(name)
    assert prof.response_free, "the profile names the parameters its fit left free"
    fixed = {k: getattr(prof.response, k) for k in ("drag_per_s", "acc_max", "jerk_max")
             if k not in prof.response_free}
    grid = None if prof.response_fit_dead_time == "grid" else \
        np.array([prof.response.dead_time_s])  # chosen outside the fit: fit the rest at it
    fit = fit_response(series, prof.response_free, fixed, dead_times=grid)
    assert fit.model.dead_time_s == pytest.approx(prof.response.dead_time_s, abs=1e-9)
    for k in prof.response_free:
        assert getattr(fit.model, k) == pytest.approx(getattr(prof.response, k), rel=2e-3), k


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_model_reproduces_every_sample(name):
    prof, series = _series(name)
    res = evaluate(prof.response, series)
    err = np.abs(res.predicted - series.v)
    bad = np.flatnonzero(err > tolerance(series.v))
    assert bad.size == 0, [(series.phase[i], series.phase_t[i], series.v[i],
                            round(float(res.predicted[i]), 3)) for i in bad]
    # and the 2 m/s step itself from 0.5 s on (speed >= 0.75 m/s): 10 % of the speed within
    # 11 % (ArduCopter's jerk-limited S-curve is the one place a first-order loop strains; PX4's
    # onset at 0.3-0.4 s rises up to 0.08 m/s early: its dead time is held at 0.20 s for the
    # closed loop, vehicles/px4-sih.toml)
    step = np.array([p == "vel_step" for p in series.phase]) & (series.phase_t >= 0.5)
    rel = err[step] / np.abs(series.v[step])
    assert rel.max() < 0.11, rel.max()


def test_pure_first_order_without_delay_does_not_pass_on_px4():
    """A fit that is wrong (no dead time, no drag, unit gains) must fail the tolerance: the
    test of the shipped model can fail."""
    _, series = _series("px4-sih")
    fit = fit_response(series, ["velocity_loop_gain"], dead_times=[0.0])
    assert not fit.within_tolerance
    assert fit.worst_error > 0.5


def test_px4_needs_drag_and_arducopter_does_not():
    px4 = resolve_profile("px4-sih").response
    ap = resolve_profile("arducopter-sitl").response
    # PX4 reaches ~1.6 of 2 m/s in 4 s (drag), then creeps on (its velocity integral)
    sp = Setpoints(0.02, np.full(500, 2.0), np.zeros(500), np.ones(500, dtype=bool))
    v = simulate(px4.as_vector()[None], sp)[:, 0]
    assert 1.45 < v[199] < 1.75 and v[-1] > v[199]
    assert px4.velocity_loop_integral_gain > 0 and ap.velocity_loop_integral_gain == 0
    assert ap.steady_state_gain == 1.0
    assert ap.acceleration_gain == pytest.approx(0.95, abs=0.05)  # measured 0.99 m/s^2
    assert px4.acceleration_gain / px4.drag_per_s < 1.2  # drag-limited acceleration-only


@pytest.mark.slow
def test_the_fit_recovers_a_velocity_integral_from_its_own_response():
    """Data made by a model with the integral (PX4's PID) on the shipped step sequence: the
    fit with the integral free finds it; without it the fit is worse."""
    _, series = _series("px4-sih")
    truth = ResponseModel(0.2, 1.8, 0.8, 0.65, 0.7, velocity_loop_integral_gain=0.3)
    made = replace(series, v=predict(truth, series))
    free = ("velocity_loop_gain", "drag_per_s", "acceleration_ff_gain", "acceleration_gain")
    fit = fit_response(made, free + ("velocity_loop_integral_gain",))
    assert fit.model.dead_time_s == pytest.approx(0.2, abs=1e-9)
    assert fit.model.velocity_loop_integral_gain == pytest.approx(0.3, rel=0.02)
    assert fit.rms < 1e-3 < fit_response(made, free).rms


def _with_follow(series, accel: float = 1.0, lead_s: float = 0.26):
    """``series`` with a 3 s ``follow`` phase and a 4 s stop after it, 10 Hz, as the step
    test records them (the sent velocity per row); their velocities still to be made."""
    t0 = float(series.t[-1]) + 0.1
    pt = np.arange(70) / 10.0
    fol = pt < 3.0
    vsp = np.where(fol, 0.6 * accel * pt + lead_s * accel, 0.0)  # what a vehicle at 0.6 A gets
    return replace(
        series, t=np.concatenate([series.t, t0 + pt]),
        phase=series.phase + tuple("follow" if f else "stop4" for f in fol),
        phase_t=np.concatenate([series.phase_t, np.where(fol, pt, pt - 3.0)]),
        vsp=np.concatenate([series.vsp, vsp]),
        asp=np.concatenate([series.asp, np.where(fol, accel, np.nan)]),
        v=np.concatenate([series.v, np.zeros(70)]), durations={}, rows=())


def test_the_feedforward_gain_is_fitted_in_the_followers_form():
    """A vehicle whose feedforward meets the followers' setpoint form (velocity one delay and
    one period ahead, the acceleration as feedforward) at 0.5 and a ramp at 0.85: the fit
    takes the followers' 0.5 from the follow phase and the rest from the other phases (fitted
    together, the ramp and the follow phase would share one gain)."""
    _, shipped = _series("px4-sih")
    series = _with_follow(shipped)
    ramp = ResponseModel(0.2, 3.7, 1.3, 0.85, 1.0, velocity_loop_integral_gain=0.5)
    follow = replace(ramp, acceleration_ff_gain=0.5)
    late = np.array([p in ("follow", "stop4") for p in series.phase])
    made = replace(series, v=np.where(late, predict(follow, series), predict(ramp, series)))
    sp = made.setpoints()
    k = int(round((made.t[late][0] + 1.0) / sp.dt))
    assert sp.vsp[k] == pytest.approx(0.6 + 0.26, abs=0.01)  # the recorded velocity, not a ramp
    # after the last sample (2.9 s) the setpoint rises on to the phase's end (held: 2.0 m/s)
    k_end = int(round((made.t[late][0] + 2.98) / sp.dt))
    assert sp.vsp[k_end] == pytest.approx(0.6 * 2.98 + 0.26, abs=0.01)
    free = ("velocity_loop_gain", "drag_per_s", "acceleration_ff_gain", "acceleration_gain",
            "velocity_loop_integral_gain")
    fit = fit_response(made, free, dead_times=np.array([0.2]))
    assert fit.model.acceleration_ff_gain == pytest.approx(0.5, rel=0.02)
    for name in ("velocity_loop_gain", "drag_per_s", "acceleration_gain"):
        assert getattr(fit.model, name) == pytest.approx(getattr(ramp, name), rel=0.02), name
    err = np.abs(fit.predicted - made.v)
    assert err[late].max() < 0.01 and fit.within_tolerance  # the ramp at 0.5: 0.1 m/s off


def test_old_profiles_get_the_delay_free_first_order_loop():
    prof = resolve_profile("px4-multicopter")
    assert prof.response == ResponseModel(velocity_loop_gain=prof.velocity_loop_gain)
    assert prof.response.dead_time_s == 0.0 and math.isinf(prof.response.acc_max)


@pytest.mark.parametrize("line,field,rule", [
    ("dead_time_s = -0.1", "response.dead_time_s", ">= 0"),
    ("velocity_loop_gain_per_s = 0", "response.velocity_loop_gain_per_s", "> 0"),
    ("drag_per_s = \"x\"", "response.drag_per_s", "must be a number"),
    ("acc_max_mps2 = 0", "response.acc_max_mps2", "> 0"),
    ("dead_tme_s = 0.1", "response.dead_tme_s", "not a known field"),
    ("fit_free = [\"bogus\"]", "response.fit_free", "must be an array of names"),
])
def test_bad_response_fields_name_field_value_rule(tmp_path, line, field, rule):
    text = (VEHICLES / "px4-multicopter.toml").read_text() + f"\n[response]\n{line}\n"
    p = tmp_path / "p.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_profile(p)
    msg = str(exc.value)
    assert field in msg and rule in msg


def test_parse_steps_rejects_bad_rows():
    with pytest.raises(ConfigError, match="columns"):
        parse_steps("a,b\n1,2\n")
    text = (VEHICLES / "data" / "px4-sih-steps.csv").read_text().replace(
        "vel_step,5,0.3,0.3,2,,", "vel_step,5,0.3,0.3,2x,,", 1)
    with pytest.raises(ConfigError, match="vsp_mps.*must be a number"):
        parse_steps(text)


def test_the_measured_sweep_shows_the_tilt_the_shipped_model_lacks():
    """PX4 SIH's sweep (vehicles/data/px4-sih-identify-sweep-steps.csv, docs/vehicle-models.md):
    the sweep rows sit at the setpoint rate; the vehicle answers 3 Hz at under a fifth of its
    1 Hz answer, the shipped `px4-sih` model at over 0.8; a first-order tilt lag brings the
    model's 3 Hz answer down, monotonically with the lag."""
    from chua_mission.model.identify import sweep_table

    series = parse_steps((VEHICLES / "data" / "px4-sih-identify-sweep-steps.csv")
                         .read_text())
    t3 = series.t[[p == "sweep_3" for p in series.phase]]
    assert np.median(np.diff(t3)) == pytest.approx(0.02, abs=1e-3)
    shipped = resolve_profile("px4-sih").response
    table = {row[0]: row[1:] for row in sweep_table(series, shipped)}
    assert sorted(table) == [0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0]
    measured = {f: g for f, (g, _, _, _) in table.items()}
    assert measured[3.0] < 0.2 * measured[1.0] and measured[3.5] < 0.2 * measured[1.0]
    assert table[3.0][2] > 0.8 and table[3.5][2] > 0.8  # the model follows fully
    answers = [dict((r[0], r[3]) for r in sweep_table(series, replace(
        shipped, acceleration_lag_s=lag)))[3.0] for lag in (0.0, 0.1, 0.2)]
    assert answers[0] > answers[1] > answers[2]
