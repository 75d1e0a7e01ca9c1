"""The ``flexarm`` command: one entry to the project's tools.

    flexarm launch <graph> [--duration S] [--set node.param=value] [--domain N] [--list]
    flexarm demo                 raise and lower the simulated arm, analyse (falls back to what exists)
    flexarm train / evaluate     flexarm_planner.train / flexarm_experiments.evaluate
    flexarm record / replay      record a rosbag2 / play one (flexarm_tools.bag_cli)
    flexarm analyze / report     flexarm_tools.analyze / report
    flexarm reproduce            flexarm_experiments.reproduce
    flexarm topic | node | param | status | lifecycle  the graph tools of the ros2 CLI (flexarm_tools.rostools)
    flexarm view                 live Foxglove WebSocket server of the graph (flexarm_tools.view)

Also ``python -m flexarm_tools.cli ...`` or ``scripts/flexarm ...`` (which sources
the environment first). Subcommands other than ``launch`` and ``demo`` are
imported lazily, so a missing one gives a clear message and nothing else breaks.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from typing import Callable, Sequence

# subcommand -> (candidate "module:function" targets, first that exists wins, one-line help)
SUBCOMMANDS: dict[str, tuple[tuple[str, ...], str]] = {
    "launch": (("flexarm_tools.cli:launch_main",), "start, supervise and stop a node graph"),
    "demo": (("flexarm_tools.demo:main",), "run the demo (sim rig, raise and lower, analyse)"),
    "train": (("flexarm_planner.train:main",), "train the SAC planner"),
    "evaluate": (("flexarm_experiments.evaluate:main",), "evaluate planners/controllers in simulation"),
    "record": (("flexarm_tools.bag_cli:record_main",), "record topics to a rosbag2 (mcap, zstd chunks)"),
    "replay": (("flexarm_tools.bag_cli:replay_main",), "replay a rosbag2"),
    "analyze": (("flexarm_tools.analyze:main",), "metrics and plots from bags"),
    "report": (("flexarm_tools.report:main",), "compare analysed runs in one table"),
    "reproduce": (("flexarm_experiments.reproduce:main",), "reproduce the paper's results"),
    "topic": (("flexarm_tools.rostools:topic_main",), "list | info | echo | hz: topics of the running graph"),
    "node": (("flexarm_tools.rostools:node_main",), "list: nodes of the running graph"),
    "param": (("flexarm_tools.rostools:param_main",), "list | get | set | describe: parameters of a node"),
    "status": (("flexarm_tools.rostools:status_main",), "latest /diagnostics status of every node"),
    "lifecycle": (("flexarm_tools.rostools:lifecycle_main",), "nodes | get | set: managed nodes' states"),
    "view": (("flexarm_tools.view:main",), "live Foxglove WebSocket server of the graph's topics"),
}


# Subcommands whose function takes the argument list; the others parse sys.argv themselves.
ARGV_SUBCOMMANDS = {
    "launch",
    "demo",
    "record",
    "replay",
    "report",
    "topic",
    "node",
    "param",
    "status",
    "view",
    "lifecycle",
}


class SubcommandUnavailable(RuntimeError):
    pass


def _module_exists(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def resolve_subcommand(name: str) -> Callable:
    targets, _ = SUBCOMMANDS[name]
    for target in targets:
        module, _, func = target.partition(":")
        if not _module_exists(module):
            continue
        # Import errors inside an existing module are real bugs: let them show.
        mod = importlib.import_module(module)
        fn = getattr(mod, func, None)
        if fn is None:
            raise SubcommandUnavailable(f"'flexarm {name}': {module} has no function {func}()")
        return fn
    modules = " or ".join(t.partition(":")[0] for t in targets)
    raise SubcommandUnavailable(f"'flexarm {name}' is not available yet: module {modules} does not exist")


def _build_launch_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="flexarm launch",
        description="Start a flexarm node graph, supervise it and stop it cleanly (Ctrl-C, SIGTERM or --duration).",
    )
    ap.add_argument("graph", nargs="?", help="graph name (config/graphs/<graph>.yaml) or a path to one")
    ap.add_argument(
        "--list", action="store_true", help="list the graphs, or with a graph its nodes and resolved commands, and exit"
    )
    ap.add_argument("--duration", type=float, metavar="S", help="run S seconds, then stop cleanly")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NODE.PARAM=VALUE",
        help="parameter override for one node (value parsed as YAML); repeatable",
    )
    ap.add_argument(
        "--domain", type=int, metavar="N", help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else random in 100..200)"
    )
    ap.add_argument("--exclude", action="append", default=[], metavar="NODE", help="leave a node out")
    ap.add_argument("--log-dir", metavar="DIR", help="also write each node's output to DIR/<node>.log")
    ap.add_argument(
        "--log-lines",
        type=int,
        default=50,
        metavar="N",
        help="last lines of each node kept for crash reports (default 50)",
    )
    ap.add_argument(
        "--sigint-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="seconds between SIGINT and SIGTERM when stopping (default 10)",
    )
    ap.add_argument(
        "--sigterm-timeout",
        type=float,
        default=5.0,
        metavar="S",
        help="seconds between SIGTERM and SIGKILL (default 5)",
    )
    return ap


def launch_main(argv: Sequence[str] | None = None) -> int:
    import dataclasses
    import os

    from flexarm_bringup import graph as g
    from flexarm_bringup.launcher import GraphLauncher, graph_environment, pick_domain_id

    args = _build_launch_parser().parse_args(argv)
    try:
        if args.graph is None:
            graphs = g.available_graphs()
            if not graphs:
                print("no graphs found", file=sys.stderr)
                return 2
            for name, path in sorted(graphs.items()):
                try:
                    desc = g.load_graph(str(path)).description
                except g.GraphError as exc:
                    desc = f"(invalid: {exc})"
                print(f"{name:<14} {desc}")
            return 0
        graph = g.load_graph(args.graph)
        for name in args.exclude:
            graph.node(name)  # raises on unknown names
        if args.exclude:
            graph = dataclasses.replace(graph, nodes=tuple(n for n in graph.nodes if n.name not in args.exclude))
        if args.duration is not None and not (args.duration > 0):
            raise g.GraphError(f"--duration must be > 0, got {args.duration}")
        if args.log_lines < 1:
            raise g.GraphError("--log-lines must be >= 1")
        from flexarm_bringup import param_types

        # Numbers as the declared type (rcl reads -p rate_hz:=1000 as an INTEGER), then
        # one actuator for plant, valve driver and controller.
        sets = param_types.convert_sets(graph, g.parse_set(args.set, graph))
        problem = param_types.actuation_problems(graph, sets)
        if problem:
            raise g.GraphError(problem)
        domain = pick_domain_id(args.domain, os.environ)
        env = graph_environment(domain)
        commands = g.resolve_graph(graph, env, sets)
    except (g.GraphError, ValueError) as exc:
        print(f"flexarm launch: {exc}", file=sys.stderr)
        return 2
    if args.list:
        print(f"graph {graph.name}: {graph.description}  ({graph.source})")
        for c in commands:
            flags = ("required" if c.spec.required else "optional") + (
                f", delay {c.spec.delay_s:g} s" if c.spec.delay_s else ""
            )
            print(f"  {c.spec.name} [{flags}] ({c.how}):\n    {' '.join(c.argv)}")
        return 0
    launcher = GraphLauncher(
        graph,
        commands,
        env,
        log_lines=args.log_lines,
        sigint_timeout=args.sigint_timeout,
        sigterm_timeout=args.sigterm_timeout,
        log_dir=args.log_dir,
    )
    return launcher.run(duration=args.duration)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(__doc__.strip())
        print("\nsubcommands:")
        for name, (_, text) in SUBCOMMANDS.items():
            print(f"  {name:<10} {text}")
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        print(f"flexarm: unknown subcommand '{name}' (one of: {', '.join(SUBCOMMANDS)})", file=sys.stderr)
        return 2
    try:
        fn = resolve_subcommand(name)
    except SubcommandUnavailable as exc:
        print(f"flexarm: {exc}", file=sys.stderr)
        return 2
    if name in ARGV_SUBCOMMANDS:
        try:
            return int(fn(rest) or 0)
        except KeyboardInterrupt:
            return 130
    # Others parse sys.argv themselves (argparse mains and ROS mains alike).
    saved = sys.argv
    sys.argv = [f"flexarm {name}", *rest]
    try:
        result = fn()
    except KeyboardInterrupt:
        return 130
    finally:
        sys.argv = saved
    return int(result or 0) if not isinstance(result, bool) else int(not result)


if __name__ == "__main__":
    sys.exit(main())
