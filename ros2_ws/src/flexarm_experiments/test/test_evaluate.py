"""``flexarm evaluate`` end to end on a reduced move set, with the shipped policy."""

import csv
import math

import pytest

from flexarm_experiments.evaluate import build_cases, main, verdict
from flexarm_model import load_params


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
    # The deployed loop (flexarm_experiments.rig_loop) on one 30 deg move, nominal and perturbed.
    rc = main(["--pairs", "10:40", "--settle-s", "3", "--combos", "pid+cpt,pde+cpt,pde+zvd", "--out", str(tmp_path)])
    assert rc == 0
    rows = list(csv.DictReader(open(tmp_path / "evaluation.csv")))
    assert {r["combo"] for r in rows} == {"PID+CPT", "PDE+CPT", "PDE+ZVD"}
    assert len(rows) == 3 * 2
    md = (tmp_path / "evaluation.md").read_text()
    assert "flexarm evaluate --pairs 10:40" in md and "Verdict" in md and "rig_loop" in md
    by = {(r["combo"], r["case"]): r for r in rows}
    cpt = float(by[("PDE+CPT", "raise 10->40")]["max_dyn_deflection_after_mm"])
    zvd = float(by[("PDE+ZVD", "raise 10->40")]["max_dyn_deflection_after_mm"])
    assert zvd < 0.7 * cpt  # input shaping leaves less residual vibration than the CPT
    assert float(by[("PDE+CPT", "raise 10->40")]["tracking_rmse_deg"]) < 0.05
    assert float(by[("PDE+ZVD", "raise 10->40")]["final_error_deg"]) < 0.1


def test_verdict_logic():
    def row(combo, case, rmse, settle, during=2.0):
        ctrl, planner = combo.lower().split("+")
        return {
            "combo": combo,
            "controller": ctrl,
            "planner": planner,
            "case": case,
            "rmse_tip_rate_dynamic_m_s": rmse,
            "settling_time_s": settle,
            "max_dyn_deflection_during_mm": during,
        }

    rows = [
        row("PDE_DAMPED+SAC", "a", 1e-4, 10.0),
        row("PDE_DAMPED+CPT", "a", 1e-3, 12.0),
        row("PDE_DAMPED+ZVD", "a", 2e-4, 11.0),
        row("PID+CPT", "a", 5e-4, 12.0),
        row("PDE_DAMPED+SAC", "b", 3e-4, 10.0),
        row("PDE_DAMPED+CPT", "b", 1e-3, 12.0),
        row("PDE_DAMPED+ZVD", "b", 2e-4, 11.0),
        row("PID+CPT", "b", 5e-4, 12.0),
    ]
    ok, text = verdict(rows)
    assert ok and "1/2 moves (target: half)" in text  # ZVD is better on b: half is enough
    rows[0]["settling_time_s"] = 11.5  # later than ZVD on a too: 0/2
    assert not verdict(rows)[0]
    rows[0]["settling_time_s"] = 10.0
    rows[3]["rmse_tip_rate_dynamic_m_s"] = 5e-5  # PID+CPT better on one move
    assert not verdict(rows)[0]
    rows[3]["rmse_tip_rate_dynamic_m_s"] = 5e-4
    rows[4]["max_dyn_deflection_during_mm"] = 15.5  # rings 15.5 mm during a move
    assert not verdict(rows)[0]
    rows[4]["max_dyn_deflection_during_mm"] = 2.0
    rows[0]["settling_time_s"] = float("nan")  # never settles: not as good as ZVD there
    assert not verdict(rows)[0]
    assert not verdict([r for r in rows if r["planner"] != "sac"])[0]  # no SAC run: nothing met


def test_fixed_move_sets_are_seeded_distinct_and_span_2_to_85_deg():
    from flexarm_experiments.evaluate import build_spread_cases

    p = load_params()
    held, val = build_spread_cases(p, 7, 12), build_spread_cases(p, 11, 4)
    assert len(held) == 24 and len(val) == 8
    assert [c.name for c in held] == [c.name for c in build_spread_cases(p, 7, 12)]
    sizes = sorted(abs(math.degrees(c.theta_T - c.theta0)) for c in held)
    assert sizes[0] == pytest.approx(2.0) and sizes[-1] == pytest.approx(85.0)
    assert {c.group for c in held} == {"raise", "lower"} and sum(c.perturbed for c in held) == 12
    for c in held + val:
        assert 0 <= c.theta0 <= math.pi / 2 and 0 <= c.theta_T <= math.pi / 2
    evaluation = {(round(c.theta0, 6), round(c.theta_T, 6)) for c in build_cases(p, 2024, 4)}
    assert not evaluation & {(round(c.theta0, 6), round(c.theta_T, 6)) for c in held + val}


def test_bad_arguments_refused(tmp_path):
    assert main(["--combos", "pde+foo", "--out", str(tmp_path)]) == 2
    assert main(["--settle-s", "-1", "--out", str(tmp_path)]) == 2
