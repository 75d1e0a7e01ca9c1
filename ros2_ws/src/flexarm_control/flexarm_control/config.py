"""The controller's effective configuration, ROS-free: what a graph's controller node runs.

Defaults live in the dataclasses (:class:`~flexarm_control.core.ControllerConfig`
and its parts, :class:`ControllerNodeConfig` for the node-only settings); they
are the shipped values. The node's ROS parameters are derived from them
(``flexarm_node.config_params``). YAML files hold only deviations:

* ``config/controller.yaml`` — the file every graph passes (the rig's own
  deviations; none today);
* profiles ``config/controller_<name>.yaml``, layered after it in the order given:
  ``paper`` (the paper's printed gains, for its tables), ``hydraulic`` (the valve
  and force loop), ``lockstep`` (one cycle per sample on sim time, the demo's
  nominal-model observer), ``damped`` (the PDE law with partial cancellation: it
  damps the link).

A graph lists the same files (``flexarm_bringup/config/graphs/*.yaml``), so
``controller_config("lockstep")`` is what ``sim_full_lockstep``'s controller
runs (tests/test_config_graph.py checks it over the real parameter services).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

from flexarm_node.config_params import (
    executor_param,
    from_parameters,
    package_file,
    param,
    param_specs,
    read_params_files,
    sources_param,
    to_parameters,
)
from flexarm_node.realtime import RealtimeConfig

from .core import ControllerConfig

PACKAGE = "flexarm_control"
PROFILES = ("paper", "hydraulic", "lockstep", "damped", "realtime")


@dataclass(frozen=True)
class ControllerNodeConfig:
    """Settings of the ROS node only (no effect on the control law)."""

    loop_mode: str = param(
        "thread",
        "thread (perf_counter deadlines) | timer (rclpy) | sensor (one cycle per sample); see controller_node",
        read_only=True,
        choices=("thread", "timer", "sensor"),
    )
    arm_params_file: str = param("", "arm parameter YAML (flexarm_model format); empty: the rig", read_only=True)
    hardware_file: str = param(
        "",
        "hardware description YAML (flexarm_driver.hardware: the linkage the "
        "force loop divides by); empty: the shipped "
        "flexarm_driver/config/hardware.yaml",
        read_only=True,
    )
    trajectory_warn_timeout: float = param(
        0.5,
        "no /desired_trajectory for this long (ROS time) after one came -> WARN "
        "on /diagnostics (the reference is at rest at the last plan's end)",
        "s",
        range=(0.01, 3600.0),
    )
    aux_decimation: int = param(
        10, "publish /control/estimate and /control/reference every N cycles (CPU)", read_only=True, range=(1, 1000)
    )
    executor: str = executor_param()
    # The 1 kHz loop thread (loop_mode thread or sensor) only.
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    diagnostics_period: float = param(1.0, "period of /diagnostics", "s", read_only=True, range=(0.05, 60.0))
    # The real-time graphs' controller (profiles damped + realtime) held with 30 % of its cycles
    # not run (benchmarks/bench_loop_timing.py): 0.25 leaves a margin for late periods in bursts.
    loop_max_late_fraction: float = param(
        0.25,
        "safe state (not armed) while more than this fraction of the last 200 "
        "periods ran over 1.5 ms (thread and timer loops; timing.LoopHealth); 1 "
        "disables",
        name="loop.max_late_fraction",
        read_only=True,
        range=(0.001, 1.0),
    )
    timing_report: str = param("", "write loop timing statistics (JSON) to this path at shutdown", read_only=True)
    # Single-source inputs (issue 12): the node names allowed to publish each input.
    sources_joint_states: list = sources_param("joint_states", "can_sensors")
    sources_tip_deflection: list = sources_param("tip_deflection", "tracker_bridge")
    sources_desired_trajectory: list = sources_param("desired_trajectory", "sac_planner")
    sources_e_stop: list = sources_param("e_stop", "e_stop", "node names whose /e_stop false may release the e-stop")
    sources_relock_time: float = param(
        0.5,
        "a /joint_states stream that jumped is taken again after this long of self-consistent samples",
        "s",
        name="sources.relock_time",
        range=(0.0, 60.0),
    )
    sources_tip_max_lag: float = param(
        0.05,
        "a /tip_deflection stamp this far behind the newest /joint_states stamp "
        "is stale, this far ahead is refused (clock sanity)",
        "s",
        name="sources.tip_max_lag",
        range=(1e-4, 10.0),
    )


def node_name(law: str = "pde") -> str:
    return f"{law}_controller"


def _profiles(profile: str | Iterable[str] | None) -> list[str]:
    names = [] if profile is None else [profile] if isinstance(profile, str) else list(profile)
    for n in names:
        if n not in PROFILES:
            raise ValueError(f"unknown controller profile {n!r}; known: {', '.join(PROFILES)}")
    return names


def profile_files(profile: str | Iterable[str] | None = None) -> list[Path]:
    """The parameter files a node gets for ``profile``: controller.yaml, then each profile's."""
    return [package_file(PACKAGE, "config/controller.yaml")] + [
        package_file(PACKAGE, f"config/controller_{n}.yaml") for n in _profiles(profile)
    ]


def defaults(law: str = "pde") -> tuple[ControllerConfig, ControllerNodeConfig]:
    """The shipped defaults; ``law`` is what the executable presets (pde_controller / pid_controller)."""
    return ControllerConfig(law=law), ControllerNodeConfig()


def split_parameters(values: Mapping[str, Any], law: str = "pde") -> tuple[ControllerConfig, ControllerNodeConfig]:
    """(core config, node config) from flat parameter values over the defaults; ValueError says why.

    The node's start-up and run-time checks and :func:`controller_config` all go through here."""
    core0, node0 = defaults(law)
    core_names, node_names = param_specs(core0), param_specs(node0)
    core = from_parameters(core0, {k: v for k, v in values.items() if k not in node_names}, ignore=())
    node = from_parameters(node0, {k: v for k, v in values.items() if k not in core_names}, ignore=core_names)
    return core, node


def controller_parameters(
    profile: str | Iterable[str] | None = None, overrides: Mapping[str, Any] | None = None, *, law: str = "pde"
) -> dict[str, Any]:
    """The flat ROS parameter values the node ends up with (defaults, files, overrides)."""
    values = read_params_files(profile_files(profile), node_name(law))
    values.update(overrides or {})
    core, node = split_parameters(values, law)
    return {**to_parameters(core), **to_parameters(node)}


def controller_config(
    profile: str | Iterable[str] | None = None,
    overrides: Mapping[str, Any] | None = None,
    *,
    law: str = "pde",
    params=None,
) -> ControllerConfig:
    """The effective, validated :class:`ControllerConfig` of a controller node started with
    ``profile`` (None | "paper" | "hydraulic" | "lockstep" | several, layered in order) and
    ``overrides`` (flat parameter names, as ``-p name:=value``).

    ``params``: the arm parameters the gains are checked against (default: the node's
    ``arm_params_file``, i.e. the rig); a configuration the node would refuse raises ValueError.
    """
    values = read_params_files(profile_files(profile), node_name(law))
    values.update(overrides or {})
    core, node = split_parameters(values, law)
    if params is None:
        from flexarm_model.params import load_params

        params = load_params(node.arm_params_file or None)
    return core.validate(params)


def controller_node_config(
    profile: str | Iterable[str] | None = None, overrides: Mapping[str, Any] | None = None, *, law: str = "pde"
) -> ControllerNodeConfig:
    values = read_params_files(profile_files(profile), node_name(law))
    values.update(overrides or {})
    return split_parameters(values, law)[1]


__all__ = [
    "ControllerNodeConfig",
    "PROFILES",
    "controller_config",
    "controller_node_config",
    "controller_parameters",
    "defaults",
    "profile_files",
    "split_parameters",
]
