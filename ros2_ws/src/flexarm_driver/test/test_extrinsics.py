"""The tracker's pose in base_link (flexarm_driver.extrinsics), against hand-written references."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from flexarm_driver.extrinsics import TrackerPose, plane_to_base_link, rpy_matrix, vector3_error
from flexarm_driver.tip_matching import tip_deflection


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_yaw_90_and_a_translation_map_known_points():
    # Turned 90 deg about z: the tracker's x is base_link's y, its y is base_link's -x.
    pose = TrackerPose((1.0, 2.0, 3.0), (0.0, 0.0, math.pi / 2))
    for p_tracker, p_base in (
        ((0, 0, 0), (1, 2, 3)),
        ((1, 0, 0), (1, 3, 3)),
        ((0, 1, 0), (0, 2, 3)),
        ((0, 0, 1), (1, 2, 4)),
        ((2, -1, 0.5), (2, 4, 3.5)),
    ):
        assert pose.to_base(p_tracker) == pytest.approx(p_base, abs=1e-15)
        assert pose.to_tracker(p_base) == pytest.approx(p_tracker, abs=1e-15)
    assert pose.vector_to_tracker((0.0, 1.0, 0.0)) == pytest.approx((1.0, 0.0, 0.0), abs=1e-15)


def test_roll_and_pitch_alone():
    # Pitch 90 deg: x -> -z, z -> x. Roll 90 deg: y -> z, z -> -y (right-handed, REP-103).
    pitch = TrackerPose(rpy=(0.0, math.pi / 2, 0.0))
    assert pitch.to_base((1, 0, 0)) == pytest.approx((0, 0, -1), abs=1e-15)
    assert pitch.to_base((0, 0, 1)) == pytest.approx((1, 0, 0), abs=1e-15)
    roll = TrackerPose(rpy=(math.pi / 2, 0.0, 0.0))
    assert roll.to_base((0, 1, 0)) == pytest.approx((0, 0, 1), abs=1e-15)
    assert roll.to_base((0, 0, 1)) == pytest.approx((0, -1, 0), abs=1e-15)


@given(st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi))
def test_rpy_is_rz_ry_rx(roll, pitch, yaw):
    ref = _rz(yaw) @ _ry(pitch) @ _rx(roll)  # fixed axes x, y, z (tf2 setRPY)
    assert np.array(rpy_matrix(roll, pitch, yaw)) == pytest.approx(ref, abs=1e-15)


def test_rpy_matches_a_hand_written_matrix():
    # roll 30, pitch 45, yaw 60 deg: Rz(60) Ry(45) Rx(30) multiplied out by hand.
    r2, r3, r6 = math.sqrt(2.0), math.sqrt(3.0), math.sqrt(6.0)
    ref = [
        [r2 / 4, r2 / 8 - 3 / 4, r6 / 8 + r3 / 4],
        [r6 / 4, r6 / 8 + r3 / 4, 3 * r2 / 8 - 1 / 4],
        [-r2 / 2, r2 / 4, r6 / 4],
    ]
    got = rpy_matrix(math.radians(30), math.radians(45), math.radians(60))
    assert np.array(got) == pytest.approx(np.array(ref), abs=1e-15)
    assert np.array(got) @ np.array(got).T == pytest.approx(np.eye(3), abs=1e-15)


_c = st.floats(-50.0, 50.0)
_a = st.floats(-math.pi, math.pi)


@given(st.tuples(_c, _c, _c), st.tuples(_a, st.floats(-1.55, 1.55), _a), st.tuples(_c, _c, _c))
def test_round_trip_base_tracker_base(t, rpy, p):
    pose = TrackerPose(t, rpy)
    back = pose.to_base(pose.to_tracker(p))
    assert max(abs(a - b) for a, b in zip(back, p)) <= 1e-12
    again = pose.to_tracker(pose.to_base(p))
    assert max(abs(a - b) for a, b in zip(again, p)) <= 1e-12


def test_the_plane_of_motion_is_x_z_about_minus_y():
    # REP-103 base_link: the joint axis is -y, so raising the arm (theta > 0) turns x toward z.
    # Rodrigues about k = (0, -1, 0), independent of the code's conventions.
    k = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])  # [k]x for k = (0, -1, 0)
    for theta in (0.0, 0.3, math.pi / 2):
        R = np.eye(3) + math.sin(theta) * k + (1 - math.cos(theta)) * k @ k
        tip = R @ np.array([4.5, 0.0, 0.0])
        assert plane_to_base_link(4.5 * math.cos(theta), 4.5 * math.sin(theta)) == pytest.approx(tuple(tip))
        # a deflection w along the link's normal (R applied to +z, the direction of increasing theta)
        p = tip + 0.05 * (R @ np.array([0.0, 0.0, 1.0]))
        omega, along = tip_deflection(p[0], p[2], theta)
        assert (omega, along) == pytest.approx((0.05, 4.5), abs=1e-12)
    assert plane_to_base_link(1.0, 2.0) == (1.0, 0.0, 2.0)


def test_invalid_poses_are_refused():
    for bad in (
        (0.0, 0.0),
        (0.0, 0.0, 0.0, 0.0),
        (0.0, math.nan, 0.0),
        (0.0, math.inf, 0.0),
        ("a", 0, 0),
        (True, 0.0, 0.0),
        3.0,
    ):
        assert vector3_error(bad, "m"), bad
        with pytest.raises(ValueError, match="tracker_to_base"):
            TrackerPose(bad)
        with pytest.raises(ValueError, match="tracker_to_base.rpy"):
            TrackerPose(rpy=bad)
    assert vector3_error([1, 2.5, -3.0], "m") is None
    assert TrackerPose().is_identity and not TrackerPose((0.0, 0.0, 1.0)).is_identity


def test_the_shipped_stand_is_equal_in_both_files_not_identity_and_fits_the_wire():
    from pathlib import Path

    import yaml

    from flexarm_driver.wire import decode_tracker_line, encode_tracker_line

    src = Path(__file__).resolve().parents[2]
    poses = []
    for f in (src / "flexarm_driver/config/driver.yaml", src / "flexarm_sim/config/plant.yaml"):
        p = yaml.safe_load(f.read_text())["/**"]["ros__parameters"]
        for k in ("translation", "rpy"):  # floats: an int in the list would make it no DOUBLE_ARRAY
            assert all(isinstance(v, float) for v in p[f"tracker_to_base.{k}"]), (f, k)
        poses.append(TrackerPose.from_params(p))
    assert poses[0] == poses[1] and not poses[0].is_identity  # "keep equal"
    pose = poses[0]
    # the tip over the arm's range (0..90 deg, +-0.3 m deflection) on the wire and back, exactly
    for theta in np.linspace(0.0, math.pi / 2, 19):
        for w in (-0.3, 0.0, 0.3):
            base = plane_to_base_link(
                4.5 * math.cos(theta) - w * math.sin(theta), 4.5 * math.sin(theta) + w * math.cos(theta)
            )
            s = decode_tracker_line(encode_tracker_line(1, 1.0, pose.to_tracker(base)))
            assert pose.to_base((s.x, s.y, s.z)) == pytest.approx(base, abs=2e-9)
