"""A tip impulse through the lock-step graph (issue 17): the damped PDE profile over DDS rings
down as the in-process loop says it does.

The whole graph (plant, drivers, pde_controller with the ``damped`` profile's settings, planner,
recorder) holds at 45 deg; the probe sets the plant's ``disturbance.*`` parameters (a 10 N s
tip impulse, as benchmarks/bench_disturbance.py); the ground truth gives the dynamic tip
deflection. The same impulse at the same sim time through flexarm_experiments.rig_loop is the
reference: settling within 0.5 s of it and the max within max(10 %, 0.5 mm) (the parity
benchmark's tolerances).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import faultrig as fr
from conftest import ProcessGroup

pytestmark = [pytest.mark.slow]

HOLD_DEG = 45.0
FORCE_N, DURATION_S = 200.0, 0.05
WINDOW_S = 8.0
REST_TIP_M = 0.3e-3  # before the impulse: the start transient rung down
DAMPED = {"pde.cancel_fraction": 0.5, "pde.K_i": 6000.0}  # config/controller_damped.yaml


def _dynamic_tip(t, theta, w):
    from flexarm_model import load_params
    from flexarm_model.arm import ArmModel

    gain = ArmModel(load_params(), n_modes=4).matrices.static_tip_gain
    return w + gain * np.cos(theta)


def _settling(t, w_dyn, t_dist):
    after = t >= t_dist
    out = np.nonzero((np.abs(w_dyn) > 1e-3) & after)[0]
    return float(t[out[-1]] - t_dist) if out.size else 0.0, float(np.abs(w_dyn[after]).max())


def _in_process(t_dist: float):
    from flexarm_control.config import controller_config
    from flexarm_experiments.rig_loop import SchedulePlanner, make_rig_loop
    from flexarm_model import load_params

    rig = load_params()
    th0 = math.radians(HOLD_DEG)

    def hold(t):
        t = np.asarray(t, dtype=float)
        return np.full_like(t, th0), np.zeros_like(t), np.zeros_like(t)

    T = t_dist + WINDOW_S
    loop = make_rig_loop(rig, rig, controller_config(["lockstep", "damped"]), SchedulePlanner(hold, T), theta0=th0)
    r = loop.run(T, tip_forces=[(t_dist, t_dist + DURATION_S, FORCE_N)])
    return _settling(r.t, _dynamic_tip(r.t, r.theta, r.tip_deflection), t_dist)


@pytest.mark.timeout(900)
def test_tip_impulse_over_ros_rings_down_as_in_process(ros_env, ros_domain_id, tmp_path):
    group = ProcessGroup(ros_env)
    sets = tuple(f"pde_controller.{k}={v}" for k, v in DAMPED.items())
    fr.Graph(group, tmp_path, ros_domain_id, theta0_deg=HOLD_DEG, extra_sets=sets)
    probe = fr.Probe(
        ros_domain_id,
        topics=(
            "/diagnostics",
            "/sim/ground_truth/joint_states",
            "/sim/ground_truth/tip_deflection",
            "/sim/ground_truth/actuator",
        ),
    )
    try:
        armed = probe.wait_armed()
        got = probe.get_parameters("pde_controller", list(DAMPED))
        assert got == DAMPED, got
        t_armed = probe.now()
        probe.wait(lambda: probe.now() > t_armed + 1.0, 120, "1 s of sim time after the arming")

        def at_rest() -> bool:
            # The start's own ring must be gone, or the impulse's max is read on top of it.
            js = {
                fr.stamp_s(m.header.stamp): m.position[0]
                for _, _, m in probe.snapshot("/sim/ground_truth/joint_states")
            }
            tip = {
                fr.stamp_s(m.header.stamp): m.position[0]
                for _, _, m in probe.snapshot("/sim/ground_truth/tip_deflection")
            }
            ts = np.array(sorted(set(js) & set(tip)))
            if ts.size < 2 or ts[-1] - ts[0] < 0.5:
                return False
            ts = ts[ts >= ts[-1] - 0.5]
            w = _dynamic_tip(ts, np.array([js[t] for t in ts]), np.array([tip[t] for t in ts]))
            return float(np.abs(w).max()) < REST_TIP_M

        probe.wait(at_rest, 180, f"the link at rest (dynamic tip within {REST_TIP_M * 1e3:.1f} mm for 0.5 s)", poll=0.5)
        res = probe.set_parameters(
            "plant", {"disturbance.tip_force_duration": DURATION_S, "disturbance.tip_force": FORCE_N}
        )
        assert all(r.successful for r in res), [r.reason for r in res]

        def force_start():
            acts = probe.snapshot("/sim/ground_truth/actuator")
            ts = [
                fr.stamp_s(m.header.stamp)
                for _, _, m in acts
                if "tip_force" in m.name and m.position[m.name.index("tip_force")] > 0
            ]
            return min(ts) if ts else None

        t_dist = probe.wait(force_start, 120, "the tip force in the ground truth") - 0.01  # every 10 ticks
        probe.wait(lambda: probe.now() > t_dist + WINDOW_S + 0.5, 600, "the ring-down window")
        js = {fr.stamp_s(m.header.stamp): m.position[0] for _, _, m in probe.snapshot("/sim/ground_truth/joint_states")}
        tip = {
            fr.stamp_s(m.header.stamp): m.position[0] for _, _, m in probe.snapshot("/sim/ground_truth/tip_deflection")
        }
        ts = np.array(sorted(set(js) & set(tip)))
        ts = ts[ts <= t_dist + WINDOW_S]
        assert ts.size > 0.9 * (ts[-1] - ts[0]) / 1e-3, "the probe lost ground truth samples"
        w_dyn = _dynamic_tip(ts, np.array([js[t] for t in ts]), np.array([tip[t] for t in ts]))
        settle_graph, max_graph = _settling(ts, w_dyn, t_dist)
        # From the arming on (before it, "safe state" only says the inputs are not all in yet).
        safe = [
            d.message
            for d in probe.diags_since(armed.wall)
            if fr.controller_diag(d) and d.message.startswith("safe state")
        ]
        assert not safe, safe[:3]
    finally:
        probe.close()
        group.stop_all()
    settle_ref, max_ref = _in_process(round(t_dist, 3))
    print(
        f"tip impulse over ROS: settling {settle_graph:.2f} s, max {1e3 * max_graph:.1f} mm; "
        f"in-process {settle_ref:.2f} s, {1e3 * max_ref:.1f} mm"
    )
    assert max_graph > 5e-3  # the impulse rang the link
    assert settle_graph < 2.0
    assert abs(settle_graph - settle_ref) <= 0.5
    assert abs(max_graph - max_ref) <= max(0.1 * max_ref, 5e-4)
