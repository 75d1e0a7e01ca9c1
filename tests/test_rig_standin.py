"""benchmarks/rig_standin.py, what bench_realtime --standin times the rig deployment against:
the rig's frames on a socketcand bus every millisecond and the tracker's lines, for the arm at
rest at the angle asked, in the rig's wire format; the controller's command frames taken."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import time

import can
import numpy as np

from conftest import REPO_ROOT
from flexarm_bringup.ports import free_port
from flexarm_driver.wire import WireConfig, decode_encoder, decode_load_cell, decode_tracker_line, encode_torque

W = WireConfig()


def test_the_standin_sends_the_rigs_frames_for_the_arm_at_rest_and_takes_commands():
    can_port, trk_port = free_port(), free_port()
    cmd = [sys.executable, str(REPO_ROOT / "benchmarks" / "rig_standin.py"), "--can-port", str(can_port)]
    proc = subprocess.Popen(
        [*cmd, "--tracker-port", str(trk_port), "--theta-deg", "30"], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout.readline().startswith("READY")
        bus = can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=can_port)
        trk = socket.create_connection(("127.0.0.1", trk_port), timeout=10)
        try:
            for k in range(5):  # plant.yaml's actuator: the hub drive; taken while we read
                bus.send(
                    can.Message(arbitration_id=W.torque_id, data=encode_torque(0.0, k, True, W), is_extended_id=False)
                )
            enc, forces = [], []
            end = time.monotonic() + 20
            while len(enc) < 300 and time.monotonic() < end:
                m = bus.recv(timeout=1.0)
                if m is None:
                    continue
                if m.arbitration_id == W.encoder_id:
                    enc.append((m.timestamp, decode_encoder(m.arbitration_id, bytes(m.data), W)))
                elif m.arbitration_id == W.load_cell_id:
                    forces.append(decode_load_cell(m.arbitration_id, bytes(m.data), W).force)
            buf = b""
            while buf.count(b"\n") < 12 and time.monotonic() < end:
                buf += trk.recv(4096)
            time.sleep(1.0)  # a loaded machine: the server thread takes the commands late
        finally:
            bus.shutdown()
            trk.close()
        assert len(enc) == 300 and forces
        theta = np.array([s.theta for _, s in enc])
        assert abs(np.degrees(theta.mean()) - 30.0) < 0.01  # at rest: noise about the angle asked
        assert all(s.valid for _, s in enc)
        period = np.median(np.diff([t for t, _ in enc]))
        assert abs(period - 1e-3) < 2e-4  # stamped on a 1 ms grid
        lines = [decode_tracker_line(line + b"\n") for line in buf.split(b"\n")[1:-1]]  # whole lines
        assert len(lines) >= 10 and all(s.beam_ok for s in lines)
        seqs = [s.seq for s in lines]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        assert all(math.isfinite(s.x) for s in lines)
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0
    counts = out.strip().splitlines()[-1]
    assert " 5 command frames (0 bad)" in counts, counts
