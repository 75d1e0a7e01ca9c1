"""The soak's bag against what the benchmark received: counts, order, finiteness, the recorder's own
counts; read with the project's bag reader (flexarm_bag.bag_reader)."""

from __future__ import annotations

import math
import re
import time
from array import array
from pathlib import Path

import numpy as np

from flexarm_bag.bag_reader import (
    FAST_DECODERS,
    BagError,
    bag_info,
    bag_is_complete,
    decode_fast,
    deserialize,
    iter_bag,
)

from .driver import RECORDER, STAMPED, SoakNode

COUNT_TOLERANCE = 2  # messages, for the receive-time count comparison of header-less topics
# The fast decoder is compared with rosbags' deserializer on every this-many-th stamped message.
CROSS_CHECK_EVERY = 997


def _nan_in(obj) -> bool:
    for v in obj:
        if isinstance(v, np.ndarray):
            if v.size and not np.all(np.isfinite(v)):
                return True
        elif isinstance(v, float) and not math.isfinite(v):
            return True
    return False


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _fast_matches_rosbags(m, st: int, values: tuple) -> bool:
    msg = deserialize(m)
    ref = (
        [*msg.position, *msg.velocity, *msg.effort]
        if m.msgtype.endswith("JointState")
        else [msg.point.x, msg.point.y, msg.point.z]
    )
    return _stamp(msg) == st and np.array_equal(np.asarray(ref), np.asarray(values), equal_nan=True)


def check_bag(bag: Path, node: SoakNode, margin_ns: int) -> dict:
    """Open the bag; counts vs this process, monotonic stamps, NaN."""
    out: dict = {"path": str(bag)}
    try:
        size = sum(f.stat().st_size for f in bag.iterdir() if f.is_file())
        out["size_mb"] = round(size / 2**20, 1)
        if not bag_is_complete(bag):
            raise BagError(f"{bag}: no metadata.yaml (not closed cleanly)")
        info = bag_info(bag)
    except Exception as exc:  # noqa: BLE001 - an unreadable bag is a result, not a crash
        out["open_error"] = repr(exc)
        return out
    t0 = time.monotonic()
    per = {
        t: {"msgtype": i.msgtype, "n": 0, "log": array("q"), "stamp": array("q"), "nan": 0, "decode_errors": 0}
        for t, i in info.topics.items()
    }
    checked = mismatched = 0
    for m in iter_bag(bag):
        p = per[m.topic]
        p["n"] += 1
        p["log"].append(m.timestamp)
        try:
            if m.msgtype in FAST_DECODERS:
                st, values = decode_fast(m.msgtype, m.data)
                bad = not all(map(math.isfinite, values))
                if st is not None:
                    if m.topic in STAMPED:
                        p["stamp"].append(st)
                    if p["n"] % CROSS_CHECK_EVERY == 1:  # the fast decoder against rosbags', on a sample
                        checked += 1
                        mismatched += not _fast_matches_rosbags(m, st, values)
            else:
                msg = deserialize(m)
                bad = False
                if m.msgtype == "trajectory_msgs/msg/JointTrajectory":
                    bad = any(_nan_in((pt.positions, pt.velocities, pt.accelerations)) for pt in msg.points)
                if m.topic in STAMPED:
                    p["stamp"].append(_stamp(msg))
        except Exception:  # noqa: BLE001 - counted: a message that does not decode
            p["decode_errors"] += 1
            continue
        p["nan"] += bad
    out["read_s"] = round(time.monotonic() - t0, 1)
    out["fast_parser_check"] = {"checked_against_rosbags": checked, "mismatched": mismatched}
    out["topics"] = {t: _compare(t, p, info.topics[t].count, node, margin_ns) for t, p in sorted(per.items())}
    return out


def _compare(topic: str, p: dict, metadata_count: int, node: SoakNode, margin_ns: int) -> dict:
    log = np.frombuffer(p["log"], dtype=np.int64)
    r = {
        "msgtype": p["msgtype"],
        "bag": p["n"],
        "metadata": int(metadata_count),
        "receive_time_decreases": int(np.sum(np.diff(log) < 0)) if log.size > 1 else 0,
        "nan_messages": p["nan"],
        "decode_errors": p["decode_errors"],
    }
    if topic in STAMPED:
        bag_st = np.frombuffer(p["stamp"], dtype=np.int64)
        ours = np.frombuffer(node.stamps[topic], dtype=np.int64)
        r["stamp_not_increasing"] = int(np.sum(np.diff(bag_st) <= 0)) if bag_st.size > 1 else 0
        r["compared_by"] = "header stamp"
        if bag_st.size and ours.size:
            lo = max(bag_st.min(), ours.min()) + margin_ns
            hi = min(bag_st.max(), ours.max()) - margin_ns
            b = np.unique(bag_st[(bag_st >= lo) & (bag_st <= hi)])
            o = np.unique(ours[(ours >= lo) & (ours <= hi)])
            r.update(
                window_s=round((hi - lo) * 1e-9, 1),
                bag_in_window=int(b.size),
                bench_in_window=int(o.size),
                missing_in_bag=int(np.setdiff1d(o, b, assume_unique=True).size),
                missing_in_bench=int(np.setdiff1d(b, o, assume_unique=True).size),
            )
    elif topic in node.recv:
        ours = np.frombuffer(node.recv[topic], dtype=np.int64)
        r["compared_by"] = "receive time (count)"
        if log.size and ours.size:
            lo = max(log.min(), ours.min()) + margin_ns
            hi = min(log.max(), ours.max()) - margin_ns
            nb = int(np.sum((log >= lo) & (log <= hi)))
            no = int(np.sum((ours >= lo) & (ours <= hi)))
            r.update(
                window_s=round((hi - lo) * 1e-9, 1), bag_in_window=nb, bench_in_window=no, count_difference=nb - no
            )
    return r


def recorder_exit_line(log: Path) -> dict:
    """The recorder's own final counts: 'recorder: closed <bag>: N written, D dropped, L lost (B ...)'."""
    try:
        text = log.read_text(errors="replace")
    except OSError:
        return {}
    m = None
    for m in re.finditer(  # noqa: B007 - the last match is read after the loop
        r"recorder: closed .*?: (\d+) written, (\d+) dropped, (\d+) lost \((\d+) published", text
    ):
        pass
    if m is None:
        return {}
    return {"written": int(m[1]), "dropped": int(m[2]), "lost": int(m[3]), "published_before_subscription": int(m[4])}


def bag_result(bag: Path, node: SoakNode, run_dir: Path, diag_end: dict, recorder_stop: dict) -> dict:
    """The results' ``bag`` section: the check, the recorder's counts, and the two verdicts."""
    if bag.exists():
        print(f"soak: checking the bag {bag} ...", flush=True)
        out = check_bag(bag, node, margin_ns=2_000_000_000)
    else:
        out = {"path": str(bag), "open_error": "no bag written"}
    out["recorder_exit"] = recorder_exit_line(run_dir / "logs" / "recorder.log")
    rdiag = diag_end.get(RECORDER, {})
    out["recorder_diagnostics_at_window_end"] = {k: rdiag.get(k) for k in ("written", "dropped", "lost")}
    topics = out.get("topics", {})
    # Two verdicts: a sound bag (closed, readable, consistent, in order, finite) and a
    # complete one (nothing the recorder counted as lost, nothing we got that it lacks).
    out["integrity_ok"] = bool(
        topics
        and recorder_stop.get("closed_cleanly")
        and all(
            r["bag"] == r["metadata"]
            and not r["nan_messages"]
            and not r["decode_errors"]
            and not r["receive_time_decreases"]
            and not r.get("stamp_not_increasing")
            for r in topics.values()
        )
        and not out.get("fast_parser_check", {}).get("mismatched")
    )
    rx = out["recorder_exit"]
    out["no_loss"] = bool(
        topics
        and rx
        and not rx.get("dropped")
        and not rx.get("lost")
        # Counts by receive time: two clocks' views of the window edges may differ by a message or two.
        and all(
            not r.get("missing_in_bag") and r.get("count_difference", 0) >= -COUNT_TOLERANCE for r in topics.values()
        )
    )
    out["count_tolerance"] = COUNT_TOLERANCE
    return out
