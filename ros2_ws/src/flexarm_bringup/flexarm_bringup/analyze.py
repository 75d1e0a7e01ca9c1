"""``flexarm analyze BAG``: metrics, plots and a Markdown report of one bag.

    flexarm analyze bags/run1 [--out DIR] [--params rig.yaml] [--json]
    python -m flexarm_bringup.analyze bags/run1

Works on bags from the simulator and from the rig: only the interface-table
topics are used (docs/CONTRACTS.md), and each absent one is named in the
report with what it costs. No rclpy: messages are decoded with rosbags.

Time axis: the header stamps of the stamped topics (/joint_states,
/tip_deflection, /tip_position: the sample instants; receive times arrive in
bursts on a busy machine), the bag's receive time for header-less messages.
Stamps on another clock than the recorder's (sim time vs wall time, > 1 s
apart) are mapped onto the receive time by a least-squares line.
``--time-base receive`` uses receive times throughout.

Signals and their sources:

- θ, θ̇: /joint_states joint ``theta`` (position, velocity). Required; its
  samples are the common time base.
- ω(L), ω̇(L): /tip_deflection (position, velocity). If absent, ω(L) from
  /tip_position (tracker, base frame) as the tip's distance from the
  undeformed link line, ω = y cos θ − x sin θ (exact for a rigid rotation,
  unlike y − Lθ), and ω̇ by differentiation. Gaps longer than ``max_gap``
  (beam interrupts) stay NaN, never bridged.
- θ_T: /target_angle, held (zero-order) from each message on.
- θ_d: /desired_trajectory: each message's points at header.stamp +
  time_from_start, a newer trajectory replacing the older one from its start;
  linear between points. If the header stamp is more than 1 s away from the
  receive time (another clock, e.g. sim time vs wall time), the receive time is
  taken as the start.
- τ: /torque_command (commanded), else /joint_states effort (measured r·F).
- valve command: /valve_command (plot only). /e_stop: marked on the plots.

Vibration metrics come raw and dynamic (ω minus the static sag at the current
θ, from the beam model ``ArmModel(load_params(...)).static_tip_deflection``);
see flexarm_model.metrics for every definition.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from flexarm_bringup.recorder import BagError, deserialize, iter_bag
from flexarm_model import metrics as M

TOPICS = {
    "/joint_states": "θ, θ̇ (and measured torque)",
    "/tip_deflection": "ω(L), ω̇(L)",
    "/tip_position": "tracker tip position (fallback for ω(L))",
    "/target_angle": "θ_T (move segmentation, settling time)",
    "/desired_trajectory": "θ_d (tracking RMSE, motion end)",
    "/torque_command": "commanded torque τ",
    "/valve_command": "valve command (plot)",
    "/e_stop": "e-stop events (plot)",
}

MAX_GAP_S = 0.02  # ω samples further apart than this are a gap, not interpolated
CLOCK_MISMATCH_S = 1.0


@dataclass
class Series:
    """Raw per-topic samples: times [s from bag start] and values."""

    t: np.ndarray
    v: dict = field(default_factory=dict)


@dataclass
class BagData:
    path: Path
    t0_ns: int = 0
    counts: dict = field(default_factory=dict)  # topic → messages
    types: dict = field(default_factory=dict)
    joint: Optional[Series] = None
    tip_deflection: Optional[Series] = None
    tip_position: Optional[Series] = None
    target: Optional[Series] = None
    torque_cmd: Optional[Series] = None
    valve: Optional[Series] = None
    e_stop: Optional[Series] = None
    traj_points: list = field(default_factory=list)  # (t_start, t_abs[], pos[])
    notes: list = field(default_factory=list)
    time_base: str = "receive time"
    stamp_map: Optional[Callable] = None  # header stamp [s] → analysis time [s]


def _first(seq, default=float("nan")):
    return float(seq[0]) if len(seq) else default


STAMPED = ("/joint_states", "/tip_deflection", "/tip_position")


def _stamp_rel(stamp, t0_ns: int) -> float:
    """A builtin_interfaces/Time as seconds after t0 (integer ns first: no
    float rounding of epoch-sized values)."""
    return (int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec) - t0_ns) * 1e-9


def _sorted_unique(a: np.ndarray) -> np.ndarray:
    """Rows sorted by time (column 0), one per instant (the last one wins)."""
    a = a[np.argsort(a[:, 0], kind="stable")]
    keep = np.append(np.diff(a[:, 0]) > 0, True)
    return a[keep]


def _stamp_axis(d: "BagData", rows: dict, time_base: str):
    """Set d.stamp_map (header stamp [s after t0] → analysis time [s]) from the
    (receive, stamp) pairs of the stamped topics; returns topic → rows (t, *values)
    with t the mapped stamp where there is one, else the receive time."""
    pairs = [(r[1], r[0]) for topic in STAMPED for r in rows[topic] if math.isfinite(r[1])]
    d.stamp_map = None
    if time_base == "header" or (time_base == "auto" and len(pairs) >= 2):
        if len(pairs) < 2:
            raise BagError("--time-base header: no header stamps in the stamped topics")
        st, rc = np.array(pairs).T
        off = float(np.median(rc - st))
        if abs(off) <= CLOCK_MISMATCH_S:
            d.stamp_map = lambda s: s
            d.time_base = "header stamps (same clock as the recorder)"
        else:
            b, a = np.polyfit(st - st[0], rc, 1)
            s0 = st[0]
            d.stamp_map = lambda s: a + b * (s - s0)
            d.time_base = (f"header stamps, mapped onto receive time (other clock: offset "
                           f"{off:.1f} s, rate {b:.4f})")
            d.notes.append(f"header stamps are on another clock than the bag (offset {off:.1f} s): "
                           "mapped onto the receive time by a linear fit")
    else:
        d.time_base = "receive time"

    def to_t(topic):
        out = []
        for r in rows[topic]:
            t = d.stamp_map(r[1]) if d.stamp_map is not None and math.isfinite(r[1]) else r[0]
            out.append((t, *r[2:]))
        return out

    return to_t


def _extract(topic: str, msg, t0: int):
    """The few numbers analysis needs from one message, kept instead of the
    message (an hour at 1 kHz is millions of them). Stamped topics give
    (stamp [s after t0] or NaN, values...). None: skip the message."""
    def stamp(h):
        return _stamp_rel(h.stamp, t0) if (h.stamp.sec or h.stamp.nanosec) else math.nan

    if topic == "/joint_states":
        names = list(msg.name)
        i = names.index("theta") if "theta" in names else (0 if len(names) <= 1 else None)
        if i is None or i >= len(msg.position):
            return None
        return (stamp(msg.header), float(msg.position[i]),
                float(msg.velocity[i]) if i < len(msg.velocity) else math.nan,
                float(msg.effort[i]) if i < len(msg.effort) else math.nan)
    if topic == "/tip_deflection":
        return (stamp(msg.header), _first(msg.position), _first(msg.velocity))
    if topic == "/tip_position":
        return (stamp(msg.header), float(msg.point.x), float(msg.point.y))
    if topic == "/e_stop":
        return (float(bool(msg.data)),)
    if topic == "/desired_trajectory":
        tt, pp = [], []
        for p in msg.points:
            if len(p.positions):
                tt.append(p.time_from_start.sec + p.time_from_start.nanosec * 1e-9)
                pp.append(float(p.positions[0]))
        if not tt:
            return None
        return (_stamp_rel(msg.header.stamp, t0), np.array(tt), np.array(pp))
    return (float(msg.data),)  # the Float64 topics


def load_bag(path, t_start: Optional[float] = None, t_end: Optional[float] = None,
             time_base: str = "auto") -> BagData:
    """Decode the interface-table topics of a bag (clean or crash-cut).

    ``time_base``: ``auto`` (header stamps of JointState/PointStamped topics where
    set, receive time for the others), ``header`` (require stamps) or ``receive``.
    """
    if time_base not in ("auto", "header", "receive"):
        raise ValueError(f"time_base must be auto, header or receive, not {time_base!r}")
    path = Path(path)
    d = BagData(path)
    rows: dict[str, list] = {k: [] for k in TOPICS}
    t0 = None
    bad = 0
    for m in iter_bag(path, list(TOPICS)):
        if t0 is None:
            t0 = m.timestamp
        t = (m.timestamp - t0) * 1e-9
        if (t_start is not None and t < t_start) or (t_end is not None and t > t_end):
            continue
        d.counts[m.topic] = d.counts.get(m.topic, 0) + 1
        d.types[m.topic] = m.msgtype
        try:
            r = _extract(m.topic, deserialize(m), t0)
        except Exception:  # a corrupt message is skipped and counted, not fatal
            bad += 1
            continue
        if r is not None:
            rows[m.topic].append((t, *r))
    if t0 is None:
        raise BagError(f"{path}: no interface-table topic in the bag "
                       f"(looked for {', '.join(TOPICS)})")
    d.t0_ns = t0
    if bad:
        d.notes.append(f"{bad} messages could not be decoded and were skipped")

    # Time axis of stamped messages: their header stamps (the sample instants;
    # receive times come in bursts on a busy machine and would turn a 1 ms step
    # of ω into a 0.1 ms one). Stamps on another clock than the recorder's
    # (sim time vs wall time) are mapped onto it by a least-squares line.
    to_t = _stamp_axis(d, rows, time_base)

    if rows["/joint_states"]:
        a = _sorted_unique(np.array(to_t("/joint_states"), dtype=float))
        d.joint = Series(a[:, 0], {"theta": a[:, 1], "theta_dot": a[:, 2], "effort": a[:, 3]})
    if rows["/tip_deflection"]:
        a = _sorted_unique(np.array(to_t("/tip_deflection"), dtype=float))
        d.tip_deflection = Series(a[:, 0], {"w": a[:, 1], "wdot": a[:, 2]})
    if rows["/tip_position"]:
        a = _sorted_unique(np.array(to_t("/tip_position"), dtype=float))
        d.tip_position = Series(a[:, 0], {"x": a[:, 1], "y": a[:, 2]})
    for key, topic in (("target", "/target_angle"), ("torque_cmd", "/torque_command"),
                       ("valve", "/valve_command"), ("e_stop", "/e_stop")):
        if rows[topic]:
            a = np.array(rows[topic], dtype=float)
            setattr(d, key, Series(a[:, 0], {"v": a[:, 1]}))
    shifted = 0
    for t, rel, tt, pp in rows["/desired_trajectory"]:
        start = d.stamp_map(rel) if d.stamp_map is not None else rel
        if not math.isfinite(start) or abs(start - t) > CLOCK_MISMATCH_S:
            start = t
            shifted += 1
        d.traj_points.append((start, start + tt, pp))
    if shifted:
        d.notes.append(f"{shifted} /desired_trajectory messages carry stamps of another clock: "
                       "their receive time was taken as start")
    return d


def _hold(t_src, v_src, t):
    """Zero-order hold of (t_src, v_src) on t; NaN before the first sample."""
    idx = np.searchsorted(t_src, t, side="right") - 1
    out = np.where(idx >= 0, v_src[np.clip(idx, 0, None)], np.nan)
    return out.astype(float)


def _interp_gapped(t_src, v_src, t, max_gap=MAX_GAP_S):
    """Linear interpolation that leaves NaN across gaps > max_gap and outside the data."""
    ok = np.isfinite(v_src)
    t_src, v_src = t_src[ok], v_src[ok]
    if t_src.size < 2:
        return np.full(t.shape, np.nan)
    out = np.interp(t, t_src, v_src, left=np.nan, right=np.nan)
    j = np.searchsorted(t_src, t)
    j = np.clip(j, 1, t_src.size - 1)
    gap = (t_src[j] - t_src[j - 1]) > max_gap
    exact = np.isclose(t, t_src[j]) | np.isclose(t, t_src[j - 1])
    out[gap & ~exact] = np.nan
    return out


def segmented_rate(t_src, v_src, max_gap=MAX_GAP_S):
    """dv/dt on the source samples, differentiating each run of samples without a
    gap > max_gap (or NaN) on its own, so that a gap never becomes a slope."""
    out = np.full(t_src.shape, np.nan)
    ok = np.isfinite(v_src)
    brk = np.flatnonzero((np.diff(t_src) > max_gap) | ~ok[1:] | ~ok[:-1]) + 1
    for seg in np.split(np.arange(t_src.size), brk):
        seg = seg[ok[seg]]
        if seg.size >= 2 and np.all(np.diff(t_src[seg]) > 0):
            out[seg] = np.gradient(v_src[seg], t_src[seg])
    return out


def desired_on(d: BagData, t: np.ndarray) -> Optional[np.ndarray]:
    """θ_d on t from the trajectory messages (newer replaces older from its start)."""
    if not d.traj_points:
        return None
    out = np.full(t.shape, np.nan)
    for k, (start, tt, pp) in enumerate(d.traj_points):
        end = d.traj_points[k + 1][0] if k + 1 < len(d.traj_points) else np.inf
        sel = (t >= start) & (t < end)
        if not sel.any():
            continue
        if tt.size == 1:
            out[sel] = pp[0]
        else:
            # before the first point: hold it; after the last: hold the last (the
            # controller keeps the final setpoint until a new trajectory comes)
            out[sel] = np.interp(t[sel], tt, pp)
    return out


@dataclass
class Aligned:
    t: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    theta_d: Optional[np.ndarray]
    theta_T: Optional[np.ndarray]
    w: Optional[np.ndarray]
    wdot: Optional[np.ndarray]
    torque: Optional[np.ndarray]
    torque_source: str
    valve: Optional[np.ndarray]
    w_source: str


def align(d: BagData) -> Aligned:
    if d.joint is None or d.joint.t.size < 2:
        raise BagError(f"{d.path}: /joint_states (θ) missing or with < 2 samples: "
                       "no metrics without the joint angle")
    t = d.joint.t
    th = d.joint.v["theta"]
    thd = d.joint.v["theta_dot"]
    if not np.isfinite(thd).all():
        d.notes.append("/joint_states has no velocity: θ̇ differentiated from θ")
        thd = np.gradient(th, t)
    w = wdot = None
    w_source = "absent"
    w_src = None
    if d.tip_deflection is not None:
        t_w, w_src = d.tip_deflection.t, d.tip_deflection.v["w"]
        wd = d.tip_deflection.v["wdot"]
        if np.isfinite(wd).sum() >= 2:
            wdot = _interp_gapped(t_w, wd, t)
        w_source = "/tip_deflection"
    elif d.tip_position is not None:
        t_w = d.tip_position.t
        th_at = np.interp(t_w, t, th)
        x, y = d.tip_position.v["x"], d.tip_position.v["y"]
        w_src = y * np.cos(th_at) - x * np.sin(th_at)
        w_source = "/tip_position (y cos θ − x sin θ)"
        d.notes.append("/tip_deflection absent: ω(L) computed from /tip_position")
    if w_src is not None:
        w = _interp_gapped(t_w, w_src, t)
        if wdot is None:
            # differentiate on ω's own samples, not on the θ time base
            wdot = _interp_gapped(t_w, segmented_rate(t_w, w_src), t)
            d.notes.append(f"ω̇(L) not in {w_source.split()[0]}: differentiated from ω(L) "
                           "(per gap-free run of samples)")
    theta_T = _hold(d.target.t, d.target.v["v"], t) if d.target is not None else None
    theta_d = desired_on(d, t)
    if d.torque_cmd is not None:
        tau, src = _hold(d.torque_cmd.t, d.torque_cmd.v["v"], t), "/torque_command"
    elif np.isfinite(d.joint.v["effort"]).any():
        tau, src = d.joint.v["effort"], "/joint_states effort (measured)"
        d.notes.append("/torque_command absent: torque metrics use the measured effort")
    else:
        tau, src = None, "absent"
    valve = _hold(d.valve.t, d.valve.v["v"], t) if d.valve is not None else None
    return Aligned(t, th, thd, theta_d, theta_T, w, wdot, tau, src, valve, w_source)


def static_model(params_path: Optional[str]) -> tuple[Optional[Callable], str]:
    """ω_s(θ) from the beam model, and a description (or None and why not)."""
    try:
        from flexarm_model import ArmModel, load_params

        p = load_params(params_path) if params_path else load_params()
        model = ArmModel(p)
        return model.static_tip_deflection, f"ArmModel({params_path or 'rig.yaml'})"
    except Exception as exc:  # the report says so; raw metrics still come
        return None, f"beam model unavailable ({exc})"


@dataclass
class Analysis:
    bag: BagData
    data: Aligned
    metrics: M.RunMetrics
    static_source: str
    missing: list
    static: Optional[Callable] = None  # ω_s(θ) [m], None if unavailable


def analyze_bag(path, params_path: Optional[str] = None,
                band_deflection: float = M.DEFAULT_BAND_DEFLECTION_M,
                band_angle: float = M.DEFAULT_BAND_ANGLE_RAD,
                t_start: Optional[float] = None, t_end: Optional[float] = None,
                static: Optional[Callable] = None, time_base: str = "auto") -> Analysis:
    d = load_bag(path, t_start, t_end, time_base)
    a = align(d)
    if static is None:
        static, src = static_model(params_path)
    else:
        src = "given"
    m = M.compute_metrics(a.t, a.theta, theta_dot=a.theta_dot, theta_d=a.theta_d,
                          theta_T=a.theta_T, tip_deflection=a.w, tip_deflection_rate=a.wdot,
                          torque=a.torque, static_tip_deflection=static,
                          band_angle=band_angle, band_deflection=band_deflection)
    missing = [f"{topic} absent: no {what}" for topic, what in TOPICS.items()
               if topic not in d.counts and topic not in ("/tip_position", "/e_stop")]
    if "/tip_deflection" not in d.counts and "/tip_position" not in d.counts:
        missing.append("neither /tip_deflection nor /tip_position: no vibration metrics")
    return Analysis(d, a, m, src, missing + d.notes + m.missing, static)


def summary_lines(an: Analysis) -> list[str]:
    m = an.metrics

    def f(v, scale=1.0, fmt="{:.4g}"):
        return "n/a" if v is None or not math.isfinite(v) else fmt.format(v * scale)

    return [
        f"duration                 {f(m.duration, fmt='{:.2f}')} s, {m.n_moves} moves "
        f"({m.n_unsettled} unsettled)",
        f"RMSE ω̇(L) raw            {f(m.tip_rate_rmse_raw)} m/s",
        f"RMSE ω̇(L) dynamic        {f(m.tip_rate_rmse_dynamic)} m/s",
        f"max |ω(L)| raw           {f(m.max_tip_deflection_raw, 1e3)} mm",
        f"max |ω(L) − ω_s(θ)|      {f(m.max_tip_deflection_dynamic, 1e3)} mm",
        f"settling time (worst)    {f(m.settling_time_max, fmt='{:.2f}')} s",
        f"tracking RMSE θ_d − θ    {f(m.tracking_rmse_deg)} deg",
        f"peak |τ|                 {f(m.peak_torque, fmt='{:.1f}')} N·m",
        f"hub work ∫|τ θ̇| dt       {f(m.hub_work_abs, fmt='{:.1f}')} J",
    ]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="flexarm analyze", description=__doc__.split("\n")[0])
    ap.add_argument("bag", help="rosbag2 directory (mcap or sqlite3; crash-cut bags too)")
    ap.add_argument("--out", help="report directory (default: <bag>_report next to the bag)")
    ap.add_argument("--params", help="arm parameters YAML for the static deflection "
                                     "(default: the rig, flexarm_model/config/rig.yaml)")
    ap.add_argument("--band-deflection", type=float, default=M.DEFAULT_BAND_DEFLECTION_M,
                    help="settling band on |ω_dyn| [m] (default 1e-3)")
    ap.add_argument("--band-angle-deg", type=float, default=math.degrees(M.DEFAULT_BAND_ANGLE_RAD),
                    help="settling band on |θ_T − θ| [deg] (default 0.1)")
    ap.add_argument("--t-start", type=float, help="analyse from this many s after the bag start")
    ap.add_argument("--t-end", type=float, help="analyse until this many s after the bag start")
    ap.add_argument("--time-base", choices=("auto", "header", "receive"), default="auto",
                    help="time of stamped messages: header stamps (auto: where set) or "
                         "bag receive time")
    ap.add_argument("--no-plots", action="store_true", help="metrics and Markdown only")
    ap.add_argument("--json", action="store_true", help="print the metrics as JSON on stdout")
    return ap


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    for name in ("band_deflection", "band_angle_deg"):
        v = getattr(a, name)
        if not (math.isfinite(v) and v > 0):
            print(f"flexarm analyze: --{name.replace('_', '-')} must be > 0", file=sys.stderr)
            return 2
    try:
        an = analyze_bag(a.bag, a.params, a.band_deflection, math.radians(a.band_angle_deg),
                         a.t_start, a.t_end, time_base=a.time_base)
    except BagError as exc:
        print(f"flexarm analyze: {exc}", file=sys.stderr)
        return 2
    from flexarm_bringup.report import write_report

    bag = Path(a.bag).resolve()
    out = Path(a.out) if a.out else bag.with_name(bag.name + "_report")
    cmd = "flexarm analyze " + " ".join(argv if argv is not None else sys.argv[1:])
    report = write_report(an, out, command=cmd, plots=not a.no_plots)
    if a.json:
        print(json.dumps({"bag": str(bag), "report": str(report), "missing": an.missing,
                          "metrics": an.metrics.to_dict()}, indent=2))
    else:
        print(f"bag {bag}")
        for line in summary_lines(an):
            print("  " + line)
        for note in an.missing:
            print(f"  note: {note}")
        print(f"report: {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
