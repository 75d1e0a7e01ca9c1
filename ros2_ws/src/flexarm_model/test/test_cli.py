import json
import math
import subprocess
import sys

import numpy as np
import pytest

from flexarm_model.__main__ import main


def test_info_json_has_the_figures(capsys):
    assert main(["info", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert len(rep["natural_frequencies_hz"]) == 5
    assert rep["natural_frequencies_hz"][0] == pytest.approx(1.5507, rel=1e-3)
    assert rep["static_tip_deflection_m"] == pytest.approx(-0.1167, rel=1e-3)
    assert rep["static_root_moment_Nm"] == pytest.approx(-1416.2, rel=1e-3)
    assert rep["rigid_inertia_kgm2"] == pytest.approx(7850 * 6.84e-4 * 4.5**3 / 3 + 20 * 4.5**2)


def test_info_table_runs_as_module():
    out = subprocess.run([sys.executable, "-m", "flexarm_model", "info"], capture_output=True, text=True, check=True)
    assert "natural frequencies" in out.stdout


def test_simulate_holds_under_holding_torque_and_moves_under_more(tmp_path):
    from flexarm_model import ArmModel, load_params

    hold = ArmModel(load_params()).holding_torque(math.radians(30))
    csv_in = tmp_path / "tau.csv"
    csv_in.write_text(f"t,tau\n0,{hold}\n1.0,{hold + 2000}\n2.0,{hold + 2000}\n")
    out = tmp_path / "out.csv"
    assert main(["simulate", "--torque", str(csv_in), "--out", str(out), "--theta0-deg", "30"]) == 0
    data = np.genfromtxt(out, delimiter=",", names=True)
    assert data["t"][-1] == pytest.approx(2.0)
    first = data[data["t"] < 1.0]
    assert np.abs(first["theta"] - math.radians(30)).max() < 1e-9
    assert data["theta"][-1] > math.radians(31)


@pytest.mark.parametrize(
    "content,msg",
    [
        ("time,torque\n0,1\n", "header"),
        ("t,tau\n0,abc\n", "two numbers"),
        ("t,tau\n0,1\n0,2\n", "increase"),
        ("t,tau\n0,nan\n", "non-finite"),
        ("t,tau\n", "no samples"),
    ],
)
def test_simulate_refuses_bad_csv(tmp_path, capsys, content, msg):
    f = tmp_path / "bad.csv"
    f.write_text(content)
    assert main(["simulate", "--torque", str(f), "--out", str(tmp_path / "o.csv")]) == 2
    assert msg in capsys.readouterr().err
