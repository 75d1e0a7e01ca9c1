"""Training configuration files (ROS params format: ``/**:`` → ``ros__parameters:``)."""
from __future__ import annotations

import copy
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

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
