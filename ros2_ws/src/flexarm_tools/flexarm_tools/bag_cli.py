"""``flexarm record`` and ``flexarm replay``: command-line front ends of the recorder and replay nodes;
``python -m flexarm_tools.bag_cli info|recover BAG``: inspect a bag, or rewrite a crash-cut one.

    flexarm record [-o DIR] [--topics /a /b] [--storage mcap|sqlite3] [--compression auto|zstd|none]
                   [--duration S] [--ros-args ...]
    flexarm replay BAG [--rate R] [--loop] [--topics /a /b] [--start-offset S] [--clock] [--ros-args ...]
    python -m flexarm_tools.bag_cli info|recover BAG

Options become the nodes' ROS parameters (``flexarm_bag.recorder_node``,
``flexarm_bag.replay_node``; their docs say what each does); anything after
``--ros-args`` is passed on as is (remaps, ``-p name:=value``, ``use_sim_time``).
The recorder starts from ``config/recorder.yaml`` (the interface topics), and
writes ``runs/bags/flexarm_<UTC time>`` under the repository unless ``-o`` is
given. Both stop cleanly on Ctrl-C / SIGTERM (the bag is closed).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Sequence


def _split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    argv = list(argv)
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        return argv[:i], argv[i + 1 :]
    return argv, []


def _p(name: str, value) -> list[str]:
    from flexarm_bringup.graph import format_parameter_value

    return ["-p", f"{name}:={format_parameter_value(value)}"]


def _positive(text: str) -> float:
    v = float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def _non_negative(text: str) -> float:
    v = float(text)
    if not v >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return v


def _stop_after(seconds: float | None) -> None:
    """SIGINT to this process after ``seconds``: the node closes as on Ctrl-C."""
    if seconds is None:
        return
    t = threading.Timer(seconds, lambda: os.kill(os.getpid(), signal.SIGINT))
    t.daemon = True
    t.start()


def _node_parser(prog: str, description: str, node: str, example: str) -> argparse.ArgumentParser:
    """The parser of a verb that runs ``node``: its epilog says the ``--ros-args`` tail goes there."""
    epilog = f"Anything after --ros-args goes to the {node} node, e.g. --ros-args {example}."
    return argparse.ArgumentParser(prog=prog, description=description, epilog=epilog)


# --------------------------------------------------------------------------- record


def build_record_parser() -> argparse.ArgumentParser:
    ap = _node_parser(
        "flexarm record",
        "Record topics of the running graph to a rosbag2 (mcap, zstd "
        "chunks; readable by ros2 bag, rosbags, flexarm analyze). Stop with Ctrl-C.",
        "recorder",
        "-p flush_period:=0.2 -p use_sim_time:=true",
    )
    ap.add_argument(
        "-o",
        "--output",
        metavar="DIR",
        help="bag directory to create (default: runs/bags/flexarm_<UTC time> under the repository)",
    )
    ap.add_argument(
        "--topics",
        nargs="+",
        metavar="TOPIC",
        help="topics to record (default: the interface table, config/recorder.yaml)",
    )
    ap.add_argument("--storage", choices=("mcap", "sqlite3"), help="default mcap")
    ap.add_argument(
        "--compression",
        choices=("auto", "zstd", "none"),
        help="mcap chunk compression (default auto: zstd for mcap, none for sqlite3)",
    )
    ap.add_argument(
        "--params-file", metavar="YAML", help="recorder parameters (default flexarm_bag/config/recorder.yaml)"
    )
    ap.add_argument("--duration", type=_positive, metavar="S", help="stop after S seconds")
    return ap


def record_arguments(a, ros_args: Sequence[str] = ()) -> list[str]:
    """The rclpy argument list the recorder node runs with."""
    from flexarm_bringup import graph as g

    params_file = a.params_file
    if params_file is None:
        try:
            params_file = str(g.resolve_package_file("flexarm_bag/config/recorder.yaml"))
        except g.GraphError:
            params_file = None
    args = ["flexarm record", "--ros-args"]
    if params_file:
        args += ["--params-file", params_file]
    if a.output:
        args += _p("output", str(Path(a.output).resolve()))
    if a.topics:
        bad = [t for t in a.topics if not t.startswith("/")]
        if bad:
            raise SystemExit(f"flexarm record: topics must be absolute names (start with /): {bad}")
        args += _p("topics", list(a.topics))
    if a.storage:
        args += _p("storage", a.storage)
    if a.compression:
        args += _p("compression", a.compression)
    return args + list(ros_args)


def record_main(argv: Sequence[str] | None = None) -> int:
    own, ros_args = _split_ros_args(sys.argv[1:] if argv is None else argv)
    a = build_record_parser().parse_args(own)
    if a.output and Path(a.output).exists():
        print(f"flexarm record: {a.output} exists; give a new directory", file=sys.stderr)
        return 2
    args = record_arguments(a, ros_args)
    from flexarm_bag import recorder_node

    _stop_after(a.duration)
    return int(recorder_node.main(args=args) or 0)


# --------------------------------------------------------------------------- replay


def build_replay_parser() -> argparse.ArgumentParser:
    ap = _node_parser(
        "flexarm replay",
        "Publish a bag's messages with their recorded timing and QoS "
        "(like ros2 bag play; mcap or sqlite3, compressed or not, crash-cut too).",
        "replay",
        "-r /joint_states:=/replay/joint_states",
    )
    ap.add_argument("bag", help="bag directory")
    ap.add_argument("-r", "--rate", type=_positive, default=1.0, help="playback rate factor (default 1)")
    ap.add_argument("-l", "--loop", action="store_true", help="restart at the end")
    ap.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics (default: all)")
    ap.add_argument("--start-offset", type=_non_negative, default=0.0, metavar="S", help="start S seconds into the bag")
    ap.add_argument("--clock", action="store_true", help="publish /clock (bag time) for use_sim_time nodes")
    ap.add_argument(
        "--clock-period",
        type=_positive,
        default=0.01,
        metavar="S",
        help="bag-time seconds between /clock messages (default 0.01)",
    )
    ap.add_argument(
        "--wait-for-subscribers",
        type=int,
        default=0,
        metavar="N",
        help="before playing, wait until every topic has N subscribers (at most 10 s)",
    )
    return ap


def replay_arguments(a, ros_args: Sequence[str] = ()) -> list[str]:
    args = ["flexarm replay", "--ros-args"]
    args += _p("bag", str(Path(a.bag).resolve()))
    args += _p("rate", float(a.rate))
    args += _p("loop", bool(a.loop))
    if a.topics:
        args += _p("topics", list(a.topics))
    args += _p("start_offset", float(a.start_offset))
    args += _p("clock", bool(a.clock))
    args += _p("clock_period", float(a.clock_period))
    args += _p("wait_for_subscribers", int(a.wait_for_subscribers))
    return args + list(ros_args)


def replay_main(argv: Sequence[str] | None = None) -> int:
    own, ros_args = _split_ros_args(sys.argv[1:] if argv is None else argv)
    a = build_replay_parser().parse_args(own)
    if not Path(a.bag).is_dir():
        print(f"flexarm replay: {a.bag} is not a bag directory", file=sys.stderr)
        return 2
    from flexarm_bag import replay_node

    return int(replay_node.main(args=replay_arguments(a, ros_args)) or 0)


# --------------------------------------------------------------------------- info / recover


def _offered(profiles) -> str:
    if not profiles:
        return ""
    return (
        " (offered: " + "; ".join(f"{p.reliability.name.lower()}, {p.durability.name.lower()}" for p in profiles) + ")"
    )


def bag_main(argv: Sequence[str] | None = None) -> int:
    """``info``: what a bag holds (clean or crash-cut); ``recover``: rewrite a crash-cut bag as a
    clean one (the original kept as BAG.crashed)."""
    from flexarm_bag.bag_reader import BagError, bag_compression, bag_is_complete, bag_qos, iter_bag
    from flexarm_bag.bag_writer import recover_bag

    ap = argparse.ArgumentParser(
        prog="python -m flexarm_tools.bag_cli", description="inspect or recover a rosbag2 (clean or crash-cut)"
    )
    ap.add_argument("action", choices=("info", "recover"))
    ap.add_argument("bag")
    a = ap.parse_args(argv)
    try:
        if a.action == "recover":
            r = recover_bag(a.bag)
            print(f"recovered {r['messages']} messages into {a.bag} (original: {r['original']})")
            for t, n in sorted(r["topics"].items()):
                print(f"  {t}: {n}")
            return 0
        counts: dict[str, list] = {}
        for m in iter_bag(a.bag):
            c = counts.setdefault(m.topic, [m.msgtype, 0, m.timestamp, m.timestamp])
            c[1] += 1
            c[3] = m.timestamp
        state = "complete" if bag_is_complete(a.bag) else "no metadata.yaml (crash-cut?)"
        chunks = bag_compression(a.bag)
        comp = (
            ", chunks: " + ", ".join(f"{n} {c or 'uncompressed'}" for c, n in sorted(chunks.items())) if chunks else ""
        )
        print(f"{a.bag}: {state}, {sum(c[1] for c in counts.values())} messages{comp}")
        qos = bag_qos(a.bag)
        for t, (ty, n, t0, t1) in sorted(counts.items()):
            print(f"  {t} [{ty}]: {n} messages over {(t1 - t0) * 1e-9:.3f} s{_offered(qos.get(t))}")
        return 0
    except BagError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(bag_main())
