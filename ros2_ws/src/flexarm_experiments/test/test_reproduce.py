"""``flexarm reproduce``: its summary, scaling and report writing (the
simulations themselves are flexarm evaluate's, tested in flexarm_planner)."""

import math

import pytest

from flexarm_experiments import reproduce as RP


def row(combo, perturbed, raw, dyn, during, after, track):
    return {
        "combo": combo,
        "perturbed": perturbed,
        "rmse_tip_rate_raw_m_s": raw,
        "rmse_tip_rate_dynamic_m_s": dyn,
        "max_dyn_deflection_during_mm": during,
        "max_dyn_deflection_after_mm": after,
        "tracking_rmse_deg": track,
    }


ROWS = [
    row("PDE+CPT", False, 6e-3, 3e-3, 1.5, 1.0, 1e-4),
    row("PDE+CPT", False, 4e-3, 1e-3, 0.5, 2.5, 3e-4),
    row("PDE+CPT", True, 1.0, 1.0, 99.0, 99.0, 1.0),  # perturbed: not in the paper table
    row("PDE+SAC", False, 2e-4, 1e-4, 3.0, float("nan"), 2e-2),
]


def test_summary_uses_nominal_moves_only():
    s = RP.comparison_summary(ROWS)
    assert s["PDE+CPT"]["n"] == 2
    assert s["PDE+CPT"]["raw"] == pytest.approx(5e-3)
    assert s["PDE+CPT"]["dyn"] == pytest.approx(2e-3)
    assert s["PDE+CPT"]["max_dyn_mm"] == 2.5
    assert s["PDE+SAC"]["max_dyn_mm"] == 3.0  # NaN ignored


def test_report_puts_paper_beside_ours(tmp_path):
    comp = {"command": "flexarm evaluate --x", "rows": ROWS, "note": ""}
    unc = {
        "rows": [{"uncertainty_pct": u, "tracking_rmse_deg": 0.1 + u / 1000} for u in RP.UNCERTAINTY_LEVELS],
        "source": "test",
        "moves": "m",
        "note": "n",
    }
    RP.write_uncertainty(tmp_path, unc, "flexarm reproduce --quick")
    png = RP.plot_comparison(tmp_path, RP.comparison_summary(ROWS), unc)
    md = RP.write_reproduce_md(tmp_path, "flexarm reproduce --quick", comp, unc, png, 1.0).read_text()
    assert "Command: `flexarm evaluate --x`" in md and "`flexarm reproduce --quick`" in md
    assert "| PDE+CPT | 1.600e-03 | 5.000e-03 | 2.000e-03 |" in md
    assert "| PID+CPT | 2.081e-04 | not run |" in md
    assert "| -40 % | 0.2934 | 0.0600 |" in md
    assert "max |ω_dyn| = 3.00 mm → holds" in md
    assert (tmp_path / "paper_comparison.png").read_bytes()[:4] == b"\x89PNG"
    u = (tmp_path / "uncertainty.md").read_text()
    assert "Produced by: `flexarm reproduce --quick`" in u and "| +40 % | 0.1400 | 0.2712 |" in u
    assert (tmp_path / "uncertainty.csv").read_text().splitlines()[0] == "uncertainty_pct,tracking_rmse_deg"


def test_bad_arguments(capsys):
    assert RP.main(["--n-random", "-1"]) == 2
    assert RP.main(["--settle-s", "0"]) == 2
    assert math.isclose(RP.PAPER_TIP_RATE_RMSE["PDE+SAC"], 1.2906e-4)
