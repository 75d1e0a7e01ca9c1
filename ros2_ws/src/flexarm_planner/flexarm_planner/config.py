"""Training configuration files (ROS params format: ``/**:`` → ``ros__parameters:``)."""

from __future__ import annotations

import copy
import dataclasses
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from flexarm_node.config_params import (
    check_node_names,
    from_parameters,
    package_file,
    param,
    read_params_files,
    sources_param,
)

SECTIONS = ("sac", "env", "train")


def package_config_dir() -> Path:
    here = Path(__file__).resolve().parent
    for cand in (here.parent / "config", here / "config"):
        if cand.is_dir():
            return cand
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("flexarm_planner")) / "config"
    except Exception:
        return Path(str(resources.files("flexarm_planner"))) / "config"


def default_training_config() -> Path:
    return package_config_dir() / "sac_paper.yaml"


def load_ros_params(path: Path) -> dict[str, Any]:
    """The ``ros__parameters`` mapping of the ``/**`` (or only) node section."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"cannot read config {path}: {exc}") from None
    if not isinstance(data, dict) or not data:
        raise ValueError(f"{path}: expected a ROS params file ('/**:' -> 'ros__parameters:')")
    section = data.get("/**", next(iter(data.values())))
    if not isinstance(section, dict) or "ros__parameters" not in section:
        raise ValueError(f"{path}: missing 'ros__parameters' section")
    params = section["ros__parameters"]
    if not isinstance(params, dict):
        raise ValueError(f"{path}: 'ros__parameters' must be a mapping")
    return params


def load_training_config(path: Path | None = None) -> dict[str, dict[str, Any]]:
    params = load_ros_params(Path(path) if path else default_training_config())
    unknown = set(params) - set(SECTIONS)
    if unknown:
        raise ValueError(f"{path}: unknown section(s) {sorted(unknown)}; expected {SECTIONS}")
    return {k: copy.deepcopy(params.get(k, {}) or {}) for k in SECTIONS}


def dump_ros_params(cfg: dict, path: Path) -> None:
    Path(path).write_text(yaml.safe_dump({"/**": {"ros__parameters": cfg}}, sort_keys=False))


# --------------------------------------------------------------------------- the planner node

PACKAGE = "flexarm_planner"
#: profiles config/planner_<name>.yaml, layered after config/planner.yaml
PROFILES = ("lockstep",)
NODE_NAME = "sac_planner"


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """The planner node's settings; the defaults are the shipped values. The node's ROS
    parameters are derived from these fields (flexarm_node.config_params); YAML files
    hold only deviations (config/planner.yaml, profiles config/planner_<name>.yaml)."""

    planner: str = param(
        "sac",
        "planner: sac | cpt | zv | zvd (changed only while no move is running)",
        choices=("cpt", "zv", "zvd", "sac"),
    )
    policy_path: str = param("", "stem or .onnx/.json of the exported policy; '' = the shipped policy", read_only=True)
    backend: str = param(
        "auto",
        "policy runtime: auto (onnxruntime, else torch) | onnxruntime | torch",
        read_only=True,
        choices=("auto", "onnxruntime", "torch"),
    )
    params_file: str = param("", "arm parameters for shaper tuning; '' = the rig (flexarm_model)", read_only=True)
    shaper_mode: str = param(
        "clamped",
        "mode the ZV/ZVD shapers are tuned to: clamped | pinned",
        read_only=True,
        choices=("clamped", "pinned"),
    )
    rate_hz: float = param(
        10.0, "planner rate; the policy was trained at 10 Hz", "Hz", read_only=True, range=(1.0, 50.0)
    )
    n_points: int = param(10, "trajectory points per interval (plus the start point)", read_only=True, range=(1, 1000))
    tick_source: str = param(
        "timer",
        "timer: a rate_hz timer on the node's clock | sensor: tick on the /joint_states sample "
        "whose stamp reaches the next 1/rate_hz (lock-step: the plan is decided on the sample "
        "at its own instant, however late the process wakes)",
        read_only=True,
        choices=("timer", "sensor"),
    )
    stale_timeout_s: float = param(0.5, "an input older than this holds theta_d", "s", range=(0.01, 10.0))
    plan_lead_s: float = param(
        0.5,
        "cpt/zv/zvd: a plan starts this long after its first message, so that a message up to "
        "this late still joins it exactly (docs/CONTRACTS.md)",
        "s",
        read_only=True,
        range=(0.0, 10.0),
    )
    theta_dot_max_deg_s: float = param(
        5.0,
        "maximum desired joint speed (<= 5: the policy's training limit)",
        "deg/s",
        read_only=True,
        range=(0.1, 5.0),
    )

    # One allowed publisher per measured input (docs/rig.md): with a second one on the graph its
    # samples cannot be told from the sensors', so no move starts (planner_core.second_sources).
    sources_joint_states: list = sources_param("joint_states", "can_sensors")
    sources_tip_deflection: list = sources_param("tip_deflection", "tracker_bridge")
    sources_torque_command: list = sources_param("torque_command", "pde_controller")

    def validate(self) -> "PlannerConfig":
        """Cross-parameter checks (each value's own range is checked on the way in)."""
        for name in ("sources_joint_states", "sources_tip_deflection", "sources_torque_command"):
            check_node_names(name.replace("_", ".", 1), getattr(self, name))
        if self.planner == "sac" and abs(self.rate_hz - 10.0) > 1e-9:
            raise ValueError(f"planner 'sac' runs at the 10 Hz it was trained at, got rate_hz={self.rate_hz}")
        return self


def planner_profile_files(profile: str | Sequence[str] | None = None) -> list[Path]:
    names = [] if profile is None else [profile] if isinstance(profile, str) else list(profile)
    for n in names:
        if n not in PROFILES:
            raise ValueError(f"unknown planner profile {n!r}; known: {', '.join(PROFILES)}")
    return [package_file(PACKAGE, "config/planner.yaml")] + [
        package_file(PACKAGE, f"config/planner_{n}.yaml") for n in names
    ]


def planner_config(
    profile: str | Sequence[str] | None = None, overrides: Mapping[str, Any] | None = None
) -> PlannerConfig:
    """The effective, validated :class:`PlannerConfig` of a planner node started with
    ``profile`` (None | "lockstep" | several, layered in order) and ``overrides`` (flat
    parameter names); ValueError says why a configuration would be refused."""
    values = read_params_files(planner_profile_files(profile), NODE_NAME)
    values.update(overrides or {})
    return from_parameters(PlannerConfig(), values).validate()
