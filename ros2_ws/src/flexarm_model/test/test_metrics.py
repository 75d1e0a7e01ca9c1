"""Metrics against synthetic signals whose values are known in closed form."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexarm_model import metrics as M

C_SAG = 0.117  # m, static tip sag amplitude used for the synthetic static deflection


def static(theta):
    return -C_SAG * np.cos(theta)


def test_rmse_of_sine_over_whole_periods():
    t = np.linspace(0.0, 2.0, 20001)
    A, f = 3e-3, 5.0
    assert M.time_rmse(t, A * np.sin(2 * math.pi * f * t)) == pytest.approx(A / math.sqrt(2), rel=1e-6)


def test_rmse_is_time_weighted_on_nonuniform_grid():
    # x = t on [0, 1]: sqrt(∫t² dt) = 1/sqrt(3); a grid dense near 0 would bias a sample RMSE.
    t = np.linspace(0, 1, 4001) ** 3
    assert M.time_rmse(t, t) == pytest.approx(1 / math.sqrt(3), rel=1e-5)
    assert np.sqrt(np.mean(t * t)) < 0.5  # the naive sample RMSE is far off


def test_rmse_skips_nan_intervals_and_rejects_bad_time():
    t = np.arange(10.0)
    x = np.full(10, 2.0)
    x[4] = np.nan
    assert M.time_rmse(t, x) == pytest.approx(2.0)
    assert math.isnan(M.time_rmse(t, np.full(10, np.nan)))
    with pytest.raises(ValueError):
        M.time_rmse(t[::-1], x)
    with pytest.raises(ValueError):
        M.time_rmse(t, x[:5])


@settings(max_examples=50, deadline=None)
@given(c=st.floats(-1e3, 1e3), k=st.floats(0.1, 10), n=st.integers(3, 200))
def test_rmse_properties(c, k, n):
    t = np.sort(np.random.default_rng(n).uniform(0, 5, n))
    t[-1] = t[0] + 1.0 if t[-1] == t[0] else t[-1]
    x = np.full(n, c)
    assert M.time_rmse(t, x) == pytest.approx(abs(c), rel=1e-9, abs=1e-12)
    y = np.sin(t)
    assert M.time_rmse(t, k * y) == pytest.approx(k * M.time_rmse(t, y), rel=1e-9)
    assert M.time_rmse(t + 100.0, y) == pytest.approx(M.time_rmse(t, y), rel=1e-9)


def ramp_run(B=2e-3, Omega=2 * math.pi * 2.0, T=4.0, dt=1e-4):
    """θ ramps 10°→60° over [0, T]; ω = ω_s(θ) + B sin(Ωt) (pure dynamic sine)."""
    t = np.arange(0.0, T + dt / 2, dt)
    th0, th1 = math.radians(10), math.radians(60)
    thdot = (th1 - th0) / T
    theta = th0 + thdot * t
    dyn = B * np.sin(Omega * t)
    w = static(theta) + dyn
    wdot = C_SAG * np.sin(theta) * thdot + B * Omega * np.cos(Omega * t)
    return t, theta, np.full_like(t, thdot), w, wdot


def test_dynamic_rate_removes_static_sag_rate():
    t, theta, thdot, w, wdot = ramp_run()
    B, Om = 2e-3, 2 * math.pi * 2.0
    wd = M.dynamic_tip_deflection(theta, w, static)
    np.testing.assert_allclose(wd, B * np.sin(Om * t), atol=1e-12)
    for s in (static, M.static_deflection_interpolant(lambda th: -C_SAG * math.cos(th)), static(theta)):
        rate = M.dynamic_tip_deflection_rate(t, theta, w, s, tip_deflection_rate=wdot, theta_dot=thdot)
        assert M.time_rmse(t, rate) == pytest.approx(B * Om / math.sqrt(2), rel=2e-4)
    # without ω̇(L): numerical derivative of ω_dyn gives the same
    rate = M.dynamic_tip_deflection_rate(t, theta, w, static)
    assert M.time_rmse(t, rate) == pytest.approx(B * Om / math.sqrt(2), rel=1e-3)


def test_static_interpolant_matches_function_and_slope():
    f = M.static_deflection_interpolant(lambda th: -C_SAG * math.cos(th))
    th = np.linspace(0, math.pi / 2, 37)
    np.testing.assert_allclose(f(th), static(th), atol=1e-8)
    np.testing.assert_allclose(f.derivative(th), C_SAG * np.sin(th), atol=1e-6)


def test_compute_metrics_raw_vs_dynamic():
    t, theta, thdot, w, wdot = ramp_run()
    B, Om = 2e-3, 2 * math.pi * 2.0
    r = M.compute_metrics(
        t, theta, theta_dot=thdot, tip_deflection=w, tip_deflection_rate=wdot, static_tip_deflection=static
    )
    assert r.tip_rate_rmse_dynamic == pytest.approx(B * Om / math.sqrt(2), rel=2e-4)
    assert r.max_tip_deflection_dynamic == pytest.approx(B, rel=1e-6)
    # raw: ∫(a(t) + BΩcosΩt)² = ∫a² + cross + (BΩ)²T/2, evaluated by fine quadrature independently
    raw_ref = math.sqrt(np.trapezoid(wdot**2, t) / t[-1])
    assert r.tip_rate_rmse_raw == pytest.approx(raw_ref, rel=1e-9)
    assert r.tip_rate_rmse_raw > r.tip_rate_rmse_dynamic  # the sag rate adds to the raw figure
    assert r.max_tip_deflection_raw == pytest.approx(np.max(np.abs(w)))
    assert any("theta_d absent" in s for s in r.missing)
    assert any("theta_T absent" in s for s in r.missing)


def test_tracking_torque_energy_known_values():
    t = np.linspace(0, 2.0, 2001)
    theta = 0.3 + 0.1 * t
    e = 0.01
    tau = np.full_like(t, 500.0)
    tau[1000] = 900.0  # one spike: peak 900, largest step 400
    r = M.compute_metrics(t, theta, theta_dot=np.full_like(t, 0.1), theta_d=theta + e, torque=tau)
    assert r.tracking_rmse_deg == pytest.approx(math.degrees(e), rel=1e-9)
    assert r.max_tracking_error_deg == pytest.approx(math.degrees(e), rel=1e-9)
    assert r.peak_torque == 900.0
    assert r.max_torque_step == pytest.approx(400.0)
    # ∫|τθ̇|dt = 500·0.1·2 + the spike's trapezoid area 400·0.1·dt
    assert r.hub_work_abs == pytest.approx(100.0 + 400 * 0.1 * 1e-3, rel=1e-9)
    assert any("tip_deflection absent" in s for s in r.missing)


def test_segment_moves_ignores_repeats_and_nan():
    t = np.arange(10.0)
    th_T = np.array([np.nan, np.nan, 0.5, 0.5, 0.5, 0.5 + 1e-9, 1.0, 1.0, 0.2, 0.2])
    theta = np.zeros(10)
    mv = M.segment_moves(t, th_T, theta)
    assert [m.i_start for m in mv] == [2, 6, 8]
    assert [m.i_end for m in mv] == [6, 8, 10]
    assert mv[1].theta_target == 1.0 and mv[2].t_end == 9.0
    # the first target equal to the current θ is a hold, not a move
    assert [m.i_start for m in M.segment_moves(t, th_T, np.full(10, 0.5))] == [6, 8]


def test_settling_time_exponential_approach():
    """θ_T steps 0→0.5 rad at t=1; e_T = 0.5 e^{-(t-1)/τ}; ω_dyn = B e^{-(t-1)/τw}.
    Settling = max(τ ln(0.5/band_e), τw ln(B/band_w)) after the step."""
    dt = 1e-4
    t = np.arange(0.0, 8.0, dt)
    tau, tau_w, B = 0.4, 0.7, 5e-3
    s = np.clip(t - 1.0, 0, None)
    theta_T = np.where(t >= 1.0, 0.5, np.nan)
    theta = np.where(t >= 1.0, 0.5 * (1 - np.exp(-s / tau)), 0.0)
    w_dyn = np.where(t >= 1.0, B * np.exp(-s / tau_w), 0.0)
    be = math.radians(0.1)
    expect_e = tau * math.log(0.5 / be)
    expect_w = tau_w * math.log(B / 1e-3)
    r = M.compute_metrics(
        t,
        theta,
        theta_T=theta_T,
        theta_d=np.where(t >= 1.0, 0.5, 0.0),
        tip_deflection=static(theta) + w_dyn,
        static_tip_deflection=static,
    )
    assert r.n_moves == 1 and r.n_unsettled == 0
    assert r.settling_time_max == pytest.approx(max(expect_e, expect_w), abs=2 * dt)
    mv = r.moves[0]
    assert mv.motion_end_time == pytest.approx(0.0)  # θ_d jumps to θ_T at once
    assert mv.max_dynamic_deflection_after == pytest.approx(B, rel=1e-6)
    # angle band only (no ω): τ ln(0.5/band)
    r2 = M.compute_metrics(t, theta, theta_T=theta_T)
    assert r2.settling_time_max == pytest.approx(expect_e, abs=2 * dt)


def test_unsettled_move_is_nan_not_a_number():
    t = np.linspace(0, 3, 3001)
    theta = np.zeros_like(t)
    theta_T = np.full_like(t, 1.0)  # never reached
    r = M.compute_metrics(t, theta, theta_T=theta_T)
    assert r.n_moves == 1 and r.n_unsettled == 1
    assert math.isnan(r.settling_time_max) and math.isnan(r.moves[0].settling_time)
    d = r.to_dict()
    assert d["settling_time_max"] is None and d["moves"][0]["settling_time"] is None


def test_nan_in_deflection_is_not_settled():
    t = np.linspace(0, 2, 201)
    th_T = np.full_like(t, 0.1)
    theta = np.full_like(t, 0.1)
    w = np.zeros_like(t)
    w[-1] = np.nan  # unknown at the end: cannot claim settled
    assert math.isnan(M.settling_time(t, th_T - theta, w))
    w[-1] = 0.0
    assert M.settling_time(t, th_T - theta, w) == 0.0


def test_too_short_and_shape_errors():
    r = M.compute_metrics([0.0], [0.0])
    assert r.missing and math.isnan(r.duration)
    with pytest.raises(ValueError):
        M.compute_metrics([0.0, 1.0], [0.0, 1.0], torque=[1.0])
    with pytest.raises(ValueError):
        M.compute_metrics([0.0, np.nan], [0.0, 1.0])
