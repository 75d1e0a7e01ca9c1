"""DDS stays on loopback: real rclpy processes with the flexarm environment.

Two real node processes (publisher, subscriber) run with ``ros_env``
(LOCALHOST discovery + config/fastdds_localhost.xml). Once the subscriber has
received data across processes, the UDP sockets of both are read from /proc
(no ss/iproute2 needed) and checked:

* every socket that can receive DDS traffic (the domain's well-known RTPS
  ports, 7400 + 250·domain + 0..249) is bound to 127.0.0.1;
* no multicast and no IPv6 socket exists;
* the only non-loopback sockets are at most one 0.0.0.0 and one per local
  interface address, on ephemeral ports: the *send-only* sockets of the
  default UDPv4 transport that rmw_fastrtps (Jazzy) appends in LOCALHOST mode
  (participant.cpp pushes a ``UDPv4TransportDescriptor`` without whitelist
  after the XML profile's transports; no XML setting reaches it). Measured on
  this machine (strace): every datagram goes to 127.0.0.1.

A control run without the profile shows the well-known ports bound to
0.0.0.0, so the check can fail and the profile is what confines them.
"""

from __future__ import annotations

import ipaddress
import sys
from pathlib import Path

import pytest

from conftest import udp_sockets_of

PROBE = r"""
import os, sys, time
import rclpy
from std_msgs.msg import Float64
role = sys.argv[1]
rclpy.init()
node = rclpy.create_node('dds_probe_' + role)
received = []
if role == 'pub':
    pub = node.create_publisher(Float64, 'flexarm_dds_probe', 10)
    node.create_timer(0.05, lambda: pub.publish(Float64(data=1.0)))
else:
    node.create_subscription(Float64, 'flexarm_dds_probe', received.append, 10)
announced = False
deadline = time.monotonic() + 60.0
try:
    while rclpy.ok() and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
        if not announced and (role == 'pub' or len(received) >= 3):
            print('READY', role, os.getpid(), flush=True)
            announced = True
except KeyboardInterrupt:
    pass
finally:
    node.destroy_node()
    rclpy.try_shutdown()
"""


def _local_ipv4_addresses() -> set[str]:
    """Addresses of this host's interfaces, from /proc/net/fib_trie (no iproute2)."""
    addrs = set()
    lines = Path("/proc/net/fib_trie").read_text().splitlines()
    for prev, line in zip(lines, lines[1:]):
        if "/32 host LOCAL" in line:
            addrs.add(prev.split()[-1])
    return addrs


def _ephemeral_range() -> range:
    lo, hi = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
    return range(int(lo), int(hi) + 1)


def _dds_ports(domain_id: int) -> range:
    base = 7400 + 250 * domain_id  # RTPS spec 9.6.1.1: PB + DG * domainId
    return range(base, base + 250)


def _participant_ports(sockets, dds_ports: range) -> set[int]:
    """The well-known ports of the participant whose unicast pair is bound on loopback.

    RTPS 9.6.1.1: multicast discovery PB+DG*d, user multicast +1; for participant p,
    unicast discovery +10+PG*p and user unicast +11+PG*p (PG = 2).
    """
    base = dds_ports.start
    loopback = {port for _, addr, port in sockets if ipaddress.ip_address(addr).is_loopback and port in dds_ports}
    ports = set()
    for port in loopback:
        offset = port - base
        if offset >= 10 and offset % 2 == 0 and port + 1 in loopback:
            ports |= {base, base + 1, port, port + 1}
    return ports


def _start_probe(processes, role, env=None):
    return processes.start([sys.executable, "-c", PROBE, role], name=f"probe_{role}", env=env)


def test_every_listening_socket_is_on_loopback(processes, ros_domain_id):
    pub = _start_probe(processes, "pub")
    sub = _start_probe(processes, "sub")
    pub.wait_for_line(r"READY pub", timeout=60)
    # Cross-process delivery proves the profile still lets discovery work.
    sub.wait_for_line(r"READY sub", timeout=60)

    for proc in (pub, sub):
        # Fast DDS reports a malformed profile on stderr and falls back to its defaults.
        assert "XMLPARSER" not in proc.output() and "Error" not in proc.output(), proc.output()
    dds_ports = _dds_ports(ros_domain_id)
    ephemeral = _ephemeral_range()
    local_addrs = _local_ipv4_addresses()
    for proc in (pub, sub):
        sockets = udp_sockets_of(proc.pid)
        print(proc.name, sockets)
        assert sockets, f"{proc.name}: no UDP socket found; is /proc readable?"
        assert not [s for s in sockets if s[0] == "udp6"], f"{proc.name}: IPv6 sockets {sockets}"
        on_dds_ports = [s for s in sockets if s[2] in dds_ports]
        assert on_dds_ports, f"{proc.name}: no socket on the domain's RTPS ports {dds_ports}: {sockets}"
        well_known = _participant_ports(sockets, dds_ports)
        assert well_known, f"{proc.name}: no unicast RTPS port pair on loopback: {sockets}"
        for _, addr, port in sockets:
            ip = ipaddress.ip_address(addr)
            assert not ip.is_multicast, f"{proc.name}: multicast socket {addr}:{port}"
            if ip.is_loopback:
                continue
            # Anything off loopback must be a send-only socket of rmw's extra transport. Its port is
            # ephemeral, and the domain's 250 RTPS ports lie inside the ephemeral range, so it may
            # fall among them by chance (CI: 0.0.0.0:48834 in 48650..48899): only this participant's
            # own well-known ports say that DDS listens off loopback.
            assert port not in well_known, f"{proc.name}: RTPS port {port} bound to {addr}: {sockets}"
            assert port in ephemeral, f"{proc.name}: fixed port {addr}:{port} off loopback: {sockets}"
            assert addr == "0.0.0.0" or addr in local_addrs, f"{proc.name}: unexpected {addr}:{port}"
        off_loopback = [s for s in sockets if not ipaddress.ip_address(s[1]).is_loopback]
        assert len(off_loopback) <= 1 + len(local_addrs - {"127.0.0.1"}), off_loopback


def test_without_profile_rtps_ports_listen_on_all_interfaces(processes, ros_domain_id):
    """Control: LOCALHOST range alone leaves the RTPS ports on 0.0.0.0 (the check above can fail)."""
    # A domain of its own, so it cannot discover the confined probes of the other test.
    env = {
        "FASTRTPS_DEFAULT_PROFILES_FILE": None,
        "ROS_DOMAIN_ID": str(ros_domain_id + 1 if ros_domain_id < 200 else ros_domain_id - 1),
    }
    pub = _start_probe(processes, "pub", env=env)
    pub.wait_for_line(r"READY pub", timeout=60)
    sockets = udp_sockets_of(pub.pid)
    dds_ports = _dds_ports(int(env["ROS_DOMAIN_ID"]))
    wildcard = [s for s in sockets if s[1] == "0.0.0.0" and s[2] in dds_ports]
    if not wildcard:
        pytest.fail(f"expected RTPS ports on 0.0.0.0 without the profile, got {sockets}")


def test_fast_dds_errors_go_to_stderr_not_into_a_tools_stdout(ros_env):
    """A shared-memory port held by another participant makes Fast DDS log an error; with the
    profile it reaches stderr, so a tool's stdout (`flexarm param get`, `topic echo`) stays parseable."""
    import fcntl
    import os
    import subprocess

    held = []
    try:
        for port in range(7000, 7012):  # the SHM transport's first port numbers, held as a live participant does
            path = f"/dev/shm/fastrtps_port{port}_el"
            created = not os.path.exists(path)
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:  # a live participant's: it is held already
                os.close(fd)
                continue
            held.append((fd, path, created))
        code = (
            "import rclpy; rclpy.init(); n = rclpy.create_node('dds_log_probe'); "
            "print('value: 1.0', flush=True); n.destroy_node(); rclpy.shutdown()"
        )
        res = subprocess.run([sys.executable, "-c", code], env=ros_env, capture_output=True, text=True, timeout=60)
    finally:
        for fd, path, created in held:
            os.close(fd)
            if created:
                Path(path).unlink(missing_ok=True)
    assert res.returncode == 0, res.stderr
    assert "Failed init_port" in res.stderr, "the held ports did not make Fast DDS log an error"
    assert res.stdout == "value: 1.0\n", res.stdout


def test_participant_ports_from_the_loopback_unicast_pair():
    # Sockets as CI saw them (domain 165): the wildcard send socket fell inside the RTPS range.
    sockets = [
        ("udp", "0.0.0.0", 48834),
        ("udp", "127.0.0.1", 7001),
        ("udp", "127.0.0.1", 39821),
        ("udp", "127.0.0.1", 48662),
        ("udp", "127.0.0.1", 48663),
        ("udp", "192.0.2.2", 46638),
    ]
    dds = _dds_ports(165)
    assert _participant_ports(sockets, dds) == {48650, 48651, 48662, 48663}
    # The same pair on the wildcard address is not confined: no loopback pair is found.
    assert _participant_ports([("udp", "0.0.0.0", 48662), ("udp", "0.0.0.0", 48663)], dds) == set()
