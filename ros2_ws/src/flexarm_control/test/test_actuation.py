"""Torque -> force -> valve: push only, saturation, rate limit, anti-windup, bad input."""

import math

import pytest

from flexarm_control.actuation import ForceLoop, ForceLoopConfig
from flexarm_model import linkage


def test_push_only_and_force_limits():
    fl = ForceLoop(ForceLoopConfig(force_max=10000.0))
    assert fl.force_demand_for(-500.0, 0.3) == 0.0  # cannot pull
    assert fl.force_demand_for(1e6, 0.3) == 10000.0
    tau = 1000.0
    assert fl.force_demand_for(tau, 0.3) == pytest.approx(tau / float(linkage.moment_arm(0.3)))
    paper = ForceLoop(geometry=linkage.PAPER_GEOMETRY)
    assert paper.force_demand_for(290.0, 1.0) == pytest.approx(1000.0)  # T = r F, r = 0.29 m


def test_saturation_rate_limit_and_anti_windup():
    cfg = ForceLoopConfig(k_p=1e-4, k_i=1e-3, k_v=0.0, rate_limit=100.0)
    fl = ForceLoop(cfg)
    us = [fl.step(5000.0, 0.3, 0.0, 0.0, 1e-3) for _ in range(2000)]  # huge persistent error
    assert max(us) <= 1.0 and min(us) >= -1.0
    assert all(abs(b - a) <= 100.0 * 1e-3 + 1e-12 for a, b in zip([0.0] + us, us))
    assert us[-1] == 1.0
    # back-calculation keeps the integral bounded: after the error flips, u leaves
    # saturation within a few cycles (limited by the rate limit, not by a wound-up integral)
    F_d = fl.force_demand
    for _ in range(40):
        u = fl.step(0.0, 0.3, 0.0, F_d, 1e-3)
    assert u < 0.0


@pytest.mark.parametrize(
    "bad", [dict(force_min=-1.0), dict(k_p=0.0), dict(force_max=-5.0), dict(u_limit=2.0), dict(rate_limit=float("nan"))]
)
def test_config_refused(bad):
    with pytest.raises(ValueError):
        ForceLoopConfig(**bad).validate()


def test_non_finite_input_raises():
    fl = ForceLoop()
    with pytest.raises(ValueError):
        fl.step(float("nan"), 0.3, 0.0, 100.0, 1e-3)
    with pytest.raises(ValueError):
        fl.step(100.0, 0.3, 0.0, math.inf, 1e-3)
