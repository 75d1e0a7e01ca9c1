"""``flexarm view``: a live Foxglove WebSocket server of the running graph.

    flexarm view [--host 127.0.0.1] [--port 8765] [--topics /a /b] [--exclude REGEX] [--max-rate HZ]

Every topic of the graph (found with ``get_topic_names_and_types``, re-checked
every second) is advertised as a Foxglove channel with its ``ros2msg`` schema
(the message definition rosbag2 writes into MCAP, from the rosbags type
store) and ``cdr`` encoding; messages go out as the raw CDR bytes received
(no decode). A topic is subscribed on DDS only while a Foxglove client
subscribes to its channel (checked 5 times a second), so an idle viewer costs
the graph nothing.

Two derived channels, computed from ``/tip_deflection`` and the latest
``/joint_states`` θ with the rig's beam model (``flexarm_model``; ``--params``
for another arm), at most ``--derived-rate`` (100) Hz:

- ``/flexarm/dynamic_tip_deflection`` (JSON: ``theta`` [rad], ``tip_deflection``
  ω(L) [m], ``static`` ω_s(θ) [m], ``dynamic`` ω(L) − ω_s(θ) [m]);
- ``/flexarm/arm`` (foxglove.SceneUpdate in ``base_link``, at most 30 Hz; REP-103:
  x forward, y left, z up, the arm moving in the x–z plane): the link drawn as
  y(x) = xθ + ω(x) with ω(x) = ω(L)·(3s² − s³)/2, s = x/L (the shape of a
  clamped beam under a tip load: a drawing, not the modal state), the undeformed
  link, and the tracker's tip point from ``/tip_position`` (already in base_link).

The layout ``config/foxglove/flexarm.json`` (θ, θ_d, raw and dynamic tip
deflection, torque, the tip's path, the arm in 3D, diagnostics) uses them.

Open Foxglove (desktop or web), "Open connection" → Foxglove WebSocket →
``ws://127.0.0.1:8765``, then import the layout. The server listens on
loopback only unless ``--host`` says otherwise (it serves the graph's data
unauthenticated: keep it on loopback or behind an SSH tunnel).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import threading
import time
from pathlib import Path
from typing import Sequence

from flexarm_node import topics as T

DERIVED_TOPIC = "/flexarm/dynamic_tip_deflection"
ARM_TOPIC = "/flexarm/arm"
ARM_PERIOD_NS = 1_000_000_000 // 30
DERIVED_SCHEMA = {
    "type": "object",
    "title": "flexarm.DynamicTipDeflection",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "theta": {"type": "number", "description": "joint angle from /joint_states [rad]"},
        "tip_deflection": {"type": "number", "description": "ω(L) from /tip_deflection [m]"},
        "static": {"type": "number", "description": "static sag ω_s(θ) of the beam model [m]"},
        "dynamic": {"type": "number", "description": "ω(L) − ω_s(θ) [m]"},
    },
}
LOOPBACK = ("127.0.0.1", "localhost", "::1")


def layout_path() -> Path:
    """The Foxglove layout shipped with the package (share, else the sources)."""
    from flexarm_bringup import graph as g

    share = g.package_share(g.PACKAGE)
    for base in ([share] if share else []) + [Path(__file__).resolve().parent.parent]:
        p = base / "config" / "foxglove" / "flexarm.json"
        if p.is_file():
            return p
    return Path(__file__).resolve().parent.parent / "config" / "foxglove" / "flexarm.json"


def ros2msg_schema(msgtype: str) -> bytes:
    """The ``ros2msg`` definition of a type (main text, then ``MSG:`` blocks), as in MCAP."""
    from flexarm_bag.bag_reader import typestore

    text, _ = typestore().generate_msgdef(msgtype, ros_version=2)
    return text.encode()


class StaticSag:
    """ω_s(θ) of the beam model, tabulated once (flexarm_model.metrics.static_deflection_interpolant)."""

    def __init__(self, params_file: str | None = None):
        from flexarm_model import ArmModel, load_params
        from flexarm_model.metrics import static_deflection_interpolant

        params = load_params(params_file)
        self.length = float(params.L)
        model = ArmModel(params, n_modes=4, dt=1e-3)
        self.f = static_deflection_interpolant(model.static_tip_deflection)

    def __call__(self, theta: float) -> float:
        return float(self.f(theta))


def arm_points(theta: float, tip_deflection: float, length: float, n: int = 21) -> list[tuple[float, float]]:
    """(along, up) in the plane of motion, i.e. base_link (x, z), of the link drawn with the
    clamped-beam tip-load shape (see module doc)."""
    import math

    c, s_ = math.cos(theta), math.sin(theta)
    out = []
    for k in range(n):
        x = length * k / (n - 1)
        s = x / length
        w = tip_deflection * (3 * s * s - s**3) / 2
        out.append((x * c - w * s_, x * s_ + w * c))
    return out


def arm_geometry(theta: float, tip_deflection: float, length: float):
    """(deflected link, undeformed link) as (x, y, z) points in base_link: the plane of
    motion is its x-z (y = 0, z up; REP-103)."""
    import math

    link = [(u, 0.0, v) for u, v in arm_points(theta, tip_deflection, length)]
    rigid = [(0.0, 0.0, 0.0), (length * math.cos(theta), 0.0, length * math.sin(theta))]
    return link, rigid


def arm_scene(theta: float, tip_deflection: float, length: float, tip_xyz=None, stamp_ns: int = 0):
    """The foxglove SceneUpdate of the arm in base_link (see module doc); ``tip_xyz``: the
    tracker's tip from /tip_position (x, y, z) in base_link, drawn where it was measured."""
    from foxglove.messages import (
        Color,
        LinePrimitive,
        Point3,
        Pose,
        Quaternion,
        SceneEntity,
        SceneUpdate,
        SpherePrimitive,
        Timestamp,
        Vector3,
    )

    ts = Timestamp(sec=stamp_ns // 1_000_000_000, nsec=stamp_ns % 1_000_000_000)
    link, rigid = arm_geometry(theta, tip_deflection, length)
    lines = [
        LinePrimitive(
            points=[Point3(x=x, y=y, z=z) for x, y, z in link], thickness=0.04, color=Color(r=0.1, g=0.4, b=0.9, a=1.0)
        ),
        LinePrimitive(
            points=[Point3(x=x, y=y, z=z) for x, y, z in rigid], thickness=0.01, color=Color(r=0.5, g=0.5, b=0.5, a=0.6)
        ),
    ]
    spheres = []
    if tip_xyz is not None:
        spheres.append(
            SpherePrimitive(
                pose=Pose(
                    position=Vector3(x=tip_xyz[0], y=tip_xyz[1], z=tip_xyz[2]),
                    orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
                ),
                size=Vector3(x=0.08, y=0.08, z=0.08),
                color=Color(r=0.9, g=0.2, b=0.1, a=1.0),
            )
        )
    return SceneUpdate(
        entities=[SceneEntity(timestamp=ts, frame_id="base_link", id="arm", lines=lines, spheres=spheres)]
    )


class FoxgloveBridge:
    """Graph topics -> Foxglove channels; DDS subscriptions follow the clients' subscriptions."""

    def __init__(
        self,
        node,
        server_context=None,
        topics: Sequence[str] | None = None,
        exclude: str | None = None,
        max_rate: float = 0.0,
        derived_rate: float = 100.0,
        params_file: str | None = None,
        log=print,
    ):
        self.node = node
        self.context = server_context
        self.only = set(topics) if topics else None
        self.exclude = re.compile(exclude) if exclude else None
        self.min_period_ns = int(1e9 / max_rate) if max_rate > 0 else 0
        self.derived_period_ns = int(1e9 / derived_rate) if derived_rate > 0 else 0
        self.params_file = params_file
        self.log = log
        self.channels: dict[str, object] = {}  # topic -> foxglove Channel
        self.types: dict[str, str] = {}
        self.subs: dict[str, object] = {}  # topic -> rclpy Subscription
        self.last_ns: dict[str, int] = {}
        self.sent: dict[str, int] = {}
        self.skipped: dict[str, str] = {}  # topic -> why it is not advertised
        self.derived = None
        self.arm = None
        self._sag = None
        self._theta_raw = None
        self._tip_pos_raw = None
        self._last_derived_ns = 0
        self._last_arm_ns = 0
        self._lock = threading.Lock()

    # -- channels -----------------------------------------------------------------
    def wanted(self, topic: str) -> bool:
        if topic in (DERIVED_TOPIC, ARM_TOPIC):
            return False
        if self.only is not None:
            return topic in self.only
        if self.exclude is not None and self.exclude.search(topic):
            return False
        return True

    def _channel(self, topic: str, schema, encoding: str):
        from foxglove import Channel

        kw = {"context": self.context} if self.context is not None else {}
        return Channel(topic, schema=schema, message_encoding=encoding, **kw)

    def scan(self) -> list[str]:
        """Advertise topics that appeared; returns the new ones."""
        from foxglove import Schema

        new = []
        for topic, types in self.node.get_topic_names_and_types():
            if topic in self.channels or topic in self.skipped or not self.wanted(topic):
                continue
            msgtype = types[0]
            try:
                schema = Schema(name=msgtype, encoding="ros2msg", data=ros2msg_schema(msgtype))
            except Exception as exc:  # a type the type store does not know
                self.skipped[topic] = f"{msgtype}: no message definition ({exc})"
                self.log(f"view: not serving {topic}: {self.skipped[topic]}")
                continue
            self.channels[topic] = self._channel(topic, schema, "cdr")
            self.types[topic] = msgtype
            new.append(topic)
        if self.derived is None and self.only is None:
            from foxglove.channels import SceneUpdateChannel

            self.derived = self._channel(DERIVED_TOPIC, DERIVED_SCHEMA, "json")
            kw = {"context": self.context} if self.context is not None else {}
            self.arm = SceneUpdateChannel(ARM_TOPIC, **kw)
        return new

    def _derived_wanted(self) -> bool:
        return bool(
            (self.derived is not None and self.derived.has_sinks()) or (self.arm is not None and self.arm.has_sinks())
        )

    # -- subscriptions ----------------------------------------------------------------
    def _needed_topics(self) -> set[str]:
        need = {t for t, ch in self.channels.items() if ch.has_sinks()}
        if self._derived_wanted():
            need |= {t for t in (T.JOINT_STATES.name, T.TIP_DEFLECTION.name) if t in self.channels}
        if self.arm is not None and self.arm.has_sinks() and T.TIP_POSITION.name in self.channels:
            need.add(T.TIP_POSITION.name)
        return need

    def update_subscriptions(self) -> None:
        from flexarm_tools.introspection import get_message
        from flexarm_tools.rostools import subscriber_qos

        need = self._needed_topics()
        for topic in sorted(need - set(self.subs)):
            try:
                cls = get_message(self.types[topic])
            except Exception as exc:
                self.skipped[topic] = str(exc)
                continue
            qos = subscriber_qos(self.node, topic, depth=100)
            self.subs[topic] = self.node.create_subscription(
                cls, topic, lambda data, topic=topic: self.on_message(topic, data), qos, raw=True
            )
        for topic in sorted(set(self.subs) - need):
            self.node.destroy_subscription(self.subs.pop(topic))

    def on_message(self, topic: str, data: bytes) -> None:
        now = time.time_ns()
        if topic == T.JOINT_STATES.name:
            self._theta_raw = data
        elif topic == T.TIP_POSITION.name:
            self._tip_pos_raw = data
        elif topic == T.TIP_DEFLECTION.name and self._derived_wanted():
            self._derive(data, now)
        ch = self.channels.get(topic)
        if ch is None or not ch.has_sinks():
            return
        if self.min_period_ns and now - self.last_ns.get(topic, 0) < self.min_period_ns:
            return
        self.last_ns[topic] = now
        ch.log(bytes(data), log_time=now)
        self.sent[topic] = self.sent.get(topic, 0) + 1

    def _derive(self, tip_raw: bytes, now: int) -> None:
        if self._theta_raw is None or now - self._last_derived_ns < self.derived_period_ns:
            return
        self._last_derived_ns = now
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import JointState

        js = deserialize_message(self._theta_raw, JointState)
        tip = deserialize_message(tip_raw, JointState)
        if not js.position or not tip.position:
            return
        if self._sag is None:
            self._sag = StaticSag(self.params_file)
        theta, w = float(js.position[0]), float(tip.position[0])
        if self.derived is not None and self.derived.has_sinks():
            s = self._sag(theta)
            self.derived.log(
                {
                    "timestamp": {"sec": tip.header.stamp.sec, "nsec": tip.header.stamp.nanosec},
                    "theta": theta,
                    "tip_deflection": w,
                    "static": s,
                    "dynamic": w - s,
                },
                log_time=now,
            )
            self.sent[DERIVED_TOPIC] = self.sent.get(DERIVED_TOPIC, 0) + 1
        if self.arm is not None and self.arm.has_sinks() and now - self._last_arm_ns >= ARM_PERIOD_NS:
            self._last_arm_ns = now
            tip_xyz = None
            if self._tip_pos_raw is not None:
                from geometry_msgs.msg import PointStamped

                p = deserialize_message(self._tip_pos_raw, PointStamped).point
                tip_xyz = (p.x, p.y, p.z)
            self.arm.log(arm_scene(theta, w, self._sag.length, tip_xyz, now), log_time=now)
            self.sent[ARM_TOPIC] = self.sent.get(ARM_TOPIC, 0) + 1


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="flexarm view",
        description=__doc__.split("\n\n")[0].split(": ", 1)[-1],
        epilog=f"Foxglove: open connection -> Foxglove WebSocket -> ws://HOST:PORT; layout: {layout_path()}",
    )
    ap.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    ap.add_argument("--port", type=int, default=8765, help="TCP port (default 8765; 0 = any free one)")
    ap.add_argument("--topics", nargs="+", metavar="TOPIC", help="serve only these topics (default: all)")
    ap.add_argument("--exclude", metavar="REGEX", help="do not serve topics matching REGEX")
    ap.add_argument(
        "--max-rate",
        type=float,
        default=0.0,
        metavar="HZ",
        help="at most HZ messages per second per topic (default 0: all)",
    )
    ap.add_argument(
        "--derived-rate", type=float, default=100.0, metavar="HZ", help=f"rate of {DERIVED_TOPIC} (default 100 Hz)"
    )
    ap.add_argument("--params", metavar="YAML", help="arm parameters for the static sag (default: the rig)")
    ap.add_argument("--duration", type=float, metavar="S", help="serve S seconds, then stop (default: until Ctrl-C)")
    ap.add_argument(
        "--scan-period",
        type=float,
        default=1.0,
        metavar="S",
        help="seconds between graph checks for new topics (default 1)",
    )
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    if not 0 <= a.port <= 65535:
        print("flexarm view: --port must be in 0..65535", file=sys.stderr)
        return 2
    import foxglove

    from flexarm_tools.rostools import ToolNode

    if a.host not in LOOPBACK:
        print(
            f"flexarm view: listening on {a.host}: other hosts can connect and read every topic (no authentication)",
            file=sys.stderr,
        )
    try:
        server = foxglove.start_server(name="flexarm", host=a.host, port=a.port)
    except Exception as exc:
        print(f"flexarm view: cannot listen on {a.host}:{a.port}: {exc}", file=sys.stderr)
        return 1
    t = ToolNode("flexarm_view")
    bridge = FoxgloveBridge(
        t.node,
        topics=a.topics,
        exclude=a.exclude,
        max_rate=a.max_rate,
        derived_rate=a.derived_rate,
        params_file=a.params,
    )
    print(f"flexarm view: serving ws://{a.host}:{server.port} (Foxglove WebSocket); layout {layout_path()}", flush=True)
    start = time.monotonic()
    from rclpy.executors import ExternalShutdownException

    def _stop_on_sigterm(signum, frame):  # a launcher's or a test's stop: the same clean exit as Ctrl-C
        raise KeyboardInterrupt

    import signal

    signal.signal(signal.SIGTERM, _stop_on_sigterm)
    next_scan = next_subs = 0.0
    try:
        while a.duration is None or time.monotonic() - start < a.duration:
            now = time.monotonic()
            if now >= next_scan:
                for topic in bridge.scan():
                    print(f"view: channel {topic} [{bridge.types[topic]}]", flush=True)
                next_scan = now + a.scan_period
            if now >= next_subs:
                bridge.update_subscriptions()
                next_subs = now + 0.2
            t.executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # Whatever ended the loop (Ctrl-C, or rclpy's own SIGINT handling shutting the context
        # down under spin_once), say what was sent.
        try:
            server.stop()
            t.close()
        finally:
            sent = ", ".join(f"{k} {v}" for k, v in sorted(bridge.sent.items())) or "none"
            print(f"flexarm view: stopped; messages sent: {sent}", flush=True)
    return 0


def write_layout(path: Path | None = None) -> Path:
    """Write the shipped layout (``python -m flexarm_tools.view --write-layout``)."""
    path = path or layout_path()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(build_layout(), indent=2, ensure_ascii=False) + "\n")
    return path


def build_layout() -> dict:
    """The Foxglove layout of the rig (θ, θ_d, raw and dynamic tip deflection, torque, tip path,
    diagnostics), built with foxglove.layouts."""
    import foxglove.layouts as fl

    def plot(title, series, **kw):
        return fl.PlotPanel(
            title=title,
            config=fl.PlotConfig(
                paths=[fl.PlotSeries(value=v, label=lab) for v, lab in series],
                show_legend=True,
                legend_display="top",
                **kw,
            ),
        )

    theta = plot(
        "joint angle [rad]",
        [
            ("/joint_states.position[0]", "θ (encoder)"),
            ("/control/reference.points[0].positions[0]", "θ_d (controller reference)"),
            ("/target_angle.data", "θ_T (target)"),
        ],
    )
    tip = plot(
        "tip deflection [m]",
        [
            (f"{DERIVED_TOPIC}.dynamic", "ω_dyn = ω(L) − ω_s(θ)"),
            ("/tip_deflection.position[0]", "ω(L) (tracker, raw)"),
        ],
    )
    torque = plot(
        "torque [N·m]",
        [
            ("/torque_command.effort[0]", "τ command"),
            ("/joint_states.effort[0]", "r·F measured"),
        ],
    )
    path = fl.PlotPanel(
        title="tip path in base_link [m] (the arm's reach)",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(
                    value="/tip_position.point.z", x_value_path="/tip_position.point.x", label="tip (tracker)"
                )
            ],
            x_axis_val="custom",
            show_legend=False,
        ),
    )
    arm = fl.ThreeDeePanel(
        title="the arm in base_link (x along the link at θ = 0, z up)",
        config=fl.ThreeDeeConfig(
            follow_tf="base_link", topics={ARM_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(visible=True)}
        ),
    )
    diag = fl.DiagnosticsSummaryPanel(
        config=fl.DiagnosticsSummaryConfig(topic_to_render=T.DIAGNOSTICS.name, sort_by_level=True)
    )
    layout = fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(
                    proportion=2,
                    content=fl.SplitContainer(
                        direction="column",
                        items=[fl.SplitItem(content=theta), fl.SplitItem(content=tip), fl.SplitItem(content=torque)],
                    ),
                ),
                fl.SplitItem(
                    proportion=1,
                    content=fl.SplitContainer(
                        direction="column",
                        items=[fl.SplitItem(content=arm), fl.SplitItem(content=path), fl.SplitItem(content=diag)],
                    ),
                ),
            ],
        )
    )
    return json.loads(layout.to_json())


if __name__ == "__main__":
    if sys.argv[1:2] == ["--write-layout"]:
        print(write_layout())
        sys.exit(0)
    sys.exit(main())
