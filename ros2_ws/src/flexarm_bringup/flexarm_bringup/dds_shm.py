"""Remove Fast DDS shared-memory files that no live process uses.

rmw_fastrtps (Jazzy) adds Fast DDS's shared-memory transport whenever
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, whatever the XML profile says. Its
port segments (``/dev/shm/fastrtps_port<N>``) are shared by number between all
participants on the host, and a process killed while it was creating one leaves
a file that never finishes initialising: the next participant that opens that
port number spins in ``boost::interprocess`` forever, inside
``rclpy.create_node``, where no Python signal reaches it (eProsima/Fast-DDS
#1144, #2051). A rig whose nodes get killed (the fault suite kills them on
purpose) has to clear such files before it starts nodes again.

A file is stale when no process on this host has it open or mapped: a
participant holds its port segment mapped and its ``_el``/``_sl`` lock files
open for as long as it lives, and a creator holds the new file open from its
first instant, so a file in use is never removed.
"""

from __future__ import annotations

import os
from pathlib import Path

SHM_DIR = Path("/dev/shm")
PREFIX = "fastrtps_"
# Fast DDS's named mutexes (POSIX semaphores: /dev/shm/sem.<name>), e.g. the one that
# guards a port's creation; one left locked by a dead process blocks that port too.
SEM_PREFIX = "sem." + PREFIX


def _paths_in_use(shm_dir: Path) -> set[str]:
    """Every /dev/shm path some process has open (fd) or mapped (maps)."""
    used: set[str] = set()
    prefix = str(shm_dir) + "/"
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        base = f"/proc/{pid}"
        try:
            for fd in os.listdir(f"{base}/fd"):
                try:
                    target = os.readlink(f"{base}/fd/{fd}")
                except OSError:
                    continue
                if target.startswith(prefix):
                    used.add(target.removesuffix(" (deleted)"))
        except OSError:
            pass  # gone, or not ours to read
        try:
            with open(f"{base}/maps", encoding="utf-8", errors="replace") as maps:
                for line in maps:
                    i = line.find(prefix)
                    if i >= 0:
                        used.add(line[i:].strip().removesuffix(" (deleted)"))
        except OSError:
            pass
    return used


def clean_stale_segments(shm_dir: Path = SHM_DIR) -> list[str]:
    """Remove the Fast DDS files (segments, lock files, named mutexes) in ``shm_dir`` that no
    process uses; return their names.

    A segment and its lock files go together: a lock file is kept while its
    segment is in use, and the other way round."""
    try:
        names = [n for n in os.listdir(shm_dir) if n.startswith((PREFIX, SEM_PREFIX))]
    except OSError:
        return []
    if not names:
        return []
    used = _paths_in_use(shm_dir)

    def family(name: str) -> str:
        if name.startswith(SEM_PREFIX):
            return name
        for suffix in ("_el", "_sl"):
            if name.endswith(suffix):
                return name[: -len(suffix)]
        return name

    busy = {family(Path(p).name) for p in used}
    removed = []
    for name in sorted(names):
        if family(name) in busy:
            continue
        try:
            (shm_dir / name).unlink()
            removed.append(name)
        except FileNotFoundError:
            pass
        except OSError:
            continue  # another user's, or read-only: leave it
    return removed


def main() -> int:
    removed = clean_stale_segments()
    print(f"removed {len(removed)} stale Fast DDS shared-memory file(s) from {SHM_DIR}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
