"""ControllerCore: safety (stale, NaN, range, tracking error, e-stop latch), safe outputs, both laws."""

import math

import numpy as np
import pytest

from flexarm_control.core import ControllerConfig, ControllerCore
from flexarm_control.laws import PDEGains
from flexarm_experiments.sim_loop import cpt_up_down, run_move
from flexarm_model.arm import ArmModel
from flexarm_model.params import ArmParams

P = ArmParams()
M = ArmModel(P, 4, 1e-3)
TH = 0.5
TAU = M.holding_torque(TH)


def _core(**kw):
    c = ControllerCore(P, ControllerConfig(**kw))
    out = c.step(0.0, (TH, 0.0, TAU, 0.0), (M.static_tip_deflection(TH), 0.0))
    assert out.armed and math.isfinite(out.tau)
    return c


def test_arms_bumplessly_holding_the_measured_angle():
    c = _core()
    out = c.step(0.001, (TH, 0.0, TAU, 0.001), (M.static_tip_deflection(TH), 0.001))
    assert out.theta_d == pytest.approx(TH)
    assert out.tau == pytest.approx(TAU, rel=1e-3)  # no torque step at start


@pytest.mark.parametrize(
    "joint,why",
    [
        ((float("nan"), 0.0, TAU, 0.001), "non-finite"),
        ((TH, float("inf"), TAU, 0.001), "non-finite"),
        ((math.radians(95), 0.0, TAU, 0.001), "outside"),
        ((TH, 0.0, float("nan"), 0.001), "load cell"),
    ],
)
def test_bad_input_gives_safe_state_with_reason(joint, why):
    c = _core()
    out = c.step(0.001, joint, None)
    assert not out.armed and out.valve == 0.0
    assert any(why in r for r in out.reasons), out.reasons
    assert math.isfinite(out.tau) and out.tau == pytest.approx(TAU, rel=1e-6)  # hold at last good angle
    # latched: healthy input does not re-arm by itself ...
    out = c.step(0.002, (TH, 0.0, TAU, 0.002), None)
    assert not out.armed and "latched" in out.reasons[0]
    # ... a reset does, holding the measured angle
    c.request_reset()
    out = c.step(0.003, (TH, 0.0, TAU, 0.003), None)
    assert out.armed and out.theta_d == pytest.approx(TH)


def test_stale_stream_closes_valve_and_rearms_when_fresh():
    c = _core(actuation="hydraulic", gains=PDEGains(K_d=3000.0))
    out = c.step(0.5, (TH, 0.0, TAU, 0.3), None)  # last sample 200 ms old
    assert not out.armed and out.valve == 0.0 and "stale" in out.reasons[0]
    out = c.step(0.501, (TH + 0.01, 0.0, TAU, 0.501), None)  # fresh again: re-arms, no latch
    assert out.armed and out.theta_d == pytest.approx(TH + 0.01)


def test_a_loop_timing_fault_holds_the_arm_safe_without_latching():
    """The node's LoopHealth fault: not armed while it lasts (the console's reason), armed again
    holding the measured angle once it clears; never a latch needing a reset."""
    c = _core()
    why = "loop timing: 20 % of the last 200 periods over 1.5 ms (> 10 %)"
    out = c.step(0.001, (TH, 0.0, TAU, 0.001), None, loop_fault=why)
    assert not out.armed and out.reasons == [why]
    assert not c.safety.state.latched
    out = c.step(0.002, (TH + 0.002, 0.0, TAU, 0.002), None)
    assert out.armed and out.theta_d == pytest.approx(TH + 0.002)


def test_sample_stamps_drive_the_estimator_clock():
    # (theta, theta_dot, effort, t_recv, stamp): a sample 3 ms after the last one
    # advances the estimator 3 steps; the output stays finite and armed.
    c = ControllerCore(P, ControllerConfig())
    assert c.step(0.0, (TH, 0.0, TAU, 0.0, 10.0), None).armed
    out = c.step(0.003, (TH, 0.0, TAU, 0.003, 10.003), None)
    assert out.armed and math.isfinite(out.tau)
    out2 = c.step(0.004, (TH, 0.0, TAU, 0.003, 10.003), None, joint_new=False)
    assert out2.estimate is out.estimate  # nothing new: the estimate is not advanced


def test_a_tracker_sample_far_behind_the_joint_sample_is_not_fused():
    """A deflection 50 ms old taken as the present one would pull the observer off (a ringing
    link moves 28 deg of its 1.55 Hz cycle in that time): such a sample leaves the estimate as
    pure prediction leaves it; one 1 ms behind corrects it. Neither is a beam loss."""
    w_s = M.static_tip_deflection(TH)

    def run(tip_lag_s):
        c = ControllerCore(P, ControllerConfig())
        for k in range(20):
            t = 10.0 + 1e-3 * k
            tip = None if tip_lag_s is None or k < 10 else (w_s + 5e-3, t, t - tip_lag_s)
            out = c.step(t, (TH, 0.0, TAU, t, t), tip)
            assert out.armed
        return out.estimate

    pred, late, fresh = run(None), run(0.05), run(1e-3)
    assert late.tip_deflection == pytest.approx(pred.tip_deflection, abs=1e-12)
    assert abs(fresh.tip_deflection - pred.tip_deflection) > 1e-4  # a 5 mm innovation moved it
    assert not late.predicting and not fresh.predicting  # a live beam, not a loss


def test_tracking_error_limit_trips():
    c = _core(limits=ControllerConfig().limits.__class__(tracking_error_limit=math.radians(1.0)))
    out = c.step(0.001, (TH + math.radians(1.5), 0.0, TAU, 0.001), None)
    assert not out.armed and "tracking error" in out.reasons[0]


def test_e_stop_and_zero_safe_torque_option():
    c = _core(safe_torque="zero")
    out = c.step(0.001, (TH, 0.0, TAU, 0.001), None, e_stop=True)
    assert not out.armed and out.tau == 0.0 and "e-stop" in out.reasons[0]


def test_hydraulic_needs_the_load_cell():
    c = ControllerCore(P, ControllerConfig(actuation="hydraulic", gains=PDEGains(K_d=3000.0)))
    out = c.step(0.0, (TH, 0.0, None, 0.0), None)
    assert not out.armed and "load-cell" in out.reasons[0] and out.valve == 0.0


def test_refuses_bad_config_with_reason():
    with pytest.raises(ValueError, match="alpha < 1"):
        ControllerCore(P, ControllerConfig(gains=PDEGains(alpha=1.5)))
    with pytest.raises(ValueError, match=r"I_m >= "):
        ControllerCore(P.replace(I_m=5.0), ControllerConfig())
    with pytest.raises(ValueError, match="law"):
        ControllerCore(P, ControllerConfig(law="lqr"))


def test_bad_trajectory_refused_and_hold_kept():
    c = _core()
    err = c.set_trajectory(0.0, [0.1, 0.2], [0.6, float("nan")], now=0.001)
    assert "non-finite" in err
    out = c.step(0.002, (TH, 0.0, TAU, 0.002), None)
    assert out.armed and out.theta_d == pytest.approx(TH)


@pytest.mark.parametrize("law", ["pde", "pid"])
def test_cpt_move_tracks_in_process(law):
    # 10 -> 80 deg and back (faster than the paper's move to keep the test short)
    sched, T = cpt_up_down(t_move=5.0, t_rest=0.5, t0=0.3)
    r = run_move(P, P, ControllerConfig(law=law), sched, T, math.radians(10))
    assert r.armed.all()
    assert np.all(np.isfinite(r.tau))
    assert r.rmse_deg() < (0.01 if law == "pde" else 0.1875)


@pytest.mark.slow
def test_hydraulic_cpt_move_tracks():
    # valve + cylinder + linkage (flexarm_model.hydraulics) under the force loop
    sched, T = cpt_up_down(t_move=10.0, t_rest=0.5, t0=0.3)
    # as config/controller_hydraulic.yaml: a slower disturbance state (less torque noise for the valve)
    cfg = ControllerConfig(actuation="hydraulic", gains=PDEGains(K_d=3000.0), estimator_options={"sigma_bias": 3e3})
    r = run_move(P, P, cfg, sched, T, math.radians(10))
    assert r.armed.all()
    assert np.all(np.abs(r.valve) <= 1.0)
    assert r.rmse_deg() < 0.1875


@pytest.mark.slow
def test_damped_profile_rings_down_a_tip_impulse_much_faster_than_the_paper_law():
    # Holding at 45 deg, a 10 N s tip impulse: the paper's law cancels the whole root moment and
    # leaves the link to its 1 % structural damping; the damped profile lets half of it act on
    # the hub (docs/control.md).
    from flexarm_control.config import controller_config
    from flexarm_experiments.rig_loop import SchedulePlanner, make_rig_loop
    from flexarm_model import load_params

    rig = load_params()
    th0 = math.radians(45.0)

    def hold(t):
        t = np.asarray(t, dtype=float)
        return np.full_like(t, th0), np.zeros_like(t), np.zeros_like(t)

    gain = ArmModel(rig, n_modes=4).matrices.static_tip_gain
    settle = {}
    for name, profiles in (("paper_law", ["lockstep"]), ("damped", ["lockstep", "damped"])):
        T = 12.0
        loop = make_rig_loop(rig, rig, controller_config(profiles), SchedulePlanner(hold, T), theta0=th0)
        r = loop.run(T, tip_forces=[(1.0, 1.05, 200.0)])
        assert r.armed.all()
        w_dyn = r.tip_deflection + gain * np.cos(r.theta)
        assert np.abs(w_dyn[r.t > 1.0]).max() > 5e-3  # the impulse did ring the link
        out = np.nonzero((np.abs(w_dyn) > 1e-3) & (r.t >= 1.0))[0]
        settle[name] = r.t[out[-1]] - 1.0
    assert settle["damped"] < 2.0
    assert settle["paper_law"] >= 10.0  # still ringing beyond 1 mm 10 s after the impulse


def test_partial_cancellation_settings_are_checked():
    ControllerConfig(cancel_fraction=0.5, pde_K_i=6000.0).validate(P)
    with pytest.raises(ValueError, match="cancel_fraction"):
        ControllerConfig(cancel_fraction=1.5).validate(P)
    with pytest.raises(ValueError, match="hub_reaction"):
        ControllerConfig(cancel_fraction=0.5, root_moment_content="paper").validate(P)
    with pytest.raises(ValueError, match="K_i"):
        ControllerConfig(pde_K_i=float("nan")).validate(P)
    with pytest.raises(ValueError, match="link's modes"):  # the certificate (laws.check_flexible_loop)
        ControllerConfig(cancel_fraction=0.95, pde_K_i=6000.0).validate(P)


def test_partial_cancellation_holds_at_rest_as_the_paper_law_does():
    # At rest on the model's equilibrium the damped law gives the holding torque, as the paper's.
    th = math.radians(30.0)
    torques = []
    for b in (1.0, 0.5):
        core = ControllerCore(P, ControllerConfig(cancel_fraction=b, estimator="tip_mode"))
        w = float(ArmModel(P, n_modes=4).static_tip_deflection(th))
        for k in range(20):
            out = core.step(
                k * 1e-3,
                (th, 0.0, ArmModel(P).holding_torque(th), k * 1e-3, k * 1e-3),
                (w, k * 1e-3, k * 1e-3),
                False,
                True,
            )
        torques.append(out.tau)
    assert torques[1] == pytest.approx(torques[0], abs=1.0)
    assert torques[0] == pytest.approx(ArmModel(P).holding_torque(th), rel=1e-3)


@pytest.mark.parametrize("law,extra", [("pde", ["damped"]), ("pid", [])])
def test_arming_on_a_plant_the_model_gets_wrong_starts_without_a_jolt(law, extra):
    # A softer, heavier link than the controller's model (E -10 %, M +10 %): the plant's true
    # holding torque is not the model's (the reference below is the plant model's own). Arming
    # from the load cell's torque and the tracker's sag at rest keeps the arm where it was;
    # arming from the model's holding torque dropped it 0.2 deg and rang the tip 9 mm.
    from flexarm_control.config import controller_config
    from flexarm_experiments.rig_loop import SchedulePlanner, make_rig_loop

    th0 = math.radians(10.0)
    plant = P.scaled(E=0.9, M=1.1)
    true_hold = ArmModel(plant, n_modes=4).holding_torque(th0)
    assert abs(true_hold - M.holding_torque(th0)) > 50.0  # a model error worth a jolt

    def hold(t):
        t = np.asarray(t, dtype=float)
        return np.full_like(t, th0), np.zeros_like(t), np.zeros_like(t)

    loop = make_rig_loop(
        plant, P, controller_config(["lockstep"] + extra, law=law), SchedulePlanner(hold, 1.0), theta0=th0
    )
    r = loop.run(1.0)
    assert r.armed.all()
    assert r.tau[0] == pytest.approx(true_hold, abs=15.0)  # the load cell's noise
    assert np.abs(np.degrees(r.theta - th0)).max() < 0.01
    gain = ArmModel(plant, n_modes=4).matrices.static_tip_gain
    assert np.abs(r.tip_deflection + gain * np.cos(r.theta)).max() < 0.5e-3


def test_a_re_arm_mid_move_after_an_encoder_gap_ends_where_an_unbroken_move_ends():
    # The encoder falls silent mid-move: safe state, then a re-arm on the first fresh sample
    # while the arm still moves. The load cell's torque then carries the motion's inertia and
    # the tip its ring: taken as the model's error (as at rest) they biased the observer's root
    # moment and the paper's law ended the move 0.056 deg short here (1.2 deg over the lock-step
    # graph, where the arm is at full speed when the samples return).
    from flexarm_control.config import controller_config
    from flexarm_experiments.rig_loop import SchedulePlanner, make_rig_loop

    th0, th_T, T = math.radians(25.0), math.radians(10.0), 4.5

    def cpt(t):
        t = np.asarray(t, dtype=float)
        s, d = np.clip(t / T, 0.0, 1.0), th_T - th0
        moving = t < T
        return th0 + d * (3 * s**2 - 2 * s**3), d * (6 * s - 6 * s**2) / T * moving, d * (6 - 12 * s) / T**2 * moving

    import dataclasses

    cfg = controller_config(["lockstep"], law="pde")
    # The hold keeps commanding through the gap (not released to the drive's lock, which would
    # stop the arm): the re-arm is then on a moving arm, the case this test is about.
    cfg = dataclasses.replace(cfg, limits=dataclasses.replace(cfg.limits, hold_blind_time=5.0))

    def final_error_deg(faults):
        loop = make_rig_loop(P, P, cfg, SchedulePlanner(cpt, 12.0), theta0=th0)
        r = loop.run(12.0, faults=faults)
        return r, math.degrees(r.theta[-1] - th_T)

    _, unbroken = final_error_deg(())
    r, broken = final_error_deg([(2.0, 2.7, "encoder_dropout")])
    gap = ~r.armed
    assert gap.any() and r.armed[-1]  # it went safe and re-armed by itself
    assert np.degrees(np.abs(r.theta_dot[np.argmax(r.armed & (r.t > 2.5))])) > 0.5  # re-armed moving
    assert abs(broken - unbroken) < 0.01, (broken, unbroken)


def test_configure_applies_tuning_at_run_time_and_refuses_start_up_settings():
    import dataclasses

    c = _core()
    cfg = c.config
    tighter = dataclasses.replace(cfg, limits=dataclasses.replace(cfg.limits, tau_limit=2000.0), blend_time=0.2)
    c.configure(tighter)
    assert c.status()["armed"] and c.config.limits.tau_limit == 2000.0
    out = c.step(0.002, (TH, 0.0, TAU, 0.002), (M.static_tip_deflection(TH), 0.002))
    assert abs(out.tau) <= 2000.0 + 1e-9
    with pytest.raises(ValueError, match="law"):
        c.configure(dataclasses.replace(cfg, law="pid"))
    with pytest.raises(ValueError):
        c.configure(dataclasses.replace(cfg, limits=dataclasses.replace(cfg.limits, tau_limit=-1.0)))
    assert c.config.limits.tau_limit == 2000.0  # a refused set leaves the running config
