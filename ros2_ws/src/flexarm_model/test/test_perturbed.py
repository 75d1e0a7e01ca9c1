"""flexarm_model.params.perturbed: the one perturbation of the uncertainty table."""

import pytest

from flexarm_model.params import ArmParams, ParameterError, perturbed

P = ArmParams()  # the paper's table: L 4.5, rho 7850, A 6.84e-4, E 200e9, I 3.71e-7, M 20, I_m 30


def test_plus_20_percent_by_hand():
    q = perturbed(P, 0.20)
    assert q.E == pytest.approx(240e9)
    assert q.I == pytest.approx(4.452e-7)
    assert q.L == pytest.approx(5.4)
    assert q.M == pytest.approx(24.0)
    # m = rho A L = 7850 * 6.84e-4 * 4.5 = 24.1623 kg -> x1.2 = 28.99476 kg (not x1.44 = 34.79)
    assert P.m == pytest.approx(24.1623)
    assert q.m == pytest.approx(28.99476)
    assert q.rhoA == pytest.approx(5.3694)  # mass per length unchanged: m and L both x1.2
    assert (q.I_m, q.A, q.g, q.zeta) == (P.I_m, P.A, P.g, P.zeta)


def test_minus_40_percent_and_single_quantities():
    q = perturbed(P, -0.40)
    assert q.m == pytest.approx(0.6 * 24.1623) and q.L == pytest.approx(2.7) and q.EI == pytest.approx(0.36 * P.EI)
    assert perturbed(P, 0.1, ["m"]).m == pytest.approx(1.1 * 24.1623)
    assert perturbed(P, 0.1, ["m"]).L == P.L
    assert perturbed(P, 0.1, ["L"]).m == pytest.approx(1.1 * 24.1623)  # m follows L (rho A kept)
    assert perturbed(P, 0.1, ["rhoA"]).rho == pytest.approx(8635.0)
    assert perturbed(P, 0.1, ["EI"]).EI == pytest.approx(1.1 * P.EI)
    assert perturbed(P, 0.0) == P


def test_refusals():
    for which, why in (
        (["m", "rhoA"], "not both"),
        (["m", "rho"], "not both"),
        (["EI", "E"], "not both"),
        (["q"], "cannot perturb"),
        (["E", "E"], "twice"),
    ):
        with pytest.raises(ParameterError, match=why):
            perturbed(P, 0.1, which)
    with pytest.raises(ParameterError, match="> -1"):
        perturbed(P, -1.0)
