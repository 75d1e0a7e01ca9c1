"""Parity (issue "One closed loop"): the lock-step graph over DDS against the in-process
loop on one move, through benchmarks/bench_parity.py's own functions.

PDE+ZVD 10° -> 30°, nominal plant: the graph (seven processes, real DDS, socketcand
CAN and the tracker's TCP line, the ground truth recorded into a rosbag2 file) and
``flexarm_experiments.evaluate.run_case`` (flexarm_experiments.rig_loop) give the same max
dynamic tip deflection during and after the move, within max(10 %, 0.5 mm).
"""

import math
import sys

import pytest

from conftest import REPO_ROOT

sys.path.insert(0, str(REPO_ROOT / "benchmarks"))

import bench_parity as bp  # noqa: E402


@pytest.mark.slow
@pytest.mark.timeout(600)  # the lock-step move runs at a fraction of real time on a loaded machine
def test_graph_and_in_process_loop_ring_alike(tmp_path):
    from flexarm_experiments import evaluate as ev
    from flexarm_model import load_params

    P = load_params()
    case = ev.Case("10->30", "raise", math.radians(10), math.radians(30), False, P, {})
    inproc_run = ev.run_case("pde", "zvd", case, P, bp.SETTLE_S)
    inproc = ev.run_metrics(inproc_run)
    graph = ev.run_metrics(bp.graph_run("pde", "zvd", 10.0, 30.0, inproc_run["t"][-1] + 1e-3, tmp_path))
    ok = bp.tolerance_ok(graph, inproc)
    msg = (
        f"graph {graph['max_dyn_deflection_during_mm']:.2f}/{graph['max_dyn_deflection_after_mm']:.2f} mm, "
        f"in-process {inproc['max_dyn_deflection_during_mm']:.2f}/{inproc['max_dyn_deflection_after_mm']:.2f} mm "
        f"(during/after); settling {graph['settling_time_s']:.2f} / {inproc['settling_time_s']:.2f} s"
    )
    print(msg)
    assert ok["during_ok"] and ok["after_ok"], msg
    # Both reach the target and the dynamic tip stays inside the demo's bound.
    assert graph["final_error_deg"] < 0.1 and inproc["final_error_deg"] < 0.1, msg
    assert max(graph["max_dyn_deflection_during_mm"], inproc["max_dyn_deflection_during_mm"]) < 5.0, msg
