"""The torque-mode safe state holds (issue 12, cases 2 and 3), in process.

Plant: flexarm_model.ArmModel at 1 kHz (1 ms sensor-to-torque delay), the
controller core on encoder samples that a test corrupts for a while. Judged on
the plant's true angle.
"""

import math

import numpy as np

from flexarm_control.core import ControllerConfig, ControllerCore
from flexarm_control.laws import PDEGains
from flexarm_model.arm import ArmModel
from flexarm_model.params import ArmParams

P = ArmParams()
DT = 1e-3


def _run(theta0_deg, corrupt, t_end=5.0, cfg=None, hold_ff_only=False):
    """Hold theta0; corrupt(t, theta) -> the encoder reading. Returns (true theta [rad] array, core)."""
    model = ArmModel(P, 4, DT)
    x = model.equilibrium(math.radians(theta0_deg))
    core = ControllerCore(P, cfg or ControllerConfig(gains=PDEGains(K_d=3000.0)))
    if hold_ff_only:  # the behaviour before issue 12: the holding torque alone
        core._hold_sample = lambda now, joint: None
    tau = model.holding_torque(math.radians(theta0_deg))
    out_theta = []
    for k in range(int(t_end / DT)):
        t = k * DT
        o = model.outputs(x, tau)
        th_meas = corrupt(t, float(o.theta))
        out = core.step(t, (th_meas, float(o.theta_dot), None, t, t), (float(o.tip_deflection), t))
        tau = out.tau
        x = model.step(x, tau)
        out_theta.append(float(o.theta))
    return np.array(out_theta), core


def test_encoder_step_latches_and_the_hold_keeps_the_trusted_angle():
    # Case 2: a 30 deg encoder step for 20 samples while holding 20 deg. The step sample
    # fails the tracking check, so it never becomes the trusted angle.
    def step(t, th):
        return th + math.radians(30.0) if 1.0 <= t < 1.020 else th

    th, core = _run(20.0, step)
    assert not core.safety.state.armed and core.safety.state.latched
    assert math.degrees(core._theta_trusted) < 20.05
    excursion = np.max(np.abs(np.degrees(th) - 20.0))
    assert excursion < 1.0, f"true arm moved {excursion:.2f} deg"


def test_hold_is_stable_where_a_constant_torque_runs_away():
    # Case 3: a +6 deg encoder offset for 0.3 s while holding 30 deg latches the tracking error.
    def offset(t, th):
        return th + math.radians(6.0) if 1.0 <= t < 1.3 else th

    th, core = _run(30.0, offset)
    assert core.safety.state.latched
    excursion = np.max(np.abs(np.degrees(th[1000:]) - 30.0))
    assert excursion < 1.0, f"true arm moved {excursion:.2f} deg"
    # The holding torque alone (before): the arm leaves by far more.
    th_ff, _ = _run(30.0, offset, hold_ff_only=True)
    assert np.max(np.abs(np.degrees(th_ff[1000:]) - 30.0)) > 3 * max(excursion, 0.3)


def test_e_stop_acknowledgement_needs_the_arm_at_rest_in_range():
    core = ControllerCore(P, ControllerConfig(gains=PDEGains(K_d=3000.0)))
    model = ArmModel(P, 4, DT)
    th0 = math.radians(20.0)
    tau = model.holding_torque(th0)
    core.step(0.0, (th0, 0.0, None, 0.0, 0.0), None)
    out = core.step(0.001, (th0, 0.0, None, 0.001, 0.001), None, e_stop=True)
    assert not out.armed
    assert "not at rest" in core.acknowledge_e_stop(0.002)  # at rest only 2 ms so far
    t = 0.001
    for _ in range(700):
        t += DT
        core.step(t, (th0, 0.0, None, t, t), None, e_stop=True)
    assert core.acknowledge_e_stop(t) == ""
    out = core.step(t + DT, (th0, 0.0, None, t + DT, t + DT), None, e_stop=False)
    assert out.armed and abs(out.tau - tau) < 5.0
    # Outside the range (on the lower end stop): refused, however still.
    core2 = ControllerCore(P, ControllerConfig(gains=PDEGains(K_d=3000.0)))
    t = 0.0
    for _ in range(700):
        t += DT
        core2.step(t, (math.radians(-1.5), 0.0, None, t, t), None, e_stop=True)
    assert "outside its range" in core2.acknowledge_e_stop(t)


def test_a_hold_without_fresh_samples_is_released_to_the_drive_lock():
    """The feed-forward alone runs the arm away: after hold_blind_time without a fresh sample the
    core sends nothing (the drive's watchdog locks it); fresh samples again: it re-arms."""
    core = ControllerCore(P, ControllerConfig(gains=PDEGains(K_d=3000.0)))
    th0 = math.radians(20.0)
    t = 0.0
    for _ in range(300):  # armed on fresh samples
        t += DT
        out = core.step(t, (th0, 0.0, None, t, t), None)
    assert out.armed and core.command(out)[0] is not None
    t_last = t
    sent = []
    while t < t_last + 0.5:  # the encoder falls silent: the last sample ages
        t += DT
        out = core.step(t, (th0, 0.0, None, t_last, t_last), None)
        sent.append((t - t_last, core.command(out)[0]))
    blind = core.config.limits.hold_blind_time
    timeout = core.config.limits.joint_timeout
    # safe state once the sample is stale, the feed-forward for hold_blind_time, then nothing
    assert all(tau is not None for age, tau in sent if age < timeout + blind - 2 * DT)
    assert all(tau is None for age, tau in sent if age > timeout + blind + 2 * DT)
    assert any("released to the drive's lock" in r for r in out.reasons)
    for _ in range(2000):  # fresh samples again: it re-arms by itself and commands
        t += DT
        out = core.step(t, (th0, 0.0, None, t, t), None)
    assert out.armed and core.command(out)[0] is not None
