"""Stale Fast DDS shared-memory files are removed; files a live process uses are kept."""

import mmap
import subprocess
import sys

from flexarm_bringup.dds_shm import clean_stale_segments


def test_only_files_no_process_uses_are_removed(tmp_path):
    names = [
        "fastrtps_port7001",  # zero-size, creator killed: stale
        "fastrtps_port7000",
        "fastrtps_port7000_el",  # mapped by us: in use
        "fastrtps_port7002",
        "fastrtps_port7002_el",  # lock file held open by a child
        "fastrtps_0123456789abcdef",
        "fastrtps_0123456789abcdef_el",  # stale pair
        "sem.fastrtps_port7001_mutex",  # named mutex nobody holds
        "other_program_segment",
    ]  # not Fast DDS: never touched
    for n in names:
        (tmp_path / n).write_bytes(b"" if n == "fastrtps_port7001" else b"\0" * 4096)
    with open(tmp_path / "fastrtps_port7000", "r+b") as f:
        mapped = mmap.mmap(f.fileno(), 4096)
    child = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys,time; f=open(sys.argv[1]); print(1, flush=True); time.sleep(60)",
            str(tmp_path / "fastrtps_port7002_el"),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout.readline().strip() == "1"
        removed = clean_stale_segments(tmp_path)
    finally:
        child.kill()
        child.wait()
        mapped.close()
    assert sorted(removed) == sorted(
        [
            "fastrtps_port7001",
            "fastrtps_0123456789abcdef",
            "fastrtps_0123456789abcdef_el",
            "sem.fastrtps_port7001_mutex",
        ]
    )
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted(
        [
            "fastrtps_port7000",
            "fastrtps_port7000_el",
            "fastrtps_port7002",
            "fastrtps_port7002_el",
            "other_program_segment",
        ]
    )
    # Once nobody uses them, they go too.
    assert sorted(clean_stale_segments(tmp_path)) == [
        "fastrtps_port7000",
        "fastrtps_port7000_el",
        "fastrtps_port7002",
        "fastrtps_port7002_el",
    ]


def test_a_missing_directory_is_nothing_to_clean(tmp_path):
    assert clean_stale_segments(tmp_path / "absent") == []
