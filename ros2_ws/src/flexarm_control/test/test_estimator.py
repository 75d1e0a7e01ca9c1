"""Estimators against the model's truth in closed loop, with a tracker beam loss."""

import math

import numpy as np
import pytest

from flexarm_control.core import ControllerConfig
from flexarm_control.estimator import ModalObserver, TipModeReconstruction, make_estimator
from flexarm_experiments.sim_loop import cpt_up_down, run_move
from flexarm_model.arm import ArmModel
from flexarm_model.params import ArmParams

P = ArmParams()


def _rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


@pytest.fixture(scope="module")
def runs():
    sched, T = cpt_up_down(t_move=4.0, t_rest=0.5, t0=0.3)
    out = {}
    for kind in ("observer", "tip_mode"):
        # the pure modal observer here (no disturbance state): its figures against truth
        opts = {"sigma_bias": 0.0} if kind == "observer" else {}
        out[kind] = run_move(
            P,
            P,
            ControllerConfig(estimator=kind, estimator_options=opts),
            sched,
            T,
            math.radians(10),
            beam_loss=((2.0, 3.5),),
        )
    return out


def test_observer_tracks_truth_and_predicts_through_beam_loss(runs):
    r = runs["observer"]
    loss = (r.t >= 2.0) & (r.t < 3.5)
    # Predicting through the loss and only then: the tracker's last sample counts for
    # safety.tip_timeout (20 ms) and reaches the controller one tick late (lock-step).
    lim = ControllerConfig().limits
    inside = (r.t >= 2.0 + lim.tip_timeout + 2e-3) & (r.t < 3.5)
    outside = (r.t >= 2e-3) & ((r.t < 2.0) | (r.t >= 3.5 + 2e-3))
    assert r.predicting[inside].all() and not r.predicting[outside].any()
    assert r.armed.all()
    # root moment: ~1.4 kN m signal, estimate within a few N m (encoder 18 bit, load cell 2 N m noise)
    assert _rms(r.root_moment_est - r.root_moment_true) < 3.0
    # tip deflection during 1.5 s without the tracker: model prediction stays within 0.5 mm
    assert _rms((r.tip_est - r.tip_true)[loss]) < 5e-4
    assert r.rmse_deg() < 0.01


def test_observer_beats_the_simplest_reconstruction(runs):
    o, s = runs["observer"], runs["tip_mode"]
    for est, true in (
        ("root_moment_est", "root_moment_true"),
        ("tip_rate_est", "tip_rate_true"),
        ("tip_est", "tip_true"),
    ):
        assert _rms(getattr(o, est) - getattr(o, true)) < 0.5 * _rms(getattr(s, est) - getattr(s, true))
    assert o.rmse_deg() < s.rmse_deg()


def test_disturbance_state_makes_tracking_robust_to_model_error():
    # controller's model 20 % light in every parameter the paper lists (E, I, m, L, M)
    wrong = P.replace(E=0.8 * P.E, I=0.8 * P.I, rho=0.8 * P.rho, L=0.8 * P.L, M=0.8 * P.M)
    sched, T = cpt_up_down(t_move=4.0, t_rest=0.5, t0=0.3)
    plain = run_move(P, wrong, ControllerConfig(estimator_options={"sigma_bias": 0.0}), sched, T, math.radians(10))
    robust = run_move(P, wrong, ControllerConfig(), sched, T, math.radians(10))
    assert robust.armed.all()
    assert robust.rmse_deg() < 0.1875
    assert robust.rmse_deg() < 0.5 * plain.rmse_deg()


def test_open_loop_observer_converges_from_wrong_start():
    m = ArmModel(P, 4, 1e-3)
    obs = ModalObserver(P, sigma_bias=0.0)
    x = m.equilibrium(0.5)
    tau = m.holding_torque(0.5) + 100.0  # excite
    obs.reset(0.45)  # 3 deg off, wrong deflection
    errs = []
    for k in range(3000):
        o = m.outputs(x, tau)
        e = obs.update(o.theta, tau, o.tip_deflection, k * 1e-3)
        errs.append(e.root_moment - o.root_moment)
        x = m.step(x, tau if k < 100 else m.holding_torque(o.theta))
        tau = tau if k < 100 else m.holding_torque(o.theta)
    assert abs(errs[-1]) < 1.0 and abs(errs[0]) > 10.0


@pytest.mark.parametrize("kind", ["observer", "tip_mode"])
def test_non_finite_input_is_refused_not_propagated(kind):
    est = make_estimator(kind, P)
    est.reset(0.3)
    with pytest.raises(ValueError, match="not finite"):
        est.update(float("nan"), 100.0, -0.1, 0.0)
    e = est.update(0.3, 1300.0, float("nan"), 0.001)  # NaN tip = beam loss
    assert e.predicting
    assert all(math.isfinite(v) for v in (e.theta, e.theta_dot, e.tip_deflection, e.root_moment))


def test_unknown_estimator_refused():
    with pytest.raises(ValueError, match="observer"):
        make_estimator("magic", P)
    with pytest.raises(ValueError):
        ModalObserver(P, sigma_tip=0.0)
    with pytest.raises(ValueError):
        TipModeReconstruction(P, rate_cutoff_hz=-1)


@pytest.mark.parametrize("factors", [{"E": 0.9, "M": 1.1}, {"L": 1.1, "E": 0.9}, {"L": 0.9, "rho": 0.9}])
def test_observer_reset_at_rest_takes_the_measured_torque_and_sag_as_the_model_error(factors):
    # At rest on a plant up to 10 % off in each parameter (the sag then differs by -31..+52 %),
    # the measured holding torque and sag are the plant model's own; the observer, told them at
    # reset, reads no motion: its root moment is the hub reaction that holds the arm (-torque)
    # and its tip the sag.
    th = math.radians(20.0)
    plant = ArmModel(P.scaled(**factors), n_modes=4)
    tau, w = plant.holding_torque(th), float(plant.static_tip_deflection(th))
    obs = ModalObserver(P, n_modes=4, sigma_bias=0.0)
    obs.reset(th, tau, 0.0, holding_torque=tau)
    for k in range(1, 200):
        est = obs.update(th, tau, w, k * 1e-3)
    assert est.root_moment == pytest.approx(-tau, abs=1.0)
    assert est.tip_deflection == pytest.approx(w, abs=1e-5)
    assert abs(est.tip_deflection_rate) < 1e-5 and abs(est.theta_dot) < 1e-5
    # without them the same readings look like a deflection the model must explain
    obs.reset(th, tau, 0.0)
    for k in range(1, 200):
        est = obs.update(th, tau, w, k * 1e-3)
    assert abs(est.root_moment + tau) > 20.0
