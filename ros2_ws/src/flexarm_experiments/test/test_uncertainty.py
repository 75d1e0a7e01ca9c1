"""The uncertainty sweep used by `flexarm reproduce` (the paper's Table "Uncertainties")."""

from flexarm_experiments.uncertainty import PARAMS, run
from flexarm_model import load_params
from flexarm_model.params import perturbed


def test_the_table_perturbs_each_paper_parameter_once():
    # one perturbation for every caller (flexarm_model.params.perturbed): m = rho A L by 1 + u, not (1 + u)^2
    p = load_params()
    assert PARAMS == ("E", "I", "m", "L", "M")
    q = perturbed(p, 0.2, PARAMS)
    assert abs(q.m - 1.2 * p.m) < 1e-9 and abs(q.L - 1.2 * p.L) < 1e-12 and q.rho == p.rho
    q = perturbed(p, -0.4, ("E", "m", "M"))
    assert q.E == 0.6 * p.E and abs(q.rho - 0.6 * p.rho) < 1e-9 and q.M == 0.6 * p.M and q.L == p.L


def test_model_error_costs_tracking_but_the_loop_stays_armed():
    nominal, off = run(levels=(0, -40), t_move=6.0)
    assert nominal["armed_all"] and off["armed_all"]
    assert nominal["tracking_rmse_deg"] < 0.01  # exact model: sub-hundredth of a degree
    assert off["tracking_rmse_deg"] > 3 * nominal["tracking_rmse_deg"]
    assert off["tracking_rmse_deg"] < 0.2934  # within the paper's worst rig figure
