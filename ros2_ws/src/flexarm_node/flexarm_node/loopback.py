"""DDS kept on this machine: the one home of the setting the launcher, the benchmarks and the
tests give a process (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the project's Fast DDS
profile ``config/fastdds_localhost.xml``: loopback transports only, its log to stderr)."""

from __future__ import annotations

import contextlib
import os
import socket
from collections.abc import Iterator, Mapping
from pathlib import Path

from .config_params import repo_root

DDS_KEYS = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_DOMAIN_ID")


def loopback_profile() -> Path | None:
    """The project's Fast DDS profile, or None outside a checkout."""
    root = repo_root()
    return root / "config" / "fastdds_localhost.xml" if root is not None else None


def loopback_env(base: Mapping[str, str] | None = None, domain_id: int | None = None) -> dict[str, str]:
    """``base`` (default: this process's environment) with DDS on loopback and, if given, the
    domain; for a child process."""
    env = dict(os.environ if base is None else base)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated in Jazzy; the range above replaces it
    profile = loopback_profile()
    if profile is not None:
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(profile)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    return env


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` now (the OS picks it; a race with another binder is possible
    but unlikely, and the plant then fails loudly at bind)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def confine_this_process(domain_id: int | None = None) -> None:
    """The same for this process, before its first rclpy context (DDS reads it at init)."""
    env = loopback_env(domain_id=domain_id)
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    os.environ.update({k: env[k] for k in DDS_KEYS if k in env})


@contextlib.contextmanager
def loopback_context(domain_id: int | None = None) -> Iterator:
    """An initialised rclpy Context on loopback DDS, in ``domain_id`` (default: ROS_DOMAIN_ID,
    else 0); shut down at the end."""
    import rclpy

    confine_this_process()
    domain = int(os.environ.get("ROS_DOMAIN_ID", "0")) if domain_id is None else int(domain_id)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        yield ctx
    finally:
        ctx.try_shutdown()
