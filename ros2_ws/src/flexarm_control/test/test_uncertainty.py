"""The uncertainty sweep used by `flexarm reproduce` (the paper's Table "Uncertainties")."""
from flexarm_control.uncertainty import run, scaled
from flexarm_model import load_params


def test_scaled_scales_the_papers_parameters_with_m_through_rho():
    p = load_params()
    q = scaled(p, ("E", "m", "M"), 0.6)
    assert q.E == 0.6 * p.E and q.rho == 0.6 * p.rho and q.M == 0.6 * p.M and q.L == p.L
    assert abs(q.m - 0.6 * p.m) < 1e-9


def test_model_error_costs_tracking_but_the_loop_stays_armed():
    nominal, off = run(levels=(0, -40), t_move=6.0)
    assert nominal["armed_all"] and off["armed_all"]
    assert nominal["tracking_rmse_deg"] < 0.01          # exact model: sub-hundredth of a degree
    assert off["tracking_rmse_deg"] > 3 * nominal["tracking_rmse_deg"]
    assert off["tracking_rmse_deg"] < 0.2934            # within the paper's worst rig figure
