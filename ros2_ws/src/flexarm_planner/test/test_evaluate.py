"""``flexarm evaluate`` end to end on a reduced move set, with the shipped policy."""
import csv
import math

import pytest

from flexarm_model import load_params
from flexarm_planner.evaluate import build_cases, main, verdict


def test_cases_are_seeded_and_cover_raise_lower_random():
    p = load_params()
    a, b = build_cases(p, 7, 3), build_cases(p, 7, 3)
    assert [c.name for c in a] == [c.name for c in b] and len(a) == 10
    assert a[0].name == "raise 10->80" and math.degrees(a[2].theta0) == pytest.approx(80)
    assert not a[0].perturbed and a[1].perturbed and a[1].params != p
    for c in a:
        assert all(0.9 <= f <= 1.1 for f in c.factors.values())
        assert 0 <= c.theta0 <= math.pi / 2 and 0 <= c.theta_T <= math.pi / 2


@pytest.mark.slow
def test_evaluate_writes_table_and_shaping_beats_cpt(tmp_path):
    # The deployed loop (flexarm_control.rig_loop) on one 30 deg move, nominal and perturbed.
    rc = main(["--pairs", "10:40", "--settle-s", "3", "--combos", "pid+cpt,pde+cpt,pde+zvd",
               "--out", str(tmp_path)])
    assert rc == 0
    rows = list(csv.DictReader(open(tmp_path / "evaluation.csv")))
    assert {r["combo"] for r in rows} == {"PID+CPT", "PDE+CPT", "PDE+ZVD"}
    assert len(rows) == 3 * 2
    md = (tmp_path / "evaluation.md").read_text()
    assert "flexarm evaluate --pairs 10:40" in md and "Verdict" in md and "rig_loop" in md
    by = {(r["combo"], r["case"]): r for r in rows}
    cpt = float(by[("PDE+CPT", "raise 10->40")]["max_dyn_deflection_after_mm"])
    zvd = float(by[("PDE+ZVD", "raise 10->40")]["max_dyn_deflection_after_mm"])
    assert zvd < 0.7 * cpt            # input shaping leaves less residual vibration than the CPT
    assert float(by[("PDE+CPT", "raise 10->40")]["tracking_rmse_deg"]) < 0.05
    assert float(by[("PDE+ZVD", "raise 10->40")]["final_error_deg"]) < 0.1


def test_verdict_logic():
    def row(combo, case, rmse, settle):
        return {"combo": combo, "case": case, "rmse_tip_rate_dynamic_m_s": rmse, "settling_time_s": settle}
    rows = [row("PDE+SAC", "a", 1e-4, 10.0), row("PDE+CPT", "a", 1e-3, 12.0), row("PDE+ZVD", "a", 2e-4, 11.0)]
    assert verdict(rows)[0]
    rows[0]["settling_time_s"] = 11.5          # later than ZVD
    assert not verdict(rows)[0]
    rows[0]["settling_time_s"] = float("nan")  # never settles
    assert not verdict(rows)[0]


def test_bad_arguments_refused(tmp_path):
    assert main(["--combos", "pde+foo", "--out", str(tmp_path)]) == 2
    assert main(["--settle-s", "-1", "--out", str(tmp_path)]) == 2
