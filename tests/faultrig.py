"""Harness of the fault suite (tests/test_fault_suite.py, benchmarks/bench_faults.py).

Starts the whole lock-step graph (plant, can_sensors, tracker_bridge,
valve_output, pde_controller, planner, recorder) with ``flexarm launch`` as
separate processes over DDS, and a probe node in this process that records
every topic the suite judges (with its receive time on sim time and on the
wall clock), sends targets and sets plant faults with a real
``rcl_interfaces/srv/SetParameters`` call.

The graph is a small YAML file that extends ``sim_full_lockstep``: the
controller and the planner are made non-required so that killing one of them
(a fault under test) does not make the launcher stop the whole graph, and the
plant's CAN and tracker ports are free ports of this run.
"""

from __future__ import annotations

import array
import collections
import contextlib
import dataclasses
import math
import os
import re
import signal
import socket
import sys
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

import pytest
import yaml

from flexarm_bringup.ports import free_port

REPO_ROOT = Path(__file__).resolve().parent.parent
#: What both suites measured (docs/faults.md copies its tables from here).
RESULTS = REPO_ROOT / "benchmarks" / "results" / "faults.json"


def update_results(update) -> None:
    """Read the results file, let ``update(doc)`` change its part in place, write it back."""
    import json

    doc = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    update(doc)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n")


def results_writer(measured, update):
    """A module fixture (autouse) for a suite's part of RESULTS: after the module's tests, if
    ``measured`` holds anything, ``update(doc)`` writes it (update_results). Assign it to a name."""

    @pytest.fixture(scope="module", autouse=True)
    def _write_results():
        """Writes this module's part of benchmarks/results/faults.json after its tests."""
        yield
        if measured:
            update_results(update)

    return _write_results


def utc_now() -> str:
    """The ``updated`` stamp of a RESULTS part."""
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def stamp_s(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


@dataclasses.dataclass
class Diag:
    wall: float  # probe receive time, time.monotonic() [s]
    sim: float  # probe receive time, sim time [s]
    name: str
    level: int
    message: str
    values: dict
    stamp: float = math.nan  # header stamp of the DiagnosticArray (the node's clock: sim or wall)


@dataclasses.dataclass
class Reaction:
    fault: str
    t_inject_wall: float
    t_inject_sim: float
    t_react_wall: float = math.nan
    t_react_sim: float = math.nan
    what: str = ""
    t_tick: float = math.nan  # the plant's tick time the fault applies after (sim) [s]
    t_inject_realtime: float = dataclasses.field(default_factory=time.time)
    wall_s: float = math.nan  # reaction [wall s]
    sim_s: float = math.nan  # reaction [sim s], nan if the reacting node stamps wall time
    wall_how: str = ""

    def react(self, d: "Diag", what: str) -> None:
        """Reaction = this diagnostic. Wall: from the node's own stamp when it stamps wall time
        (same machine clock as the injection), else from the probe's receipt (an upper bound:
        includes the probe's delivery lag). Sim: node stamp - fault tick, for nodes on sim time."""
        self.what = what
        self.t_react_wall, self.t_react_sim = d.wall, d.sim
        if d.stamp > 1e8:  # wall-clock stamp (drivers and plant are not on sim time in lock-step)
            self.wall_s, self.wall_how = d.stamp - self.t_inject_realtime, "node stamp"
        else:
            self.wall_s, self.wall_how = d.wall - self.t_inject_wall, "probe receipt"
            base = self.t_tick if math.isfinite(self.t_tick) else self.t_inject_sim
            self.sim_s = d.stamp - base


FAULT_KEYS = (
    "encoder_dropout",
    "encoder_frozen",
    "load_cell_dropout",
    "load_cell_frozen",
    "tracker_beam_interrupt",
    "tracker_dropout",
    "valve_stuck",
)


class Probe:
    """An rclpy node on sim time, spun by a thread of its own; all data under one lock."""

    RECORDED = (
        "/joint_states",
        "/tip_deflection",
        "/tip_position",
        "/desired_trajectory",
        "/torque_command",
        "/valve_command",
        "/diagnostics",
        "/target_angle",
    )

    def __init__(self, domain_id: int, topics: tuple[str, ...] | None = None):
        """topics: subscribe only these (None: all below). A Python probe on every 1 kHz topic of a
        lock-step graph falls behind on a loaded machine: take only what a test judges."""
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PointStamped
        from rcl_interfaces.srv import SetParameters
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64
        from trajectory_msgs.msg import JointTrajectory

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(
            "fault_probe",
            context=self.context,
            parameter_overrides=[Parameter("use_sim_time", Parameter.Type.BOOL, True)],
        )
        self.lock = threading.Lock()
        # Deep histories: the probe must not lose what it later compares with the bag.
        best = QoSProfile(depth=10000, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST)
        rel = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        self.msgs: dict[str, list] = collections.defaultdict(list)  # topic -> [(sim, wall, msg)]
        self.diags: list[Diag] = []
        n = self.node
        for topic, typ, qos in (
            ("/joint_states", JointState, best),
            ("/tip_deflection", JointState, best),
            ("/tip_position", PointStamped, best),
            ("/torque_command", JointState, best),
            ("/valve_command", Float64, best),
            ("/desired_trajectory", JointTrajectory, rel),
            ("/control/estimate", JointState, best),
            ("/control/reference", JointTrajectory, best),
            ("/sim/ground_truth/joint_states", JointState, best),
            ("/sim/ground_truth/tip_deflection", JointState, best),
            ("/sim/ground_truth/actuator", JointState, best),
            ("/diagnostics", DiagnosticArray, rel),
            ("/target_angle", Float64, rel),
        ):
            if topics is None or topic in topics:
                n.create_subscription(typ, topic, self._make_cb(topic), qos)
        self.pub_target = n.create_publisher(Float64, "/target_angle", rel)
        self._Float64 = Float64
        self._SetParameters = SetParameters
        self._param_clients = {}
        self._last_fault_tick = None  # the plant's faults_changed_at of the last change we made
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(n)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name="probe-spin", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ spinning
    def _spin(self) -> None:
        while not self._stop.is_set() and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - context shut down under us at close
                if self._stop.is_set() or not self.context.ok():
                    return
                raise

    def _make_cb(self, topic: str):
        def cb(msg):
            sim = self.now()
            wall = time.monotonic()
            with self.lock:
                if topic == "/diagnostics":
                    for st in msg.status:
                        level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
                        self.diags.append(
                            Diag(
                                wall,
                                sim,
                                st.name,
                                level,
                                st.message,
                                {kv.key: kv.value for kv in st.values},
                                stamp_s(msg.header.stamp),
                            )
                        )
                self.msgs[topic].append((sim, wall, msg))

        return cb

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            if self.context.ok():
                self.context.try_shutdown()

    # ------------------------------------------------------------------ queries
    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def count(self, topic: str) -> int:
        with self.lock:
            return len(self.msgs[topic])

    def snapshot(self, topic: str, since: int = 0) -> list:
        with self.lock:
            return list(self.msgs[topic][since:])

    def diags_since(self, wall: float) -> list[Diag]:
        with self.lock:
            return [d for d in self.diags if d.wall >= wall]

    def theta(self) -> float:
        """Latest measured theta [rad] (nan before the first sample)."""
        with self.lock:
            js = self.msgs["/joint_states"]
            return js[-1][2].position[0] if js else math.nan

    def truth_theta(self) -> float:
        with self.lock:
            js = self.msgs["/sim/ground_truth/joint_states"]
            return js[-1][2].position[0] if js else math.nan

    def theta_d_end(self) -> float:
        """theta_d at the end of the newest plan (by its stamp, the plan's time base) [rad]."""
        with self.lock:
            tr = [m for _, _, m in self.msgs["/desired_trajectory"] if m.points]
        if not tr:
            return math.nan
        # Newest plan by its time base; within one plan (a chained target keeps the plan's
        # time base) the last received.
        return max(enumerate(tr), key=lambda im: (stamp_s(im[1].header.stamp), im[0]))[1].points[-1].positions[0]

    def holding_at(self, theta_T: float, tol: float = 1e-9) -> bool:
        """The planner's newest message is a hold (one knot) at theta_T [rad]: its plan is over."""
        with self.lock:
            tr = self.msgs["/desired_trajectory"]
            m = tr[-1][2] if tr else None
        return m is not None and len(m.points) == 1 and abs(m.points[0].positions[0] - theta_T) < tol

    def plan_ends_at(self, theta_T: float, since: int = 0, tol: float = 1e-6) -> float | None:
        """The time base [s] (header.stamp) of the earliest plan sent from index ``since`` on that
        ends at theta_T [rad]; None if there is none yet."""
        with self.lock:
            tr = self.msgs["/desired_trajectory"][since:]
            stamps = [
                stamp_s(m.header.stamp) for _, _, m in tr if m.points and abs(m.points[-1].positions[0] - theta_T) < tol
            ]
        return min(stamps) if stamps else None

    def settled_at(self, theta_T: float, tol: float, after: float) -> float | None:
        """The stamp [s] of the earliest /joint_states sample after ``after`` from which every sample
        received so far is within tol [rad] of theta_T; None if the latest is outside."""
        with self.lock:
            js = sorted((stamp_s(m.header.stamp), m.position[0]) for _, _, m in self.msgs["/joint_states"])
        t_in = None
        for t, th in reversed(js):
            if t <= after or abs(th - theta_T) >= tol:
                break
            t_in = t
        return t_in

    def wait(self, predicate, timeout: float, what: str, poll: float = 0.02):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            value = predicate()
            if value:
                return value
            time.sleep(poll)
        raise AssertionError(
            f"timed out after {timeout:.0f} s waiting for {what}; sim time "
            f"{self.now():.3f} s; last /diagnostics: {self.last_diag_messages()}"
        )

    def last_diag_messages(self) -> str:
        """Each node's latest /diagnostics message, short: what a failed wait says it saw."""
        last: dict[str, str] = {}
        for d in list(self.diags):
            last[d.name.rsplit(":", 1)[-1].strip()] = d.message[:90]
        return "; ".join(f"{k}: {v}" for k, v in last.items()) or "none"

    def wait_sim(self, dt: float, timeout: float, what: str) -> None:
        """More than dt [s] of sim time from now (lock-step: as fast as the plant steps)."""
        t = self.now()
        self.wait(lambda: self.now() - t > dt, timeout, what)

    def wait_armed(self, timeout: float = 180.0) -> Diag:
        """The controller's first 'armed' /diagnostics: it runs on the live sensor stream."""
        return self.wait(
            lambda: next((d for d in self.diags if controller_diag(d) and d.message.startswith("armed")), None),
            timeout,
            "the controller to arm on the live sensor stream",
        )

    def wait_planning(self, timeout: float = 120.0) -> None:
        """The planner publishes and has matched the probe's /target_angle: targets can be sent."""
        self.wait(
            lambda: self.count("/desired_trajectory") > 0 and self.pub_target.get_subscription_count() > 0,
            timeout,
            "the planner to publish",
        )

    def wait_diag(self, since_wall: float, match, timeout: float, what: str) -> Diag:
        def find():
            for d in self.diags_since(since_wall):
                if match(d):
                    return d
            return None

        return self.wait(find, timeout, what)

    # ------------------------------------------------------------------ actions
    def send_target(self, theta_T: float) -> None:
        self.pub_target.publish(self._Float64(data=float(theta_T)))

    def set_parameters(self, node_name: str, values: dict, timeout: float = 30.0):
        """SetParameters on /<node>/set_parameters; returns the list of SetParametersResult."""
        from rclpy.parameter import Parameter

        client = self._param_clients.get(node_name)
        if client is None:
            client = self.node.create_client(self._SetParameters, f"/{node_name}/set_parameters")
            self._param_clients[node_name] = client
        if not client.wait_for_service(timeout_sec=timeout):
            raise AssertionError(f"/{node_name}/set_parameters not available")
        req = self._SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        return list(self._call(client, req, timeout, f"/{node_name}/set_parameters").results)

    def get_parameters(self, node_name: str, names: list[str], timeout: float = 30.0) -> dict:
        """GetParameters on /<node>/get_parameters: name -> Python value."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        key = ("get", node_name)
        client = self._param_clients.get(key)
        if client is None:
            client = self.node.create_client(GetParameters, f"/{node_name}/get_parameters")
            self._param_clients[key] = client
        if not client.wait_for_service(timeout_sec=timeout):
            raise AssertionError(f"/{node_name}/get_parameters not available")
        res = self._call(client, GetParameters.Request(names=list(names)), timeout, f"/{node_name}/get_parameters")
        return {n: parameter_value_to_python(v) for n, v in zip(names, res.values)}

    @staticmethod
    def _call(client, request, timeout: float, service: str):
        """The response of ``service`` to request, within timeout [s]."""
        future = client.call_async(request)
        end = time.monotonic() + timeout
        while not future.done() and time.monotonic() < end:
            time.sleep(0.005)  # the probe's thread spins the response in
        if not future.done():
            raise AssertionError(f"{service}: no response within {timeout} s")
        return future.result()

    def inject(self, fault: str, values: dict) -> Reaction:
        """Set plant fault parameters now; the Reaction's clocks start here."""
        r = Reaction(fault, time.monotonic(), self.now())
        res = self.set_parameters("plant", values)
        assert all(x.successful for x in res), [x.reason for x in res]
        # The plant says at once (diagnostics) from which tick the change applies.
        prev = self._last_fault_tick
        d = self.wait_diag(
            r.t_inject_wall,
            lambda d: d.name.endswith("plant") and d.values.get("faults_changed_at", prev) != prev,
            30,
            "the plant to report the fault change",
        )
        r.t_tick = float(d.values["faults_changed_at"])
        self._last_fault_tick = d.values["faults_changed_at"]
        return r


class Graph:
    """The lock-step graph started by ``flexarm launch`` (one launcher process)."""

    NODES = ("plant", "can_sensors", "tracker_bridge", "valve_output", "pde_controller", "sac_planner", "recorder")

    def __init__(
        self,
        group,
        tmp: Path,
        domain_id: int,
        planner: str = "zvd",
        theta0_deg: float = 10.0,
        actuator: str = "torque",
        extra_sets: tuple[str, ...] = (),
        proxies: bool = False,
    ):
        self.tmp = Path(tmp)
        self.tmp.mkdir(parents=True, exist_ok=True)
        self.bag = self.tmp / "bag"
        can_port, trk_port = free_port(), free_port()
        # proxies: can_sensors and tracker_bridge reach the plant through men in the middle
        # (TokenProxy) that rewrite what they carry; valve_output through a pass-through one of
        # its own (so that a dropped CAN link, cut on both, drops it too).
        self.can_proxy = TokenProxy(can_port, b">") if proxies else None
        self.valve_proxy = TokenProxy(can_port, b">") if proxies else None
        self.trk_proxy = TokenProxy(trk_port, b"\n") if proxies else None
        sensors_port = self.can_proxy.port if proxies else can_port
        valve_port = self.valve_proxy.port if proxies else can_port
        bridge_port = self.trk_proxy.port if proxies else trk_port
        nodes = [
            {
                "name": "plant",
                "overrides": {
                    "can.port": can_port,
                    "tracker.port": trk_port,
                    "theta0": math.radians(theta0_deg),
                    "actuator": actuator,
                },
            },
            {"name": "can_sensors", "overrides": {"can.port": sensors_port}},
            {"name": "tracker_bridge", "overrides": {"tcp.port": bridge_port}},
            {"name": "valve_output", "overrides": {"can.port": valve_port, "mode": actuator}},
            # Killed on purpose by the suite: the launcher must not stop the graph for it.
            # The probe sends plans of its own (bad-input suite): a second allowed source.
            {
                "name": "pde_controller",
                "required": False,
                "overrides": {"sources.desired_trajectory": ["sac_planner", "fault_probe"]},
            },
            {"name": "sac_planner", "required": False},
        ]
        if actuator == "hydraulic":
            nodes[4]["parameters"] = [
                "flexarm_control/config/controller.yaml",
                "flexarm_control/config/controller_hydraulic.yaml",
                "flexarm_control/config/controller_lockstep.yaml",
            ]
            nodes[4]["overrides"].update({"actuation": "hydraulic", "estimator.sigma_bias": 3000.0})
        graph = {
            "description": "fault suite: sim_full_lockstep, free ports, controller/planner not required",
            "extends": "sim_full_lockstep",
            "nodes": nodes,
        }
        self.graph_file = self.tmp / "fault_graph.yaml"
        self.graph_file.write_text(yaml.safe_dump(graph, sort_keys=False))
        argv = [
            sys.executable,
            "-m",
            "flexarm_tools.cli",
            "launch",
            str(self.graph_file),
            "--domain",
            str(domain_id),
            "--log-dir",
            str(self.tmp / "logs"),
            "--set",
            f"recorder.output={self.bag}",
            "--set",
            f"sac_planner.planner={planner}",
            *[a for s in extra_sets for a in ("--set", s)],
        ]
        self.launcher = group.start(argv, name="launcher")
        self.pids: dict[str, int] = {}
        for name in self.NODES:
            m = self.launcher.wait_for_line(rf"started '{name}' pid (\d+)", timeout=120)
            self.pids[name] = int(m.group(1))

    def alive(self, name: str) -> bool:
        try:
            os.kill(self.pids[name], 0)
        except ProcessLookupError:
            return False
        # a zombie (not reaped yet) is dead too
        try:
            return Path(f"/proc/{self.pids[name]}/stat").read_text().split()[2] != "Z"
        except OSError:  # gone between the kill(0) and the read (ENOENT / ESRCH)
            return False

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        os.killpg(self.pids[name], sig)  # each node leads its own process group

    def stop(self) -> int | None:
        return self.launcher.stop(sigint_grace=30.0, sigterm_grace=10.0)

    def node_log(self, name: str) -> str:
        path = self.tmp / "logs" / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def close_proxies(self) -> None:
        for p in (self.can_proxy, self.valve_proxy, self.trk_proxy):
            if p is not None:
                p.close()


@contextlib.contextmanager
def running_graph(group, tmp: Path, domain_id: int, topics: tuple[str, ...], tail_lines: int = 40, **graph_kw):
    """The graph (``Graph(group, tmp, domain_id, **graph_kw)``) and a probe of ``topics``, entered once
    the controller has armed on the live sensor stream and the planner publishes: what every suite
    starts from. Yields (graph, probe, the controller's 'armed' diagnostic). On exit, or if they never
    get there: the probe closed, every process of the group stopped (and the graph's proxies), each
    process's last ``tail_lines`` lines printed: what a failed suite is read from."""
    graph = Graph(group, tmp, domain_id, **graph_kw)
    probe = Probe(domain_id, topics=topics)
    try:
        try:
            armed = probe.wait_armed()
        except AssertionError as exc:
            raise AssertionError(f"{exc}; launcher: {' | '.join(graph.launcher.tail(8).splitlines())}") from None
        probe.wait_planning()
        yield graph, probe, armed
    finally:
        try:
            probe.close()
        finally:
            group.stop_all()
            graph.close_proxies()
            for proc in group.procs:
                print(f"----- {proc.name} (exit {proc.returncode}) last output -----\n{proc.tail(tail_lines)}")


def shipped_tracker_pose():
    """The tracker's pose in base_link the graph runs with: the plant's truth (plant.yaml), equal to
    the bridge's calibration (driver.yaml). The tracker line carries the tip in that frame."""
    from flexarm_driver.extrinsics import TrackerPose

    files = {
        pkg: yaml.safe_load((REPO_ROOT / "ros2_ws/src" / pkg / "config" / f"{name}.yaml").read_text())["/**"][
            "ros__parameters"
        ]
        for pkg, name in (("flexarm_sim", "plant"), ("flexarm_driver", "driver"))
    }
    poses = {
        pkg: TrackerPose(tuple(p["tracker_to_base.translation"]), tuple(p["tracker_to_base.rpy"]))
        for pkg, p in files.items()
    }
    assert poses["flexarm_sim"] == poses["flexarm_driver"], f"tracker_to_base differs: {poses}"
    return poses["flexarm_sim"]


def controller_diag(d: Diag) -> bool:
    return d.name.endswith("pde_controller")


def finite_msg(msg) -> list[str]:
    """Names of the numeric fields of a ROS or rosbags message that are not finite."""
    bad = []

    def walk(obj, path):
        if isinstance(obj, float):
            if not math.isfinite(obj):
                bad.append(path)
        elif isinstance(obj, array.array):  # rclpy float64[] fields
            if obj.typecode in "fd" and not all(math.isfinite(v) for v in obj):
                bad.append(path)
        elif isinstance(obj, (list, tuple)):
            for i, v in enumerate(obj):
                walk(v, f"{path}[{i}]")
        elif hasattr(obj, "__slots__") or hasattr(obj, "__dataclass_fields__"):
            names = getattr(obj, "__dataclass_fields__", None) or [s.lstrip("_") for s in obj.__slots__]
            for f in names:
                if f in ("check_fields",):
                    continue
                try:
                    walk(getattr(obj, f), f"{path}.{f}")
                except AttributeError:
                    pass
        else:
            try:
                import numpy as np

                if isinstance(obj, np.ndarray) and obj.dtype.kind == "f" and not np.all(np.isfinite(obj)):
                    bad.append(path)
            except ImportError:
                pass

    walk(msg, "")
    return bad


# --------------------------------------------------------------------------- man in the middle (issue 12)


class TokenProxy:
    """A loopback TCP man-in-the-middle between a driver and the plant's wire server.

    The driver connects to ``port``; each connection gets its own upstream connection to
    ``upstream`` (retried while the plant starts). Client -> plant bytes pass unchanged.
    Plant -> client bytes are split into tokens (``sep``: b">" for socketcand, b"\\n" for
    tracker lines) and handed to ``self.mutate(token) -> list[bytes]`` (set at run time;
    None = pass through), then re-sent as one write per received chunk, so the socketcand
    handshake (one reply per write) keeps its boundaries. ``self.hold`` True: the plant's
    bytes are swallowed while the connection stays open (a half-open link). ``cut()`` drops
    the link (every connection closed, new ones refused) until ``restore()``.
    """

    def __init__(self, upstream_port: int, sep: bytes, host: str = "127.0.0.1"):
        self.upstream = (host, upstream_port)
        self.sep = sep
        self.mutate = None
        self.hold = False
        self.connections = 0
        self.lock = threading.Lock()
        self.host = host
        self.port = 0
        self._stop = threading.Event()
        self._socks: list = []
        self._listen()

    def _listen(self) -> None:
        srv = socket.socket()
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind((self.host, self.port))
        srv.listen(4)
        self.port = srv.getsockname()[1]
        self._srv = srv
        threading.Thread(target=self._accept, args=(srv,), name=f"proxy-{self.port}", daemon=True).start()

    def close(self) -> None:
        self._stop.set()
        for s in [self._srv, *self._socks]:
            _close_quietly(s)

    def cut(self) -> None:
        """Drop the link: refuse new connections and close every current one, both ends (the
        driver reads EOF, the plant's server loses its client)."""
        with self.lock:
            srv, socks, self._socks = self._srv, self._socks, []
        srv.close()
        for a, b in zip(socks[::2], socks[1::2]):
            self._close_pair(a, b)

    def restore(self) -> None:
        """The link is available again: listen on the same port."""
        self._listen()

    def _accept(self, srv) -> None:
        while not self._stop.is_set():
            try:
                client, _ = srv.accept()
            except OSError:
                return
            up = None
            end = time.monotonic() + 5.0
            while up is None and time.monotonic() < end and not self._stop.is_set():
                try:
                    up = socket.create_connection(self.upstream, timeout=1.0)
                except OSError:
                    time.sleep(0.1)
            if up is None:
                client.close()
                continue
            for s in (client, up):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                s.settimeout(None)
            with self.lock:
                if srv is not self._srv:  # cut meanwhile
                    self._close_pair(client, up)
                    return
                self._socks += [client, up]
                self.connections += 1
            threading.Thread(target=self._pump_up, args=(client, up), daemon=True).start()
            threading.Thread(target=self._pump_down, args=(up, client), daemon=True).start()

    @staticmethod
    def _close_pair(a, b) -> None:
        for s in (a, b):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            _close_quietly(s)

    def _pump_up(self, client, up) -> None:
        try:
            while True:
                data = client.recv(4096)
                if not data:
                    break
                up.sendall(data)
        except OSError:
            pass
        self._close_pair(client, up)

    def _pump_down(self, up, client) -> None:
        buf = b""
        try:
            while True:
                data = up.recv(65536)
                if not data:
                    break
                if self.hold:
                    continue
                if self.mutate is None and not buf:
                    client.sendall(data)  # pass-through: no parsing
                    continue
                buf += data
                *tokens, buf = buf.split(self.sep)
                out = []
                mutate = self.mutate
                for tok in tokens:
                    tok += self.sep
                    out += mutate(tok) if mutate is not None else [tok]
                if out:
                    client.sendall(b"".join(out))
        except OSError:
            pass
        self._close_pair(up, client)


def _close_quietly(sock) -> None:
    """Close a socket the other end (or a cut) may have closed already."""
    try:
        sock.close()
    except OSError:
        pass


_FRAME_RE = re.compile(rb"\s*< frame ([0-9A-Fa-f]+) ([0-9.]+) ([0-9A-Fa-f]*) >")


def parse_frame_token(tok: bytes):
    """(can_id, timestamp, data) of a socketcand ``< frame ... >`` token, else None."""
    m = _FRAME_RE.fullmatch(tok)
    if m is None:
        return None
    return int(m.group(1), 16), float(m.group(2)), bytes.fromhex(m.group(3).decode())


def frame_token(can_id: int, ts: float, data: bytes) -> bytes:
    return f"< frame {can_id:03X} {ts:.6f} {data.hex().upper()} >".encode()


class RogueNode:
    """An rclpy node of its own context (its own DDS participant), publishing from a plain thread.

    Nothing of it is waited on by an executor, so it can be torn down at any time (destroying a
    publisher under a spinning executor raises InvalidHandle in rclpy 7.1). ``publish_at(pub,
    make, hz)`` starts a stream; ``close()`` ends it and removes the node from the graph.
    """

    def __init__(self, domain_id: int, name: str):
        import rclpy

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self._stop = threading.Event()
        self._threads: list = []
        self.t_first_wall = None
        self.t_first_sim = math.nan

    def publish_at(self, pub, make, hz: float, sim_clock=None, expected=None) -> None:
        """Publish make() at hz once matched by ``expected()`` subscribers (the probe's long-lived
        view of the graph; default: any one); the first publish's wall (and sim, from sim_clock())
        time go to t_first_wall / t_first_sim: the reaction clock's start, discovery excluded."""

        def run():
            while not self._stop.is_set() and (
                pub.get_subscription_count() == 0
                or (expected is not None and pub.get_subscription_count() < expected())
            ):
                time.sleep(0.002)
            self.t_first_wall = time.monotonic()
            self.t_first_sim = sim_clock() if sim_clock is not None else math.nan
            period = 1.0 / hz
            nxt = time.monotonic()
            while not self._stop.is_set():
                try:
                    pub.publish(make())
                except Exception:  # noqa: BLE001 - context going down
                    return
                nxt += period
                time.sleep(max(nxt - time.monotonic(), 0.0))

        t = threading.Thread(target=run, daemon=True)
        t.start()
        self._threads.append(t)

    def stop_streams(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(2.0)
        self._threads = []
        self._stop = threading.Event()

    def close(self) -> None:
        self.stop_streams()
        try:
            self.node.destroy_node()
        finally:
            self.context.try_shutdown()
