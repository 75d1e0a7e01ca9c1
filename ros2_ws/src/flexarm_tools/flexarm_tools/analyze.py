"""``flexarm analyze BAG``: metrics, plots and a Markdown report of one bag.

    flexarm analyze bags/run1 [--out DIR] [--params rig.yaml] [--json]
    python -m flexarm_tools.analyze bags/run1

Works on bags from the simulator and from the rig: only the interface-table
topics are used (docs/CONTRACTS.md), and each absent one is named in the
report with what it costs. No rclpy: messages are decoded with rosbags.

Time axis: the header stamps of the stamped topics (/joint_states,
/tip_deflection, /tip_position: the sample instants; /torque_command: the
controller's cycle time; receive times arrive in
bursts on a busy machine), the bag's receive time for header-less messages.
Stamps on another clock than the recorder's (sim time vs wall time, > 1 s
apart) are mapped onto the receive time by a least-squares line.
``--time-base receive`` uses receive times throughout.

Signals and their sources:

- θ, θ̇: /joint_states joint ``theta`` (position, velocity). Required; its
  samples are the common time base.
- ω(L): /tip_deflection (position); samples it lacks but /tip_position has
  are filled from the tracker; if it is absent, ω(L) from /tip_position
  (tracker tip in base_link, REP-103: x forward, z up, the arm in the x–z plane)
  as the tip's distance from the undeformed link line,
  ω = z cos θ − x sin θ (exact for a rigid rotation, unlike z − Lθ). Gaps
  longer than ``max_gap`` (beam interrupts) stay NaN, never bridged.
- ω̇(L): by default the zero-phase low-pass derivative of ω(L)
  (:func:`smooth_rate`, 10 Hz); ``--tip-rate`` picks the sample-to-sample
  difference, /tip_deflection's velocity, the observer's /control/estimate or
  the simulator's /sim/ground_truth/tip_deflection instead. Every one the bag
  has is put side by side, with its noise floor (rms at rest before the first
  move) and its error against the truth (:func:`tip_rates`).
- θ_T: /target_angle, held (zero-order) from each message on.
- θ_d: /desired_trajectory: each message's points at header.stamp +
  time_from_start (the plan's own time base, on the clock of the other header
  stamps), a newer trajectory replacing the older one from its start; linear
  between points. Without header stamps to map (receive-time base), a stamp more
  than 1 s away from its receive time is taken as another clock and the receive
  time as the start.
- τ: /torque_command (commanded: sensor_msgs/JointState joint ``theta``,
  effort[0], at its stamp; a bag of the older std_msgs/Float64 command is read
  by receive time), else /joint_states effort (measured r·F).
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

from flexarm_bag.bag_reader import BagError, deserialize, iter_bag
from flexarm_model import metrics as M
from flexarm_node import topics as T

TOPICS = {
    T.JOINT_STATES.name: "θ, θ̇ (and measured torque)",
    T.TIP_DEFLECTION.name: "ω(L), ω̇(L)",
    T.TIP_POSITION.name: "tracker tip position (fallback for ω(L))",
    T.TARGET_ANGLE.name: "θ_T (move segmentation, settling time)",
    T.DESIRED_TRAJECTORY.name: "θ_d (tracking RMSE, motion end)",
    T.TORQUE_COMMAND.name: "commanded torque τ",
    T.VALVE_COMMAND.name: "valve command (plot)",
    T.E_STOP.name: "e-stop events (plot)",
}

# Recorded when present, never named as missing (rig bags have none of them):
# the observer's estimate and the simulator's truth, for the ω̇(L) comparison.
OPTIONAL_TOPICS = {
    "/control/estimate": "observer's ω̂(L), ω̂̇(L) (position[1], velocity[1])",
    "/sim/ground_truth/tip_deflection": "true ω(L), ω̇(L) (simulator)",
    "/sim/ground_truth/joint_states": "true θ, θ̇ (simulator)",
}

MAX_GAP_S = 0.02  # ω samples further apart than this are a gap, not interpolated
CLOCK_MISMATCH_S = 1.0

# ω̇(L) estimate of a bag (docs/analysis.md, "Tip rate"): zero-phase low-pass
# derivative of ω(L). A Butterworth low-pass of this order run forward and
# backward (scipy.signal.sosfiltfilt: no phase lag, magnitude |H(f)|², so
# −6 dB at the bandwidth and 8th-order roll-off), then a central difference.
# The default passes the first mode (1.55 Hz) untouched (gain 1 − 2e-7) and
# takes the tracker's white noise off above it; the second mode (15.2 Hz,
# hub held) is outside it: a bag with ground truth shows what that leaves out
# (the "truth, same bandwidth" row of the report).
DEFAULT_RATE_BANDWIDTH_HZ = 10.0
RATE_FILTER_ORDER = 4
TIP_RATE_SOURCES = {
    "smooth": "zero-phase low-pass derivative of ω(L)",
    "difference": "sample-to-sample difference of ω(L)",
    "recorded": "/tip_deflection velocity (driver's estimate)",
    "observer": "/control/estimate ω̂̇(L) (controller's observer)",
    "truth": "/sim/ground_truth/tip_deflection ω̇(L) (simulator's truth)",
}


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
    estimate: Optional[Series] = None  # /control/estimate: w, wdot
    truth_tip: Optional[Series] = None  # /sim/ground_truth/tip_deflection: w, wdot
    truth_joint: Optional[Series] = None  # /sim/ground_truth/joint_states: theta, theta_dot
    traj_points: list = field(default_factory=list)  # (t_start, t_abs[], pos[])
    notes: list = field(default_factory=list)
    time_base: str = "receive time"
    stamp_map: Optional[Callable] = None  # header stamp [s] → analysis time [s]


def _first(seq, default=float("nan")):
    return float(seq[0]) if len(seq) else default


STAMPED = (
    T.JOINT_STATES.name,
    T.TIP_DEFLECTION.name,
    T.TIP_POSITION.name,
    T.TORQUE_COMMAND.name,
    "/control/estimate",
    "/sim/ground_truth/tip_deflection",
    "/sim/ground_truth/joint_states",
)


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
            d.time_base = f"header stamps, mapped onto receive time (other clock: offset {off:.1f} s, rate {b:.4f})"
            d.notes.append(
                f"header stamps are on another clock than the bag (offset {off:.1f} s): "
                "mapped onto the receive time by a linear fit"
            )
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

    if topic == "/control/estimate":
        names = list(msg.name)
        i = names.index("tip_deflection") if "tip_deflection" in names else 1
        return (
            stamp(msg.header),
            float(msg.position[i]) if i < len(msg.position) else math.nan,
            float(msg.velocity[i]) if i < len(msg.velocity) else math.nan,
        )
    if topic in (T.JOINT_STATES.name, "/sim/ground_truth/joint_states"):
        names = list(msg.name)
        i = names.index("theta") if "theta" in names else (0 if len(names) <= 1 else None)
        if i is None or i >= len(msg.position):
            return None
        return (
            stamp(msg.header),
            float(msg.position[i]),
            float(msg.velocity[i]) if i < len(msg.velocity) else math.nan,
            float(msg.effort[i]) if i < len(msg.effort) else math.nan,
        )
    if topic in (T.TIP_DEFLECTION.name, "/sim/ground_truth/tip_deflection"):
        return (stamp(msg.header), _first(msg.position), _first(msg.velocity))
    if topic == T.TIP_POSITION.name:  # base_link: the plane of motion is x-z
        return (stamp(msg.header), float(msg.point.x), float(msg.point.z))
    if topic == T.TORQUE_COMMAND.name:
        if not hasattr(msg, "effort"):  # an older bag: std_msgs/Float64, no stamp
            return (math.nan, float(msg.data))
        names = list(msg.name)
        i = names.index("theta") if "theta" in names else (0 if len(names) <= 1 else None)
        if i is None or i >= len(msg.effort):
            return None
        return (stamp(msg.header), float(msg.effort[i]))
    if topic == T.E_STOP.name:
        return (float(bool(msg.data)),)
    if topic == T.DESIRED_TRAJECTORY.name:
        tt, pp = [], []
        for p in msg.points:
            if len(p.positions):
                tt.append(p.time_from_start.sec + p.time_from_start.nanosec * 1e-9)
                pp.append(float(p.positions[0]))
        if not tt:
            return None
        return (_stamp_rel(msg.header.stamp, t0), np.array(tt), np.array(pp))
    return (float(msg.data),)  # the Float64 topics


def load_bag(path, t_start: Optional[float] = None, t_end: Optional[float] = None, time_base: str = "auto") -> BagData:
    """Decode the interface-table topics of a bag (clean or crash-cut).

    ``time_base``: ``auto`` (header stamps of JointState/PointStamped topics where
    set, receive time for the others), ``header`` (require stamps) or ``receive``.
    """
    if time_base not in ("auto", "header", "receive"):
        raise ValueError(f"time_base must be auto, header or receive, not {time_base!r}")
    path = Path(path)
    d = BagData(path)
    rows: dict[str, list] = {k: [] for k in (*TOPICS, *OPTIONAL_TOPICS)}
    t0 = None
    bad = 0
    for m in iter_bag(path, list(rows)):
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
        raise BagError(f"{path}: no interface-table topic in the bag (looked for {', '.join(TOPICS)})")
    d.t0_ns = t0
    if bad:
        d.notes.append(f"{bad} messages could not be decoded and were skipped")

    # Time axis of stamped messages: their header stamps (the sample instants;
    # receive times come in bursts on a busy machine and would turn a 1 ms step
    # of ω into a 0.1 ms one). Stamps on another clock than the recorder's
    # (sim time vs wall time) are mapped onto it by a least-squares line.
    to_t = _stamp_axis(d, rows, time_base)

    if rows[T.JOINT_STATES.name]:
        a = _sorted_unique(np.array(to_t(T.JOINT_STATES.name), dtype=float))
        d.joint = Series(a[:, 0], {"theta": a[:, 1], "theta_dot": a[:, 2], "effort": a[:, 3]})
    if rows[T.TIP_DEFLECTION.name]:
        a = _sorted_unique(np.array(to_t(T.TIP_DEFLECTION.name), dtype=float))
        d.tip_deflection = Series(a[:, 0], {"w": a[:, 1], "wdot": a[:, 2]})
    if rows[T.TIP_POSITION.name]:
        a = _sorted_unique(np.array(to_t(T.TIP_POSITION.name), dtype=float))
        d.tip_position = Series(a[:, 0], {"x": a[:, 1], "z": a[:, 2]})
    if rows[T.TORQUE_COMMAND.name]:
        a = _sorted_unique(np.array(to_t(T.TORQUE_COMMAND.name), dtype=float))
        d.torque_cmd = Series(a[:, 0], {"v": a[:, 1]})
    for key, topic, names in (
        ("estimate", "/control/estimate", ("w", "wdot")),
        ("truth_tip", "/sim/ground_truth/tip_deflection", ("w", "wdot")),
        ("truth_joint", "/sim/ground_truth/joint_states", ("theta", "theta_dot", "effort")),
    ):
        if rows[topic]:
            a = _sorted_unique(np.array(to_t(topic), dtype=float))
            setattr(d, key, Series(a[:, 0], {n: a[:, i + 1] for i, n in enumerate(names)}))
    for key, topic in (("target", T.TARGET_ANGLE.name), ("valve", T.VALVE_COMMAND.name), ("e_stop", T.E_STOP.name)):
        if rows[topic]:
            a = np.array(rows[topic], dtype=float)
            setattr(d, key, Series(a[:, 0], {"v": a[:, 1]}))
    shifted = 0
    for t, rel, tt, pp in rows[T.DESIRED_TRAJECTORY.name]:
        # A plan's stamp is its own time base (docs/CONTRACTS.md), on the planner's clock,
        # the clock of the other header stamps: legitimately far from its receive time.
        start = d.stamp_map(rel) if d.stamp_map is not None else rel
        if not math.isfinite(start) or (d.stamp_map is None and abs(start - t) > CLOCK_MISMATCH_S):
            start = t
            shifted += 1
        d.traj_points.append((start, start + tt, pp))
    if shifted:
        d.notes.append(
            f"{shifted} /desired_trajectory messages carry stamps of another clock: "
            "their receive time was taken as start"
        )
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


def _median_step(t) -> float:
    return float(np.median(np.diff(t))) if len(t) > 1 else MAX_GAP_S


def _runs(t_src, v_src, max_gap):
    """Index arrays of the gap-free runs of finite samples (gap: > max_gap or NaN)."""
    ok = np.isfinite(v_src)
    brk = np.flatnonzero((np.diff(t_src) > max_gap) | ~ok[1:] | ~ok[:-1]) + 1
    for seg in np.split(np.arange(t_src.size), brk):
        seg = seg[ok[seg]]
        if seg.size >= 2 and np.all(np.diff(t_src[seg]) > 0):
            yield seg


def smooth_rate(
    t_src,
    v_src,
    bandwidth_hz: float = DEFAULT_RATE_BANDWIDTH_HZ,
    order: int = RATE_FILTER_ORDER,
    max_gap: float = MAX_GAP_S,
) -> np.ndarray:
    """dv/dt by a zero-phase low-pass derivative, on the source samples.

    Each gap-free run (no step > ``max_gap``, no NaN) on its own: resampled
    linearly onto a uniform grid at its median step, low-passed by a Butterworth
    filter of ``order`` at ``bandwidth_hz`` run forward and backward
    (``scipy.signal.sosfiltfilt``, each end extended over 3/bandwidth by odd
    reflection, so a ramp keeps its slope at the edges), differentiated by central
    differences (``np.gradient``) and interpolated back onto the run's samples.
    Zero phase: a sinusoid below the bandwidth comes out with its exact phase and
    gain |H(f)|² = 1/(1 + (f/f_c)^(2·order)). Runs shorter than 1/bandwidth stay
    NaN (too short to separate signal from noise), as do runs sampled at less
    than 2.2 × the bandwidth (no room for the filter). Within about 1/bandwidth
    of a run's ends the estimate is less certain (no data beyond: tested to
    within 15 % of a sinusoid's rate amplitude there).
    """
    from scipy.signal import butter, sosfiltfilt

    t_src = np.asarray(t_src, dtype=float)
    v_src = np.asarray(v_src, dtype=float)
    out = np.full(t_src.shape, np.nan)
    if not (math.isfinite(bandwidth_hz) and bandwidth_hz > 0):
        raise ValueError("bandwidth_hz must be > 0")
    for seg in _runs(t_src, v_src, max_gap):
        ts, vs = t_src[seg], v_src[seg]
        dt = float(np.median(np.diff(ts)))
        fs = 1.0 / dt
        if ts[-1] - ts[0] < 1.0 / bandwidth_hz or bandwidth_hz >= fs / 2.2:
            continue
        n = int(round((ts[-1] - ts[0]) / dt)) + 1
        grid = ts[0] + dt * np.arange(n)
        vg = np.interp(grid, ts, vs)
        sos = butter(order, bandwidth_hz, fs=fs, output="sos")
        pad = min(n - 1, int(math.ceil(3.0 * fs / bandwidth_hz)))
        vf = sosfiltfilt(sos, vg, padtype="odd", padlen=pad)
        out[seg] = np.interp(ts, grid, np.gradient(vf, dt))
    return out


def segmented_rate(t_src, v_src, max_gap=MAX_GAP_S):
    """dv/dt on the source samples, differentiating each run of samples without a
    gap > max_gap (or NaN) on its own, so that a gap never becomes a slope
    (sample to sample: central differences, no smoothing)."""
    out = np.full(t_src.shape, np.nan)
    for seg in _runs(t_src, v_src, max_gap):
        out[seg] = np.gradient(v_src[seg], t_src[seg])
    return out


def desired_on(d: BagData, t: np.ndarray) -> Optional[np.ndarray]:
    """θ_d on t from the trajectory messages: a newer one replaces the older from its first
    point on (as the controller joins a plan: docs/CONTRACTS.md)."""
    if not d.traj_points:
        return None
    out = np.full(t.shape, np.nan)
    for k, (start, tt, pp) in enumerate(d.traj_points):
        first = tt[0] if tt.size else start
        end = d.traj_points[k + 1][1][0] if k + 1 < len(d.traj_points) and d.traj_points[k + 1][1].size else np.inf
        sel = (t >= (first if k else -np.inf)) & (t < end)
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
    rates: dict = field(default_factory=dict)  # TIP_RATE_SOURCES key (+ truth_band) → ω̇(L) on t
    tip_rate: str = "smooth"  # the key of wdot
    rate_bandwidth_hz: float = DEFAULT_RATE_BANDWIDTH_HZ
    w_truth: Optional[np.ndarray] = None  # true ω(L) on t (simulator bags)
    theta_truth: Optional[np.ndarray] = None
    theta_dot_truth: Optional[np.ndarray] = None


def align(d: BagData, tip_rate: str = "smooth", rate_bandwidth_hz: float = DEFAULT_RATE_BANDWIDTH_HZ) -> Aligned:
    """All signals on the /joint_states time base. ``tip_rate`` picks the ω̇(L)
    the metrics use (``TIP_RATE_SOURCES``); every available one is kept in
    ``rates`` for the side-by-side table."""
    if d.joint is None or d.joint.t.size < 2:
        raise BagError(f"{d.path}: /joint_states (θ) missing or with < 2 samples: no metrics without the joint angle")
    t = d.joint.t
    th = d.joint.v["theta"]
    thd = d.joint.v["theta_dot"]
    if not np.isfinite(thd).all():
        d.notes.append("/joint_states has no velocity: θ̇ differentiated from θ")
        thd = np.gradient(th, t)
    w = None
    w_source = "absent"
    w_src = None
    rates: dict[str, np.ndarray] = {}
    effort = d.joint.v["effort"]
    wd = None
    if d.tip_deflection is not None:
        t_w, w_src = d.tip_deflection.t, d.tip_deflection.v["w"]
        wd = d.tip_deflection.v["wdot"]
        w_source = T.TIP_DEFLECTION.name
        if d.tip_position is not None:
            # Samples the bridge did not publish (no θ in time) but the tracker gave:
            # ω from /tip_position with the bag's θ of the same instant, so that a
            # late θ in the bridge does not cut ω into short runs.
            tp = d.tip_position
            j = np.clip(np.searchsorted(t_w, tp.t), 1, max(t_w.size - 1, 1))
            near = np.minimum(np.abs(tp.t - t_w[j - 1]), np.abs(tp.t - t_w[np.minimum(j, t_w.size - 1)]))
            fill = (near > 0.5 * _median_step(t_w)) & (tp.t >= t[0]) & (tp.t <= t[-1])
            if t_w.size >= 2 and fill.any():
                th_at = np.interp(tp.t[fill], t, th)
                w_fill = tp.v["z"][fill] * np.cos(th_at) - tp.v["x"][fill] * np.sin(th_at)
                order = np.argsort(np.concatenate([t_w, tp.t[fill]]), kind="stable")
                t_w = np.concatenate([t_w, tp.t[fill]])[order]
                w_src = np.concatenate([w_src, w_fill])[order]
                w_source = "/tip_deflection (gaps filled from /tip_position)"
                d.notes.append(
                    f"{int(fill.sum())} ω(L) samples absent from /tip_deflection but "
                    "present in /tip_position: filled as z cos θ − x sin θ with the "
                    "bag's θ"
                )
    elif d.tip_position is not None:
        t_w = d.tip_position.t
        th_at = np.interp(t_w, t, th)
        x, z = d.tip_position.v["x"], d.tip_position.v["z"]
        w_src = z * np.cos(th_at) - x * np.sin(th_at)
        w_source = "/tip_position (z cos θ − x sin θ)"
        d.notes.append("/tip_deflection absent: ω(L) computed from /tip_position")
    if w_src is not None and t_w.size:
        # Nodes start and stop apart: a bag's ω(L) stream may begin after θ's or end before it
        # (the bridge stopped first). Judged where both are recorded, not as a missing tail.
        keep = (t >= t_w[0]) & (t <= t_w[-1])
        if keep.sum() >= 2 and not keep.all():
            d.notes.append(
                f"ω(L) recorded over {t_w[0]:.3f}–{t_w[-1]:.3f} s, θ over {t[0]:.3f}–{t[-1]:.3f} s: "
                f"metrics where both are ({int((~keep).sum())} θ samples outside)"
            )
            t, th, thd, effort = t[keep], th[keep], thd[keep], effort[keep]
    if d.tip_deflection is not None and wd is not None and np.isfinite(wd).sum() >= 2:
        rates["recorded"] = _interp_gapped(d.tip_deflection.t, wd, t)
    if w_src is not None:
        w = _interp_gapped(t_w, w_src, t)
        # differentiated on ω's own samples (per gap-free run), not on the θ time base
        rates["smooth"] = _interp_gapped(t_w, smooth_rate(t_w, w_src, rate_bandwidth_hz), t)
        rates["difference"] = _interp_gapped(t_w, segmented_rate(t_w, w_src), t)
    if d.estimate is not None and np.isfinite(d.estimate.v["wdot"]).sum() >= 2:
        te = d.estimate.t
        gap = max(MAX_GAP_S, 2.5 * float(np.median(np.diff(te)))) if te.size > 1 else MAX_GAP_S
        rates["observer"] = _interp_gapped(te, d.estimate.v["wdot"], t, max_gap=gap)
    w_truth = theta_truth = theta_dot_truth = None
    if d.truth_tip is not None:
        tt = d.truth_tip.t
        w_truth = _interp_gapped(tt, d.truth_tip.v["w"], t)
        if np.isfinite(d.truth_tip.v["wdot"]).sum() >= 2:
            rates["truth"] = _interp_gapped(tt, d.truth_tip.v["wdot"], t)
        rates["truth_band"] = _interp_gapped(tt, smooth_rate(tt, d.truth_tip.v["w"], rate_bandwidth_hz), t)
    if d.truth_joint is not None:
        theta_truth = _interp_gapped(d.truth_joint.t, d.truth_joint.v["theta"], t)
        theta_dot_truth = _interp_gapped(d.truth_joint.t, d.truth_joint.v["theta_dot"], t)
    if tip_rate not in TIP_RATE_SOURCES:
        raise ValueError(f"tip_rate must be one of {', '.join(TIP_RATE_SOURCES)}, not {tip_rate!r}")
    wdot = rates.get(tip_rate)
    if wdot is None and w is not None:
        raise BagError(f"--tip-rate {tip_rate} ({TIP_RATE_SOURCES[tip_rate]}): not in the bag")
    theta_T = _hold(d.target.t, d.target.v["v"], t) if d.target is not None else None
    theta_d = desired_on(d, t)
    if d.torque_cmd is not None:
        tau, src = _hold(d.torque_cmd.t, d.torque_cmd.v["v"], t), T.TORQUE_COMMAND.name
    elif np.isfinite(effort).any():
        tau, src = effort, "/joint_states effort (measured)"
        d.notes.append("/torque_command absent: torque metrics use the measured effort")
    else:
        tau, src = None, "absent"
    valve = _hold(d.valve.t, d.valve.v["v"], t) if d.valve is not None else None
    return Aligned(
        t,
        th,
        thd,
        theta_d,
        theta_T,
        w,
        wdot,
        tau,
        src,
        valve,
        w_source,
        rates,
        tip_rate,
        rate_bandwidth_hz,
        w_truth,
        theta_truth,
        theta_dot_truth,
    )


def static_model(params_path: Optional[str]) -> tuple[Optional[Callable], str]:
    """ω_s(θ) from the beam model, and a description (or None and why not)."""
    try:
        from flexarm_model import ArmModel, load_params

        p = load_params(params_path) if params_path else load_params()
        model = ArmModel(p)
        return model.static_tip_deflection, f"ArmModel({params_path or 'rig.yaml'})"
    except Exception as exc:  # the report says so; raw metrics still come
        return None, f"beam model unavailable ({exc})"


RATE_ROWS = (  # order and labels of the side-by-side ω̇(L) table
    ("smooth", "ω(L), zero-phase low-pass derivative"),
    ("difference", "ω(L), sample-to-sample difference"),
    ("recorded", "/tip_deflection velocity (driver)"),
    ("observer", "/control/estimate ω̂̇(L) (observer)"),
    ("truth", "/sim/ground_truth ω̇(L) (true)"),
    ("truth_band", "true ω(L), same low-pass derivative"),
)


@dataclass
class TipRateRow:
    key: str
    label: str
    rmse_raw: float  # m/s over the analysed span
    rmse_dynamic: float  # m/s, static-sag rate removed
    rest_rms_raw: float  # m/s in the rest window: the noise floor
    rest_rms_dynamic: float
    rms_error_vs_truth: float  # m/s, rms(ω̇ − ω̇_true) (raw), NaN without truth
    # m/s, rms(ω̇ − the true ω(L) through the same smoothing derivative): what is
    # left when the bandwidth's loss is taken out (the measurement's own error)
    rms_error_vs_truth_band: float = float("nan")


@dataclass
class TipRates:
    """The ω̇(L) estimates of one bag side by side (docs/analysis.md, "Tip rate")."""

    source: str  # the key the metrics use
    bandwidth_hz: float
    rest_window: tuple  # (t0, t1) [s] of the noise floor, NaN if none
    rest_window_note: str
    rows: list = field(default_factory=list)
    max_dynamic_deflection_truth: float = float("nan")  # m, max |ω_true − ω_s(θ)|

    def row(self, key: str) -> Optional[TipRateRow]:
        return next((r for r in self.rows if r.key == key), None)

    def to_dict(self) -> dict:
        from dataclasses import asdict

        def clean(v):  # JSON has no NaN: None means "not available"
            if isinstance(v, float) and not math.isfinite(v):
                return None
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, (list, tuple)):
                return [clean(x) for x in v]
            return v

        return clean(asdict(self))


def _window_rms(t, x, t0, t1) -> float:
    sel = (t >= t0) & (t <= t1)
    return M.time_rmse(t[sel], x[sel]) if sel.sum() >= 2 else float("nan")


def tip_rates(a: Aligned, static: Optional[Callable], moves: list, rest_window: Optional[tuple] = None) -> TipRates:
    """Every available ω̇(L) of ``a``: RMSE raw and dynamic, rms at rest (the
    noise floor), rms error against the simulator's truth when recorded.

    Rest window: ``rest_window`` (analysis seconds) if given, else from the first
    ω(L) sample to the first move's start (the arm holds its start angle)."""
    t = a.t
    if rest_window is not None:
        t0, t1 = (float(v) for v in rest_window)
        note = "given (--rest-window)"
    elif moves and a.w is not None and np.isfinite(a.w).any():
        # the smoothing derivative sees ~1/bandwidth either side: trim twice that
        trim = 2.0 / a.rate_bandwidth_hz
        t0 = float(t[np.flatnonzero(np.isfinite(a.w))[0]]) + trim
        t1 = float(moves[0].t_start) - trim
        note = f"from the first ω(L) sample to the first move's start, {trim:g} s (2/bandwidth) trimmed at each end"
        if not t1 > t0:
            t0 = t1 = float("nan")
            note = "the first move starts too early: no rest window (give one with --rest-window)"
    else:
        t0 = t1 = float("nan")
        note = "no move in the bag: no rest window (give one with --rest-window)"
    out = TipRates(a.tip_rate, a.rate_bandwidth_hz, (t0, t1), note)
    truth = a.rates.get("truth")
    truth_band = a.rates.get("truth_band")
    for key, label in RATE_ROWS:
        r = a.rates.get(key)
        if r is None:
            continue
        true_sig = key in ("truth", "truth_band")
        th = a.theta_truth if true_sig and a.theta_truth is not None else a.theta
        thd = a.theta_dot_truth if true_sig and a.theta_dot_truth is not None else a.theta_dot
        dyn = (
            M.dynamic_tip_deflection_rate(t, th, np.zeros_like(t), static, tip_deflection_rate=r, theta_dot=thd)
            if static is not None
            else np.full_like(t, np.nan)
        )
        out.rows.append(
            TipRateRow(
                key,
                label,
                M.time_rmse(t, r),
                M.time_rmse(t, dyn),
                _window_rms(t, r, t0, t1),
                _window_rms(t, dyn, t0, t1),
                M.time_rmse(t, r - truth) if truth is not None and key != "truth" else float("nan"),
                M.time_rmse(t, r - truth_band) if truth_band is not None and key == "smooth" else float("nan"),
            )
        )
    if a.w_truth is not None and static is not None:
        th = a.theta_truth if a.theta_truth is not None else a.theta
        out.max_dynamic_deflection_truth = M.peak_abs(M.dynamic_tip_deflection(th, a.w_truth, static))
    return out


@dataclass
class Analysis:
    bag: BagData
    data: Aligned
    metrics: M.RunMetrics
    static_source: str
    missing: list
    static: Optional[Callable] = None  # ω_s(θ) [m], None if unavailable
    tip_rates: Optional[TipRates] = None


def analyze_bag(
    path,
    params_path: Optional[str] = None,
    band_deflection: float = M.DEFAULT_BAND_DEFLECTION_M,
    band_angle: float = M.DEFAULT_BAND_ANGLE_RAD,
    t_start: Optional[float] = None,
    t_end: Optional[float] = None,
    static: Optional[Callable] = None,
    time_base: str = "auto",
    tip_rate: str = "smooth",
    rate_bandwidth_hz: float = DEFAULT_RATE_BANDWIDTH_HZ,
    rest_window: Optional[tuple] = None,
) -> Analysis:
    d = load_bag(path, t_start, t_end, time_base)
    a = align(d, tip_rate, rate_bandwidth_hz)
    if static is None:
        static, src = static_model(params_path)
    else:
        src = "given"
    m = M.compute_metrics(
        a.t,
        a.theta,
        theta_dot=a.theta_dot,
        theta_d=a.theta_d,
        theta_T=a.theta_T,
        tip_deflection=a.w,
        tip_deflection_rate=a.wdot,
        torque=a.torque,
        static_tip_deflection=static,
        band_angle=band_angle,
        band_deflection=band_deflection,
    )
    missing = [
        f"{topic} absent: no {what}"
        for topic, what in TOPICS.items()
        if topic not in d.counts and topic not in (T.TIP_POSITION.name, T.E_STOP.name)
    ]
    if T.TIP_DEFLECTION.name not in d.counts and T.TIP_POSITION.name not in d.counts:
        missing.append("neither /tip_deflection nor /tip_position: no vibration metrics")
    rates = tip_rates(a, static, m.moves, rest_window) if a.rates else None
    return Analysis(d, a, m, src, missing + d.notes + m.missing, static, rates)


def inside_bands_at_end(metrics: M.RunMetrics, t_end: float) -> list:
    """Per move: how long it stays inside the settling bands before its window
    ends (next move's start, else ``t_end``) — NaN if not settled. A move settled
    only a fraction of the 1.55 Hz period before its window ends is a ring whose
    last sample happens to lie in the band, not a settled arm."""
    out = []
    for k, mv in enumerate(metrics.moves):
        end = metrics.moves[k + 1].t_start if k + 1 < len(metrics.moves) else t_end
        out.append(end - (mv.t_start + mv.settling_time))
    return out


SETTLED_FOR_MIN_S = 1.0  # summary flag: settled less than this before the window ends


def _f(v, scale=1.0, fmt="{:.4g}"):
    return "n/a" if v is None or not math.isfinite(v) else fmt.format(v * scale)


def rate_source_text(a: Aligned) -> str:
    """What the metrics' ω̇(L) is, in words."""
    text = TIP_RATE_SOURCES[a.tip_rate]
    if a.tip_rate == "smooth":
        text += f", {a.rate_bandwidth_hz:g} Hz (Butterworth order {RATE_FILTER_ORDER}, forward-backward)"
    return text


def summary_lines(an: Analysis) -> list[str]:
    m = an.metrics
    f = _f
    short = sum(1 for x in inside_bands_at_end(m, float(an.data.t[-1])) if math.isfinite(x) and x < SETTLED_FOR_MIN_S)
    lines = [
        f"duration                 {f(m.duration, fmt='{:.2f}')} s, {m.n_moves} moves "
        f"({m.n_unsettled} unsettled"
        + (f"; {short} inside the bands less than {SETTLED_FOR_MIN_S:g} s before the next move" if short else "")
        + ")",
        f"ω̇(L) from               {rate_source_text(an.data)}",
        f"RMSE ω̇(L) raw            {f(m.tip_rate_rmse_raw)} m/s",
        f"RMSE ω̇(L) dynamic        {f(m.tip_rate_rmse_dynamic)} m/s",
    ]
    tr = an.tip_rates
    if tr is not None and tr.row(tr.source) is not None:
        r = tr.row(tr.source)
        if math.isfinite(tr.rest_window[0]):
            lines.append(
                f"ω̇(L) noise floor at rest {f(r.rest_rms_raw)} m/s rms "
                f"(t {tr.rest_window[0]:.2f}–{tr.rest_window[1]:.2f} s)"
            )
        else:
            lines.append(f"ω̇(L) noise floor at rest n/a: {tr.rest_window_note}")
        if math.isfinite(r.rms_error_vs_truth):
            lines.append(
                f"ω̇(L) error vs truth     {f(r.rms_error_vs_truth)} m/s rms"
                + (
                    f" ({f(r.rms_error_vs_truth_band)} against the truth through the same filter)"
                    if math.isfinite(r.rms_error_vs_truth_band)
                    else ""
                )
            )
        others = [x for x in tr.rows if x.key != tr.source]
        if others:
            lines.append(
                "ω̇(L) side by side       RMSE dynamic / at rest rms [m/s]: "
                + "; ".join(f"{x.key} {f(x.rmse_dynamic)} / {f(x.rest_rms_raw)}" for x in others)
            )
    lines += [
        f"max |ω(L)| raw           {f(m.max_tip_deflection_raw, 1e3)} mm",
        f"max |ω(L) − ω_s(θ)|      {f(m.max_tip_deflection_dynamic, 1e3)} mm"
        + (
            f" (true: {f(tr.max_dynamic_deflection_truth, 1e3)} mm)"
            if tr is not None and math.isfinite(tr.max_dynamic_deflection_truth)
            else ""
        ),
        f"settling time (worst)    {f(m.settling_time_max, fmt='{:.2f}')} s",
        f"tracking RMSE θ_d − θ    {f(m.tracking_rmse_deg)} deg",
        f"peak |τ|                 {f(m.peak_torque, fmt='{:.1f}')} N·m",
        f"hub work ∫|τ θ̇| dt       {f(m.hub_work_abs, fmt='{:.1f}')} J",
    ]
    return lines


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="flexarm analyze", description=__doc__.split("\n")[0])
    ap.add_argument("bag", help="rosbag2 directory (mcap or sqlite3; crash-cut bags too)")
    ap.add_argument("--out", help="report directory (default: <bag>_report next to the bag)")
    ap.add_argument(
        "--params",
        help="arm parameters YAML for the static deflection (default: the rig, flexarm_model/config/rig.yaml)",
    )
    ap.add_argument(
        "--band-deflection",
        type=float,
        default=M.DEFAULT_BAND_DEFLECTION_M,
        help="settling band on |ω_dyn| [m] (default 1e-3)",
    )
    ap.add_argument(
        "--band-angle-deg",
        type=float,
        default=math.degrees(M.DEFAULT_BAND_ANGLE_RAD),
        help="settling band on |θ_T − θ| [deg] (default 0.1)",
    )
    ap.add_argument(
        "--tip-rate",
        choices=list(TIP_RATE_SOURCES),
        default="smooth",
        help="the ω̇(L) the metrics use: "
        + "; ".join(f"{k}: {v}" for k, v in TIP_RATE_SOURCES.items())
        + " (default smooth; "
        "every one the bag has is shown side by side in the report)",
    )
    ap.add_argument(
        "--rate-bandwidth-hz",
        type=float,
        default=DEFAULT_RATE_BANDWIDTH_HZ,
        help="bandwidth of the smoothing derivative [Hz] (default "
        f"{DEFAULT_RATE_BANDWIDTH_HZ:g}: above the first mode, 1.55 Hz)",
    )
    ap.add_argument(
        "--rest-window",
        type=float,
        nargs=2,
        metavar=("T0", "T1"),
        help="noise-floor window [s of the analysis time axis] (default: from the first sample to the first move)",
    )
    ap.add_argument("--t-start", type=float, help="analyse from this many s after the bag start")
    ap.add_argument("--t-end", type=float, help="analyse until this many s after the bag start")
    ap.add_argument(
        "--time-base",
        choices=("auto", "header", "receive"),
        default="auto",
        help="time of stamped messages: header stamps (auto: where set) or bag receive time",
    )
    ap.add_argument("--no-plots", action="store_true", help="metrics and Markdown only")
    ap.add_argument("--json", action="store_true", help="print the metrics as JSON on stdout")
    return ap


class AnalyzeError(ValueError):
    """A bad option value (exit 2, like a bad bag)."""


def not_positive(args: argparse.Namespace, names: tuple[str, ...]) -> Optional[str]:
    """The first option of ``names`` (argparse dests) whose value is not finite and > 0, as its
    flag (``--band-angle-deg``); None if all are. For analyze's and the demo's option checks."""
    for name in names:
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            return f"--{name.replace('_', '-')}"
    return None


def run(argv=None):
    """``flexarm analyze`` without the exit code: parse ``argv``, analyse, write the
    report, print the summary (or JSON); returns (Analysis, report path). Raises
    AnalyzeError (bad option) or BagError (bad bag). Used by main() and the demo."""
    a = build_parser().parse_args(argv)
    bad = not_positive(a, ("band_deflection", "band_angle_deg", "rate_bandwidth_hz"))
    if bad:
        raise AnalyzeError(f"{bad} must be > 0")
    if a.rest_window is not None and not (a.rest_window[1] > a.rest_window[0]):
        raise AnalyzeError("--rest-window needs T1 > T0")
    an = analyze_bag(
        a.bag,
        a.params,
        a.band_deflection,
        math.radians(a.band_angle_deg),
        a.t_start,
        a.t_end,
        time_base=a.time_base,
        tip_rate=a.tip_rate,
        rate_bandwidth_hz=a.rate_bandwidth_hz,
        rest_window=a.rest_window,
    )
    from flexarm_tools.report import write_report

    bag = Path(a.bag).resolve()
    out = Path(a.out) if a.out else bag.with_name(bag.name + "_report")
    cmd = "flexarm analyze " + " ".join(argv if argv is not None else sys.argv[1:])
    report = write_report(an, out, command=cmd, plots=not a.no_plots)
    if a.json:
        print(
            json.dumps(
                {
                    "bag": str(bag),
                    "report": str(report),
                    "missing": an.missing,
                    "metrics": an.metrics.to_dict(),
                    "tip_rates": an.tip_rates.to_dict() if an.tip_rates else None,
                },
                indent=2,
            )
        )
    else:
        print(f"bag {bag}")
        for line in summary_lines(an):
            print("  " + line)
        for note in an.missing:
            print(f"  note: {note}")
        print(f"report: {report}")
    return an, report


def main(argv=None) -> int:
    try:
        run(argv)
    except (AnalyzeError, BagError) as exc:
        print(f"flexarm analyze: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
