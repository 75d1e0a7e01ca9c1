"""``flexarm analyze`` on synthetic bags (written with rosbags directly) whose
metrics are known in closed form."""

import json
import math

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from scipy.optimize import brentq
from synthetic_bag import TS, header, joint_state, write_message

from flexarm_tools import analyze as A

C = 0.117  # m: synthetic static sag ω_s(θ) = −C cos θ
T_END, RATE = 9.0, 1000
LEGACY_COMMAND_TYPE = "std_msgs/msg/Float64"  # the unstamped command older bags hold
TH0, THT = math.radians(30), math.radians(60)
T_MOVE, DUR = 1.0, 4.0  # move starts at 1 s, θ_d is a cubic over 4 s
E_AMP = 0.002  # rad, tracking error amplitude: e = E_AMP sin(π(t−1)/4) during the move
B, TAU_W = 5e-3, 0.5  # dynamic tip deflection B e^{−(t−5)/τw} after the motion
T0_NS = 1_000_000_000_000


def static(theta):
    return -C * np.cos(theta)


def signals(t):
    s = np.clip((t - T_MOVE) / DUR, 0, 1)
    d = THT - TH0
    th_d = TH0 + d * (3 * s**2 - 2 * s**3)
    thd_d = d * (6 * s - 6 * s**2) / DUR
    inmove = (t >= T_MOVE) & (t <= T_MOVE + DUR)
    e = np.where(inmove, E_AMP * np.sin(math.pi * (t - T_MOVE) / DUR), 0.0)
    edot = np.where(inmove, E_AMP * math.pi / DUR * np.cos(math.pi * (t - T_MOVE) / DUR), 0.0)
    th = th_d - e
    thdot = thd_d - edot
    after = t >= T_MOVE + DUR
    sa = np.clip(t - (T_MOVE + DUR), 0, None)
    w_dyn = np.where(after, B * np.exp(-sa / TAU_W), 0.0)
    wdot_dyn = np.where(after, -B / TAU_W * np.exp(-sa / TAU_W), 0.0)
    w = static(th) + w_dyn
    wdot = C * np.sin(th) * thdot + wdot_dyn
    tau = 1400.0 * np.cos(th)
    return dict(th_d=th_d, th=th, thdot=thdot, w=w, wdot=wdot, w_dyn=w_dyn, wdot_dyn=wdot_dyn, tau=tau, e=e)


def write_bag(
    path,
    topics=("js", "td", "tq", "tgt", "traj", "valve"),
    tracker=False,
    burst=1,
    stamp_offset_ns=0,
    tip_span_s=(0.0, T_END),
):
    """burst=k: messages received in bursts of k ms (all at the end of each burst,
    as a busy subscriber takes them); stamp_offset_ns: header stamps on a clock
    that far from the recorder's."""
    t = np.arange(0, int(T_END * RATE)) / RATE
    S = signals(t)
    T = TS.types
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    c = {}
    spec = {
        "js": ("/joint_states", "sensor_msgs/msg/JointState"),
        "td": ("/tip_deflection", "sensor_msgs/msg/JointState"),
        "tq": ("/torque_command", "sensor_msgs/msg/JointState"),  # stamped (the controller's)
        "tq64": ("/torque_command", LEGACY_COMMAND_TYPE),  # an older bag's command
        "tgt": ("/target_angle", "std_msgs/msg/Float64"),
        "traj": ("/desired_trajectory", "trajectory_msgs/msg/JointTrajectory"),
        "valve": ("/valve_command", "std_msgs/msg/Float64"),
    }
    for k in topics:
        c[k] = w.add_connection(*spec[k], typestore=TS)
    if tracker:
        c["tp"] = w.add_connection("/tip_position", "geometry_msgs/msg/PointStamped", typestore=TS)

    def put(k, ns, msg):
        write_message(w, c[k], ns, msg)

    F64 = T["std_msgs/msg/Float64"]
    for i, ti in enumerate(t):
        stamp_ns = T0_NS + i * 1_000_000 + stamp_offset_ns
        hdr = header(stamp_ns)
        ns = T0_NS + ((i // burst) * burst + burst - 1) * 1_000_000 + (i % burst) * 1000
        if "tgt" in c and i == int(T_MOVE * RATE):
            put("tgt", ns, F64(data=THT))
        if "traj" in c and i % 100 == 0:
            tt = np.arange(0, 0.101, 0.01)
            pos = signals(ti + tt)["th_d"]
            pts = [
                T["trajectory_msgs/msg/JointTrajectoryPoint"](
                    positions=np.array([p]),
                    velocities=np.array([]),
                    accelerations=np.array([]),
                    effort=np.array([]),
                    time_from_start=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=int(round(x * 1e9))),
                )
                for x, p in zip(tt, pos)
            ]
            put("traj", ns, T["trajectory_msgs/msg/JointTrajectory"](header=hdr, joint_names=["theta"], points=pts))
        if "js" in c:
            put("js", ns, joint_state(hdr, ["theta"], [S["th"][i]], [S["thdot"][i]], [S["tau"][i] * 0.5]))
        if "td" in c and tip_span_s[0] <= ti <= tip_span_s[1]:
            put("td", ns, joint_state(hdr, ["tip_deflection"], [S["w"][i]], [S["wdot"][i]]))
        if "tp" in c:
            L, th, om = 4.5, S["th"][i], S["w"][i]
            # base_link, REP-103: the arm moves in the x-z plane (z up)
            pt = T["geometry_msgs/msg/Point"](
                x=L * math.cos(th) - om * math.sin(th), y=0.0, z=L * math.sin(th) + om * math.cos(th)
            )
            put("tp", ns, T["geometry_msgs/msg/PointStamped"](header=header(stamp_ns, "base_link"), point=pt))
        if "tq" in c:
            put("tq", ns, joint_state(hdr, ["theta"], effort=[S["tau"][i]]))
        if "tq64" in c:
            put("tq64", ns, F64(data=S["tau"][i]))
        if "valve" in c:
            put("valve", ns, F64(data=0.1))
    w.close()
    return t, S


def expected(t, S):
    span = t[-1] - t[0]
    band_e = math.radians(0.1)
    motion_end = brentq(lambda s: (THT - TH0) * (1 - s) ** 2 * (1 + 2 * s) - band_e, 0, 1) * DUR
    return {
        "tip_rate_rmse_dynamic": (B / TAU_W)
        * math.sqrt(TAU_W / 2 * (1 - math.exp(-2 * (t[-1] - T_MOVE - DUR) / TAU_W)) / span),
        "max_tip_deflection_dynamic": B,
        # θ dips just below 30° as the error grows faster than θ_d early in the move
        "max_tip_deflection_raw": float(np.max(np.abs(signals(np.linspace(0, T_END, 900001))["w"]))),
        "tracking_rmse_deg": math.degrees(math.sqrt(E_AMP**2 * DUR / 2 / span)),
        "peak_torque": float(np.max(np.abs(signals(np.linspace(0, T_END, 900001))["tau"]))),
        "settling_time_max": DUR + TAU_W * math.log(B / 1e-3),
        "motion_end_time": motion_end,
        # independent quadrature of the analytic signals
        "tip_rate_rmse_raw": math.sqrt(np.trapezoid(S["wdot"] ** 2, t) / span),
        "hub_work_abs": float(np.trapezoid(np.abs(S["tau"] * S["thdot"]), t)),
    }


@pytest.fixture(scope="module")
def full_bag(tmp_path_factory):
    p = tmp_path_factory.mktemp("an") / "synthetic"
    t, S = write_bag(p)
    return p, expected(t, S)


def test_analysis_returns_known_metrics(full_bag):
    bag, ex = full_bag
    # the bag carries the exact ω̇(L) as /tip_deflection velocity: metrics from it
    an = A.analyze_bag(bag, static=static, tip_rate="recorded")
    m = an.metrics
    assert m.n_moves == 1 and m.n_unsettled == 0
    assert m.tip_rate_rmse_dynamic == pytest.approx(ex["tip_rate_rmse_dynamic"], rel=2e-3)
    assert m.tip_rate_rmse_raw == pytest.approx(ex["tip_rate_rmse_raw"], rel=1e-6)
    assert m.max_tip_deflection_dynamic == pytest.approx(B, rel=1e-6)
    assert m.max_tip_deflection_raw == pytest.approx(ex["max_tip_deflection_raw"], rel=1e-7)
    assert m.max_tip_deflection_raw > C * math.cos(TH0)
    assert m.tracking_rmse_deg == pytest.approx(ex["tracking_rmse_deg"], rel=1e-2)
    assert m.peak_torque == pytest.approx(ex["peak_torque"], rel=1e-9)
    assert m.hub_work_abs == pytest.approx(ex["hub_work_abs"], rel=1e-3)
    assert m.settling_time_max == pytest.approx(ex["settling_time_max"], abs=2e-3)
    mv = m.moves[0]
    assert mv.theta_target_deg == pytest.approx(60.0)
    assert mv.theta_from_deg == pytest.approx(30.0, abs=1e-3)
    assert mv.motion_end_time == pytest.approx(ex["motion_end_time"], abs=2e-3)
    assert mv.max_dynamic_deflection_after == pytest.approx(B, rel=1e-3)
    assert mv.max_dynamic_deflection_during < 1e-9  # no vibration during the move
    assert not [x for x in an.missing if "absent" in x]


def test_tip_stream_shorter_than_theta_is_judged_where_both_are(tmp_path):
    """Nodes stop apart: the bridge's last ω(L) 5 ms before the last θ (and its first 0.2 s
    after the first). The move settles as in the full bag; a note says what was cut."""
    bag = tmp_path / "ragged"
    t, S = write_bag(bag, tip_span_s=(0.2, T_END - 0.005 - 1e-9))
    ex = expected(t, S)
    m = A.analyze_bag(bag, static=static, tip_rate="recorded").metrics
    assert m.n_moves == 1 and m.n_unsettled == 0
    assert m.settling_time_max == pytest.approx(ex["settling_time_max"], abs=2e-3)
    an = A.analyze_bag(bag, static=static, tip_rate="recorded")
    assert any("metrics where both are" in x for x in an.missing)


@pytest.mark.parametrize("offset_ns", [0, 500 * 10**9])
def test_bursty_receive_times_use_header_stamps(tmp_path, offset_ns):
    """Received in 10 ms bursts (a busy recorder), stamped at the sample instants,
    optionally on another clock (sim time): the header stamps give the true
    signals; receive times alone would not."""
    bag = tmp_path / "bursty"
    t, S = write_bag(bag, topics=("js", "td", "tq", "tgt", "traj"), burst=10, stamp_offset_ns=offset_ns)
    ex = expected(t, S)
    an = A.analyze_bag(bag, static=static, tip_rate="recorded")
    assert an.bag.time_base.startswith("header stamps")
    m = an.metrics
    assert m.tip_rate_rmse_dynamic == pytest.approx(ex["tip_rate_rmse_dynamic"], rel=5e-3)
    assert m.tracking_rmse_deg == pytest.approx(ex["tracking_rmse_deg"], rel=0.05)
    assert m.settling_time_max == pytest.approx(ex["settling_time_max"], abs=0.02)
    assert m.max_tip_deflection_dynamic == pytest.approx(B, rel=1e-3)
    if offset_ns:
        assert any("another clock" in x for x in an.missing)
    # receive time only: ω is a staircase, its differentiated rate is wrong
    rx = A.analyze_bag(bag, static=static, time_base="receive")
    assert rx.bag.time_base == "receive time"
    # θ taken up to 9 ms late against θ_d: the tracking figure is off by > 25 %
    assert abs(rx.metrics.tracking_rmse_deg / ex["tracking_rmse_deg"] - 1) > 0.25


def test_cli_writes_report_plots_and_json(full_bag, tmp_path, capsys):
    bag, ex = full_bag
    out = tmp_path / "rep"
    assert A.main([str(bag), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "RMSE ω̇(L) dynamic" in text and f"report: {out / 'report.md'}" in text
    md = (out / "report.md").read_text()
    for needle in (
        "## Metrics",
        "## Moves",
        "theta.png",
        "tip_deflection.png",
        "torque.png",
        "`/joint_states`",
        "30.0 → 60.0",
    ):
        assert needle in md
    for png in ("theta.png", "tip_deflection.png", "torque.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    j = json.loads((out / "metrics.json").read_text())
    # with the real beam model (rig.yaml), whose sag is also ≈ −0.117 cos θ
    assert j["static_deflection"].startswith("ArmModel")
    assert j["metrics"]["tracking_rmse_deg"] == pytest.approx(ex["tracking_rmse_deg"], rel=1e-2)
    assert j["metrics"]["max_tip_deflection_dynamic"] == pytest.approx(B, abs=1e-3)


def test_missing_topics_are_named(tmp_path, capsys):
    bag = tmp_path / "only_js"
    write_bag(bag, topics=("js",))
    assert A.main([str(bag), "--out", str(tmp_path / "r"), "--json", "--no-plots"]) == 0
    j = json.loads(capsys.readouterr().out)
    miss = "\n".join(j["missing"])
    for topic in ("/tip_deflection", "/target_angle", "/desired_trajectory", "/torque_command"):
        assert topic in miss
    assert "measured effort" in miss
    m = j["metrics"]
    assert m["tip_rate_rmse_raw"] is None and m["tracking_rmse_deg"] is None
    assert m["peak_torque"] == pytest.approx(0.5 * 1400 * math.cos(TH0), rel=1e-4)  # effort = τ/2
    assert "Missing or substituted" in (tmp_path / "r" / "report.md").read_text()


def test_torque_command_is_taken_at_its_stamp_and_older_float64_bags_still_read(tmp_path):
    """The stamped command (sensor_msgs/JointState) is placed at its header stamp, like the
    sensors: received in 10 ms bursts it still gives the exact torque. A bag of the older
    std_msgs/Float64 command is read on its receive time."""
    for key, burst, rel in (("tq", 10, 1e-9), ("tq64", 1, 1e-9)):
        bag = tmp_path / key
        t, S = write_bag(bag, topics=("js", "td", key, "tgt", "traj"), burst=burst)
        an = A.analyze_bag(bag, static=static, tip_rate="recorded")
        assert an.data.torque_source == "/torque_command"
        assert an.data.torque == pytest.approx(S["tau"][-an.data.t.size :], rel=rel, abs=1e-9), key
        assert an.metrics.peak_torque == pytest.approx(expected(t, S)["peak_torque"], rel=1e-9)


def test_tracker_only_bag_gives_deflection(tmp_path):
    bag = tmp_path / "rig_like"
    write_bag(bag, topics=("js", "tgt", "tq"), tracker=True)
    an = A.analyze_bag(bag, static=static)
    assert an.data.w_source.startswith("/tip_position")
    assert an.metrics.max_tip_deflection_dynamic == pytest.approx(B, rel=1e-6)
    assert an.metrics.settling_time_max == pytest.approx(DUR + TAU_W * math.log(B / 1e-3), abs=2e-3)


def test_bad_input_is_a_clear_error(tmp_path, capsys):
    assert A.main([str(tmp_path / "nope")]) == 2
    assert "not a bag directory" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert A.main([str(tmp_path / "empty")]) == 2
    assert "no .mcap or .db3" in capsys.readouterr().err
    bag = tmp_path / "no_js"
    write_bag(bag, topics=("tq",))
    assert A.main([str(bag)]) == 2
    assert "/joint_states" in capsys.readouterr().err
    assert A.main([str(bag), "--band-deflection", "-1"]) == 2


def test_gap_interpolation_leaves_nan():
    t_src = np.array([0.0, 0.001, 0.002, 0.5, 0.501])
    v = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    t = np.array([0.0005, 0.002, 0.1, 0.5005, 0.6])
    out = A._interp_gapped(t_src, v, t)
    assert out[0] == pytest.approx(0.5) and out[1] == 2.0 and out[3] == pytest.approx(3.5)
    assert np.isnan(out[2]) and np.isnan(out[4])
