"""The torque drive's hydraulic lock (PlantCore, ROS-free): a stopped drive holds the arm.

On the rig a closed valve traps the oil and holds the load; the ideal-torque drive does
the same when it stops applying its command (disabled frame, its own watchdog, and at
the start). Judged against expectations that do not come from the lock's code: the
rigid-link energy balance for how far the hub may go after the lock, the controller's
rest speed for "at rest", the plant's end-stop counter for "never at an end stop".
"""

import math

import numpy as np
import pytest

from flexarm_driver.wire import WireConfig, encode_torque
from flexarm_model import load_params
from flexarm_model.linkage import PAPER_GEOMETRY
from flexarm_sim.plant import PlantCore, SensorNoise

W = WireConfig()
QUIET = SensorNoise(encoder=0.0, encoder_velocity=0.0, force=0.0, tracker=0.0)
DT = 1e-3
REST_SPEED = math.radians(0.5)  # the controller's safety.rest_speed_deg_s


def _tick_jacobian(core: PlantCore) -> np.ndarray:
    """Jacobian of one locked plant tick (the real advance: arm integrator, gravity, lock) at core.x."""
    x0 = core.x.copy()
    n = x0.size
    jac = np.zeros((n, n))
    for i in range(n):
        cols = []
        for h in (1e-7, -1e-7):
            core.x = x0.copy()
            core.x[i] += h
            core.advance(0.0)
            cols.append(core.x.copy())
        jac[:, i] = (cols[0] - cols[1]) / 2e-7
    core.x = x0
    return jac


@pytest.mark.parametrize("deg", [0.0, 10.0, 20.0, 45.0, 70.0, 90.0])
def test_a_locked_tick_is_stable_with_the_flexible_modes(deg):
    p = load_params()
    core = PlantCore(p, theta0=math.radians(deg), noise=QUIET)  # locked at the start pose
    assert core.lock.engaged
    radius = max(abs(np.linalg.eigvals(_tick_jacobian(core))))
    assert radius < 1.0, (deg, radius)


def test_the_stability_check_can_fail_without_the_lock_damping():
    # Why the lock has a damper beyond physics: the spring is evaluated once per 1 ms tick and
    # held, and at 0 deg (stiffest column, 23 Hz hub mode) that sampled spring alone is unstable.
    core = PlantCore(load_params(), theta0=0.0, noise=QUIET)
    core.lock.c = 0.0
    assert max(abs(np.linalg.eigvals(_tick_jacobian(core)))) > 1.0


def _pd(core, ref: float, ref_dot: float) -> float:
    """A stiff PD with gravity feed-forward, standing in for the controller."""
    th, thd = core.x[0], core.x[core.model.N]
    return core.model.holding_torque(ref) + 12000.0 * (ref - th) + 3000.0 * (ref_dot - thd)


def _run_then_stop(theta0_deg: float, speed_deg_s: float, t_stop: float, how: str, t_end: float = 12.0):
    """Drive a ramp from theta0 at speed under the PD, stop the drive at t_stop, run on to t_end.
    Returns the core, the state at the stop, the torque applied last, and theta/theta_dot after."""
    p = load_params()
    core = PlantCore(p, theta0=math.radians(theta0_deg), noise=QUIET, device_timeout=0.05)
    th0, w = math.radians(theta0_deg), math.radians(speed_deg_s)
    k, tau_last, at_stop = 0, None, None
    ths, thds = [], []
    while k * DT < t_end:
        t = k * DT
        if t < t_stop:
            tau = _pd(core, th0 + w * t, w)
            core.on_command_frame(W.torque_id, encode_torque(tau, k & 0xF, True, W), t)
            tau_last = round(tau / W.torque_lsb) * W.torque_lsb
        elif how == "disabled_frame":
            core.on_command_frame(W.torque_id, encode_torque(0.0, k & 0xF, False, W), t)
        # how == "watchdog": no frame at all; the drive's own device_timeout stops it.
        locked_before, x_before = core.lock.engaged, core.x.copy()
        core.advance(t)
        if at_stop is None and core.lock.engaged and not locked_before:
            at_stop = (x_before[0], x_before[core.model.N], t)
        ths.append(core.x[0])
        thds.append(core.x[core.model.N])
        k += 1
    return core, at_stop, tau_last, np.array(ths), np.array(thds)


@pytest.mark.parametrize(
    "case",
    [
        ("hold, disabled frame", 20.0, 0.0, 3.0, "disabled_frame", 6.0, None),
        ("hold, drive watchdog", 20.0, 0.0, 3.0, "watchdog", 6.0, None),
        ("move 5 deg/s, disabled frame", 20.0, 5.0, 2.0, "disabled_frame", 12.0, None),
        ("move 5 deg/s, drive watchdog", 20.0, 5.0, 2.0, "watchdog", 12.0, None),
        ("move near 0 deg, down at 5 deg/s", 3.0, -5.0, 0.5, "disabled_frame", 12.0, None),
        # Near 90 deg gravity barely loads the cylinder (120 N m at 85 deg) and the column is soft
        # (k 3e4 N m/rad): the stop compresses the oil, the rebound empties it (the oil cannot pull)
        # and the arm coasts up until gravity stops it. The spring bound does not apply; stated: 2 deg.
        ("move near 90 deg, down at 5 deg/s", 89.0, -5.0, 0.8, "disabled_frame", 20.0, 2.0),
    ],
)
def test_a_stopped_drive_holds_the_arm_near_the_lock_angle_and_it_comes_to_rest(case):
    name, theta0_deg, speed, t_stop, how, t_end, stated = case
    core, at_stop, tau_last, ths, thds = _run_then_stop(theta0_deg, speed, t_stop, how, t_end)
    assert at_stop is not None, "the drive never locked"
    theta_lock, theta_dot_lock, t_lock = at_stop
    assert core.stats.drive_locks == 1
    if how == "watchdog":
        assert core.stats.device_timeouts == 1 and t_lock - t_stop == pytest.approx(0.05, abs=2e-3)
    # The lock holds the torque the drive applied last.
    assert core.lock.tau == tau_last
    # Independent bound, the rigid link's energy balance on the trapped-oil stiffness k: a step
    # load of the torque mismatch moves a spring-mass at most 2 |dtau| / k, the kinetic energy of
    # the whole arm turning at theta_dot adds |theta_dot| sqrt(J / k), J = hub + rigid link + payload.
    p = load_params()
    k = core.lock.stiffness(theta_lock)
    J = p.I_m + p.rigid_inertia
    dtau = tau_last - core.model.holding_torque(theta_lock)
    bound = 2 * abs(dtau) / k + abs(theta_dot_lock) * math.sqrt(J / k)
    after = ths[int(round(t_lock / DT)) :]
    excursion = float(np.max(np.abs(after - theta_lock)))
    print(
        f"{name}: lock at {math.degrees(theta_lock):.3f} deg, {math.degrees(theta_dot_lock):.2f} deg/s, "
        f"dtau {dtau:.1f} N m, k {k:.3g} N m/rad: excursion {math.degrees(excursion):.4f} deg "
        f"(bound {math.degrees(bound):.4f}), final {math.degrees(ths[-1] - theta_lock):+.4f} deg, "
        f"last-s max speed {math.degrees(np.max(np.abs(thds[-1000:]))):.3f} deg/s"
    )
    if stated is None:
        assert excursion <= bound + math.radians(0.01)
        assert excursion < math.radians(1.0)  # issue 12's target
    else:
        assert excursion < math.radians(stated)
    # At rest: the hub slower than the controller's rest speed over the last 2 s (the beam still
    # rings at its 1 % structural damping after a stop at speed; the hub barely follows it).
    assert np.max(np.abs(thds[-2000:])) < REST_SPEED
    # Never at an end stop (they sit 2 deg outside [0, 90] deg).
    assert core.stats.endstop_ticks == 0


def test_without_the_lock_a_disabled_drive_runs_the_arm_onto_its_end_stop():
    # The end-stop check above can fail: a drive that applies nothing (no start lock, never
    # commanded) lets the arm fall from 20 deg onto the lower stop.
    core = PlantCore(load_params(), theta0=math.radians(20.0), noise=QUIET, hold_until_first_command=False)
    assert not core.lock.engaged
    lowest = core.x[0]
    for k in range(3000):
        core.advance(k * DT)
        lowest = min(lowest, core.x[0])
    assert core.stats.endstop_ticks > 0 and lowest < math.radians(-2.0)


def test_the_start_lock_is_the_same_lock():
    p = load_params()
    core = PlantCore(p, theta0=0.6, noise=QUIET)
    assert core.lock.engaged and core.lock.theta == 0.6 and core.lock.tau == core.tau_hold0
    assert core.lock.k == core.lock.stiffness(0.6) and core.stats.drive_locks == 0
    # Paper geometry (constant arm): the column is the stroke r theta, clipped to the cylinder.
    core = PlantCore(p, theta0=1.5, noise=QUIET, geometry=PAPER_GEOMETRY)
    assert math.isfinite(core.lock.k) and core.lock.k > 0


def test_valve_stuck_keeps_what_the_drive_did():
    p = load_params()
    core = PlantCore(p, theta0=0.4, noise=QUIET)
    tau = core.tau_hold0 + 50.0
    tau_q = round(tau / W.torque_lsb) * W.torque_lsb
    core.on_command_frame(W.torque_id, encode_torque(tau, 1, True, W), 0.0)
    core.advance(0.0)
    # Stuck open while applying: the torque stays frozen, a disabled frame does not lock it.
    core.faults.valve_stuck = True
    core.advance(DT)
    core.on_command_frame(W.torque_id, encode_torque(0.0, 2, False, W), 0.002)
    for k in range(2, 20):
        core.advance(k * DT)
        assert core.torque == tau_q and not core.lock.engaged
    # Free again while disabled: the valve closes on the torque it was stuck at.
    core.faults.valve_stuck = False
    theta = core.x[0]
    core.advance(0.02)
    assert core.lock.engaged and core.lock.tau == tau_q and core.lock.theta == theta
    # Stuck closed (locked): an enabled command does not open it.
    core.faults.valve_stuck = True
    core.advance(0.021)
    core.on_command_frame(W.torque_id, encode_torque(tau + 500.0, 3, True, W), 0.022)
    expected = core.lock.torque(core.x[0], core.x[core.model.N])
    core.advance(0.022)
    assert core.lock.engaged and core.torque == expected
    core.faults.valve_stuck = False
    core.on_command_frame(W.torque_id, encode_torque(tau + 500.0, 4, True, W), 0.023)
    core.advance(0.023)
    assert not core.lock.engaged and core.torque == round((tau + 500.0) / W.torque_lsb) * W.torque_lsb


def test_lockstep_drive_watchdog_counts_wall_silence(monkeypatch):
    # Lock-step: the plant steps a tick without a command only after lockstep_timeout of wall
    # time, and sim time barely moves; the drive's watchdog then judges the wall silence.
    import flexarm_sim.plant as plant_mod

    wall = [100.0]
    monkeypatch.setattr(plant_mod.time, "monotonic", lambda: wall[0])
    p = load_params()
    for wall_watchdog, locks in ((True, 1), (False, 0)):
        core = PlantCore(p, theta0=0.4, noise=QUIET, device_timeout=0.5, wall_watchdog=wall_watchdog)
        core.on_command_frame(W.torque_id, encode_torque(core.tau_hold0, 1, True, W), 0.0)
        core.advance(0.0)
        wall[0] += 0.4  # a slow command: no trip
        core.advance(0.001)
        assert not core.lock.engaged
        wall[0] += 0.7  # 1.1 s of wall since the last command, 2 ms of sim
        core.advance(0.002)
        assert core.stats.device_timeouts == locks and core.lock.engaged == bool(locks)


def test_the_oil_pushes_it_cannot_pull():
    # Locked near 90 deg (gravity barely loads the cylinder) while rising at 10 deg/s: the chamber
    # goes to vapour pressure, the lock's torque stops there (no pull) and the arm coasts on up;
    # pushed down hard it stops at the relief setting.
    from flexarm_model.hydraulics import HydraulicParams
    from flexarm_model.linkage import moment_arm as arm

    h = HydraulicParams()
    core = PlantCore(load_params(), theta0=math.radians(88.0), noise=QUIET)
    lock = core.lock
    r = float(arm(lock.theta))
    assert lock.torque(lock.theta + 0.1, 0.0) == pytest.approx(
        (h.vapour_pressure - h.tank_pressure) * 9.621e-4 * r, rel=1e-3
    )
    assert lock.torque(lock.theta - 0.5, 0.0) == pytest.approx(
        (h.relief_pressure - h.tank_pressure) * 9.621e-4 * r, rel=1e-3
    )
    core.x[core.model.N] = math.radians(10.0)
    taus = []
    for k in range(300):
        core.advance(k * DT)
        taus.append(core.torque)
    assert min(taus) >= lock.tau_min and core.x[0] > math.radians(88.5)
