"""The batched training loop under the damped PDE law against the deployed loop's behaviour."""

import math

import numpy as np

from flexarm_model import load_params
from flexarm_planner.closed_loop import BatchClosedLoop
from flexarm_planner.planners import make_planner


def _ring_after(controller: str, plants, t_end=12.0):
    nominal = load_params()
    loop = BatchClosedLoop(plants, nominal, controller=controller, n_modes=3)
    loop.reset_all(np.radians(30.0))
    pl = make_planner("cpt", params=nominal)
    pl.reset(math.radians(30.0), math.radians(40.0))
    t = np.arange(0.0, t_end, 1e-3)
    p, v, a = (np.tile(x, (len(plants), 1)) for x in pl.sample(t))
    r = loop.advance(p, v, a, record=True)
    th, w = r["logs"]["theta"], r["logs"]["tip_deflection"]
    dyn = w + loop.static_tip_gain()[:, None] * np.cos(th)
    return np.abs(dyn[:, -2000:]).max(axis=1), th[:, -1]


def test_damped_law_rings_a_move_down_where_the_papers_law_keeps_ringing():
    # docs/control.md: under partial cancellation a ring decays in about a second; under the
    # paper's law (ζ = 0.01) it lasts tens of seconds. The CPT of 10° in 3 s leaves mm of ring.
    nominal = load_params()
    plants = [nominal, nominal.scaled(E=0.9, M=1.1)]
    pde, _ = _ring_after("pde", plants)
    damped, theta_end = _ring_after("pde_damped", plants)
    assert np.all(pde > 1e-3)  # > 1 mm 7 s after the move
    assert np.all(damped < 0.05 * pde)
    # the integral removes the static error the nominal model leaves on the perturbed plant
    np.testing.assert_allclose(theta_end, math.radians(40.0), atol=math.radians(0.01))


def test_tail_holds_the_last_samples_of_the_tip():
    nominal = load_params()
    loop = BatchClosedLoop([nominal] * 2, nominal, controller="pde_damped", n_modes=3)
    loop.reset_all(np.radians(20.0))
    k = np.full((2, 50), math.radians(20.0))
    full = loop.advance(k, 0 * k, 0 * k, record=True, tail=5)
    np.testing.assert_allclose(full["tail_tip_deflection"][:, :4], full["logs"]["tip_deflection"][:, -4:])
    np.testing.assert_allclose(full["tail_tip_deflection"][:, -1], full["outputs"].tip_deflection)


def test_arms_start_at_rest_on_plants_the_model_gets_wrong():
    # The batched loop starts as ControllerCore arms: from the torque that holds each arm, so
    # a holding move on a perturbed plant stays at rest (the training env's episodes start so).
    nominal = load_params()
    plants = [nominal, nominal.scaled(E=0.9, M=1.1), nominal.scaled(M=0.9, rho=1.1)]
    for controller in ("pde_damped", "pid"):
        loop = BatchClosedLoop(plants, nominal, controller=controller, n_modes=3)
        th0 = np.radians([10.0, 30.0, 60.0])
        loop.reset_all(th0)
        hold = np.tile(th0[:, None], (1, 500))
        r = loop.advance(hold, np.zeros_like(hold), np.zeros_like(hold), record=True)
        np.testing.assert_allclose(r["logs"]["theta"], hold, atol=math.radians(1e-3))
        loop.reset_arm(1, math.radians(45.0))
        hold[1] = math.radians(45.0)
        r = loop.advance(hold, np.zeros_like(hold), np.zeros_like(hold), record=True)
        np.testing.assert_allclose(r["logs"]["theta"], hold, atol=math.radians(1e-3))
