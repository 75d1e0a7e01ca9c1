"""CPU and memory of process groups from /proc, for the benchmarks that run a whole graph."""

from __future__ import annotations

import collections
import os


class ProcSampler:
    """VmRSS and CPU (utime+stime) of process groups, from /proc (a node's group: it and its children)."""

    def __init__(self):
        self.tck = os.sysconf("SC_CLK_TCK")

    @staticmethod
    def _stat_fields(pid: str) -> list[str] | None:
        try:
            with open(f"/proc/{pid}/stat") as f:
                return f.read().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            return None

    @staticmethod
    def _rss_kb(pid: str) -> int:
        try:
            with open(f"/proc/{pid}/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        return int(line.split()[1])
        except (OSError, ValueError, IndexError):
            pass
        return 0

    def sample(self, groups: dict[str, int], single: dict[str, int]) -> dict[str, tuple[float, float, int]]:
        """{name: (rss MB, cpu s, n processes)} for each process group and each single pid."""
        members: dict[int, list[str]] = collections.defaultdict(list)
        wanted = set(groups.values())
        for entry in os.listdir("/proc"):
            if entry.isdigit():
                f = self._stat_fields(entry)
                if f is not None and int(f[2]) in wanted:
                    members[int(f[2])].append(entry)
        out = {}
        for name, pgid in list(groups.items()) + [(n, None) for n in single]:
            pids = members.get(pgid, []) if pgid is not None else [str(single[name])]
            rss, cpu, n = 0, 0.0, 0
            for pid in pids:
                f = self._stat_fields(pid)
                if f is None:
                    continue
                cpu += (int(f[11]) + int(f[12])) / self.tck
                rss += self._rss_kb(pid)
                n += 1
            if n:
                out[name] = (rss / 1024.0, cpu, n)
        return out
