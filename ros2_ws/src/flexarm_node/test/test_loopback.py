"""flexarm_node.loopback: the environment a child process gets and the in-process rclpy context."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from flexarm_node.loopback import loopback_context, loopback_env


def test_a_child_env_is_confined_to_loopback_and_keeps_the_rest():
    base = {"ROS_LOCALHOST_ONLY": "1", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "OTHER": "kept"}
    env = loopback_env(base, 7)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert "ROS_LOCALHOST_ONLY" not in env  # Jazzy warns on it; the range replaces it
    assert env["ROS_DOMAIN_ID"] == "7" and env["OTHER"] == "kept"
    assert base["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"  # the caller's mapping is not touched
    # The project's profile: its participants use no builtin (network) transports.
    root = ET.parse(env["FASTRTPS_DEFAULT_PROFILES_FILE"]).getroot()
    builtin = [e.text for e in root.iter() if e.tag.endswith("useBuiltinTransports")]
    assert builtin and all(t.strip() == "false" for t in builtin)


def test_no_domain_given_leaves_the_callers():
    assert loopback_env({"ROS_DOMAIN_ID": "42"})["ROS_DOMAIN_ID"] == "42"
    assert "ROS_DOMAIN_ID" not in loopback_env({})


def test_the_context_is_up_in_its_domain_inside_and_down_after():
    with loopback_context(211) as ctx:
        assert ctx.ok() and ctx.get_domain_id() == 211
    assert not ctx.ok()
