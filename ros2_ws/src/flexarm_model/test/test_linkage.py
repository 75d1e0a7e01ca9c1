"""Linkage geometry against independent computations (vector geometry, virtual work)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexarm_model.linkage import (
    DEFAULT_GEOMETRY,
    PAPER_GEOMETRY,
    LinkageError,
    LinkageGeometry,
    check_stroke_covers,
    check_supply_pressure,
    cylinder_length,
    force_from_torque,
    holding_pressure,
    moment_arm,
    rod_velocity,
    stroke,
    theta_from_length,
    theta_from_stroke,
    torque_from_force,
)


def _pivots(theta, g):
    """Independent reference: rotate the rod pivot explicitly and take vector norms."""
    bx, by = g.link_pivot
    c, s = math.cos(theta), math.sin(theta)
    B = np.array([c * bx - s * by, s * bx + c * by])
    A = np.array(g.base_pivot)
    return A, B


def test_length_by_vectors_and_by_hand():
    g = DEFAULT_GEOMETRY
    for deg in (0.0, 17.0, 45.0, 73.0, 90.0):
        th = math.radians(deg)
        A, B = _pivots(th, g)
        assert cylinder_length(th, g) == pytest.approx(np.linalg.norm(B - A), abs=1e-12)
    # By hand at theta = 0: B = (0.24, 0), A = (0.29, -0.5): l = sqrt(0.05^2 + 0.5^2).
    assert cylinder_length(0.0, g) == pytest.approx(math.sqrt(0.05**2 + 0.5**2), abs=1e-12)
    # At 90 deg: B = (0, 0.24): l = sqrt(0.29^2 + 0.74^2).
    assert cylinder_length(math.pi / 2, g) == pytest.approx(math.sqrt(0.29**2 + 0.74**2), abs=1e-12)


def test_moment_arm_is_virtual_work_derivative():
    """r = dl/dtheta (T dtheta = F dl), by central differences of the vector length."""
    g = DEFAULT_GEOMETRY
    h = 1e-6
    for deg in np.linspace(0, 90, 19):
        th = math.radians(deg)
        Ap, Bp = _pivots(th + h, g)
        Am, Bm = _pivots(th - h, g)
        fd = (np.linalg.norm(Bp - Ap) - np.linalg.norm(Bm - Am)) / (2 * h)
        assert moment_arm(th, g) == pytest.approx(fd, rel=1e-6)


def test_moment_arm_is_perpendicular_distance():
    """Torque of the rod force about O: |OB x u| with u the unit vector along AB."""
    g = DEFAULT_GEOMETRY
    for deg in (0.0, 30.0, 60.0, 90.0):
        th = math.radians(deg)
        A, B = _pivots(th, g)
        u = (B - A) / np.linalg.norm(B - A)
        lever = abs(B[0] * u[1] - B[1] * u[0])
        assert moment_arm(th, g) == pytest.approx(lever, rel=1e-12)


def test_covers_quarter_turn_in_stroke():
    g = DEFAULT_GEOMETRY
    check_stroke_covers(0.0, math.pi / 2, g)
    th = np.linspace(0, math.pi / 2, 91)
    s = stroke(th, g)
    assert s.min() > 0.0 and s.max() < g.stroke_max
    assert np.all(np.diff(s) > 0)  # monotone: pushing raises the link everywhere
    assert np.all(moment_arm(th, g) > 0.05)


def test_paper_constant_arm_cannot_cover_90_deg():
    assert np.allclose(moment_arm(np.linspace(0, 1, 5), PAPER_GEOMETRY), 0.29)
    check_stroke_covers(0.0, math.radians(59.0), PAPER_GEOMETRY)
    with pytest.raises(LinkageError, match="stroke"):
        check_stroke_covers(0.0, math.pi / 2, PAPER_GEOMETRY)


def test_inverse_round_trip_arrays():
    g = DEFAULT_GEOMETRY
    th = np.linspace(0, math.pi / 2, 50)
    assert np.allclose(theta_from_length(cylinder_length(th, g), g), th, atol=1e-10)
    assert np.allclose(theta_from_stroke(stroke(th, g), g), th, atol=1e-10)
    assert np.allclose(theta_from_stroke(stroke(th, PAPER_GEOMETRY), PAPER_GEOMETRY), th)
    with pytest.raises(LinkageError):
        theta_from_length(5.0, g)  # longer than |OA| + |OB|


@settings(max_examples=50, deadline=None)
@given(st.floats(0.0, math.pi / 2), st.floats(-2.0, 2.0))
def test_rod_velocity_matches_length_rate(theta, theta_dot):
    g = DEFAULT_GEOMETRY
    h = 1e-7
    fd = (cylinder_length(theta + h * theta_dot, g) - cylinder_length(theta - h * theta_dot, g)) / (2 * h)
    assert rod_velocity(theta, theta_dot, g) == pytest.approx(fd, abs=1e-7)


def test_force_torque_inverse_and_holding_pressure():
    g = DEFAULT_GEOMETRY
    th = np.radians([0, 45, 89])
    F = np.array([1000.0, 2000.0, 500.0])
    assert np.allclose(force_from_torque(th, torque_from_force(th, F, g), g), F)
    # 1.4 kN m at theta = 0 over A = pi/4 * 0.035^2 and r = 0.2388 m: ~61 bar.
    p = holding_pressure(0.0, 1400.0, g)
    assert p == pytest.approx(1400.0 / (moment_arm(0.0, g) * math.pi / 4 * 0.035**2))
    assert 55e5 < p < 65e5


def test_supply_pressure_check():
    rhoA = 7850 * 6.84e-4
    m = rhoA * 4.5

    def tau(t):  # rigid-link holding torque: the beam's weight at L/2, payload at L
        return (20 * 9.81 * 4.5 + 0.5 * m * 9.81 * 4.5) * np.cos(t)

    out = check_supply_pressure(140e5, tau, DEFAULT_GEOMETRY, min_margin=2.0)
    assert out["margin"] > 2.0 and out["max_holding_pressure"] < 70e5
    with pytest.raises(LinkageError, match="does not hold"):
        check_supply_pressure(50e5, tau, DEFAULT_GEOMETRY)


def test_from_dict_and_validation():
    g = LinkageGeometry.from_dict({"base_pivot": [0.3, -0.5], "link_pivot": [0.25, 0.0]})
    assert g.base_pivot == (0.3, -0.5)
    assert LinkageGeometry.from_dict(g.to_dict()) == g
    assert LinkageGeometry.from_dict({"kind": "constant_arm"}).kind == "constant_arm"
    with pytest.raises(LinkageError, match="unknown"):
        LinkageGeometry.from_dict({"base_pivt": [0, 0]})


@pytest.mark.parametrize(
    "bad", [{"kind": "cam"}, {"stroke_max": -1.0}, {"piston_diameter": float("nan")}, {"rod_diameter": 0.04}]
)
def test_invalid_geometry_is_refused(bad):
    with pytest.raises(LinkageError):
        LinkageGeometry(**bad)
