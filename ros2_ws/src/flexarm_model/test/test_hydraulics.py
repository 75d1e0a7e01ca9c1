"""Valve/cylinder model against hand computations and closed-form responses."""

import math

import numpy as np
import pytest
from scipy import signal

from flexarm_model.hydraulics import LPM, HydraulicActuator, HydraulicParams, HydraulicsError
from flexarm_model.linkage import DEFAULT_GEOMETRY, check_supply_pressure, moment_arm, stroke


def test_orifice_flow_by_hand():
    h = HydraulicActuator(HydraulicParams(leakage=0.0))
    p = h.p
    # Full open at the rated 35 bar edge drop gives the nominal flow.
    assert h.flow(1.0, p.supply_pressure - 35e5) == pytest.approx(12 * LPM, rel=1e-12)
    # Quarter open at 4x the drop: 0.25 * sqrt(4) = half the nominal flow.
    assert h.flow(0.25, p.supply_pressure - 4 * 35e5) == pytest.approx(0.5 * 12 * LPM, rel=1e-12)
    assert h.flow(-0.5, p.tank_pressure + 35e5) == pytest.approx(-0.5 * 12 * LPM)
    assert h.flow(0.5, p.supply_pressure) == 0.0  # no drop, no flow


def test_leakage_balances_at_mid_pressure():
    h = HydraulicActuator()
    mid = 0.5 * (h.p.supply_pressure + h.p.tank_pressure)
    assert h.flow(0.0, mid) == pytest.approx(0.0, abs=1e-15)
    assert h.flow(0.0, mid - 1e5) > 0.0


def test_spool_step_matches_second_order_response():
    p = HydraulicParams(substeps=50)
    h = HydraulicActuator(p, DEFAULT_GEOMETRY)
    h.hold(0.3, 1200.0)
    wv = 2 * math.pi * p.valve_bandwidth_hz
    sys = signal.TransferFunction([wv**2], [1, 2 * p.valve_damping * wv, wv**2])
    t = np.arange(1, 41) * 1e-3
    _, ref = signal.step(sys, T=np.concatenate([[0.0], t]))
    xs = []
    for _ in t:
        h.step(0.2, 0.3, 0.0, 1e-3)
        xs.append(h.state.spool)
    assert np.max(np.abs(np.array(xs) - 0.2 * ref[1:])) < 0.2 * 0.02


def test_pressure_rate_blocked_rod():
    """Rod held still, spool open: p' = beta/V * Q (hand formula)."""
    p = HydraulicParams(leakage=0.0, valve_bandwidth_hz=5000.0, substeps=200)
    h = HydraulicActuator(p)
    th = 0.2
    h.hold(th, 1000.0)
    h.state.spool = 0.3  # step the spool directly: spool dynamics aside
    h.state.spool_rate = 0.0
    p0 = h.state.pressure
    v = p.dead_volume + h.area * float(stroke(th))
    expected = p.bulk_modulus / v * h.flow(0.3, p0)
    h.step(0.3, th, 0.0, 1e-5)
    assert (h.state.pressure - p0) / 1e-5 == pytest.approx(expected, rel=1e-3)


def test_hold_gives_holding_force_and_push_only():
    h = HydraulicActuator()
    h.hold(0.0, 1416.0)
    assert h.torque(0.0, h.last_force) == pytest.approx(1416.0, rel=1e-9)
    # Vent the chamber: with the rod at rest the force cannot pull (single-acting).
    h.state.pressure = h.p.tank_pressure
    assert h.rod_force(h.state.pressure, 0.1, 0.0) == pytest.approx(0.0, abs=1e-9)
    for _ in range(200):
        f = h.step(-1.0, 0.3, 0.0, 1e-3)
        assert f >= -1e-6
    with pytest.raises(HydraulicsError):
        h.hold(0.0, 1e6)  # more than the supply can hold


def test_friction_and_endstops():
    h = HydraulicActuator()
    assert h.friction(1.0) == pytest.approx(h.p.coulomb_friction + h.p.viscous_friction, rel=1e-6)
    assert h.friction(-1.0) == pytest.approx(-h.friction(1.0))
    assert h.endstop(-1e-3, 0.0) == pytest.approx(5e4)
    assert h.endstop(DEFAULT_GEOMETRY.stroke_max + 1e-3, 0.0) == pytest.approx(-5e4)
    assert h.endstop(0.1, 0.3) == 0.0


def test_stuck_valve_keeps_spool():
    h = HydraulicActuator()
    h.hold(0.3, 1200.0)
    for _ in range(20):
        h.step(0.5, 0.3, 0.0, 1e-3)
    x = h.state.spool
    h.stuck = True
    for _ in range(20):
        h.step(-1.0, 0.3, 0.0, 1e-3)
    assert h.state.spool == x


def test_rising_pressure_lifts_the_rigid_arm():
    """Closed loop with a rigid arm (independent of the beam model): open valve raises it."""
    h = HydraulicActuator()
    J, mgl = 1170.0, 1416.0  # rigid inertia [kg m^2], gravity moment at theta = 0 [N m]
    th, thd = 0.1, 0.0
    h.hold(th, mgl * math.cos(th))
    for _ in range(1000):
        f = h.step(0.3, th, thd, 1e-3)
        thd += 1e-3 * (float(moment_arm(th)) * f - mgl * math.cos(th)) / J
        th += 1e-3 * thd
    assert th > 0.12 and thd > 0


def test_supply_covers_the_rig():
    p = HydraulicParams()
    out = check_supply_pressure(
        p.supply_pressure, lambda t: 1416.3 * np.cos(t), tank_pressure=p.tank_pressure, min_margin=2.0
    )
    assert out["margin"] > 2.0


@pytest.mark.parametrize("bad", [{"supply_pressure": -1.0}, {"bulk_modulus": float("nan")}, {"substeps": 0}])
def test_invalid_params_are_refused(bad):
    with pytest.raises(HydraulicsError):
        HydraulicParams(**bad)


def test_param_validation():
    with pytest.raises(HydraulicsError):
        HydraulicParams.from_dict({"suply_pressure": 1e7})
    assert HydraulicParams.from_dict({"substeps": 20}).substeps == 20
    with pytest.raises(HydraulicsError):
        HydraulicActuator().step(float("nan"), 0.0, 0.0, 1e-3)
