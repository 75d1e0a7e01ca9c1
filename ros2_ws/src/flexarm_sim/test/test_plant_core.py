"""PlantCore (ROS-free): sensors at the wire, drive electronics, faults, actuators."""

import math

import numpy as np
import pytest

from flexarm_driver.wire import (
    WireConfig,
    WireFormatError,
    decode_encoder,
    decode_load_cell,
    decode_tracker_line,
    encode_torque,
    encode_valve,
)
from flexarm_model import ArmModel, load_params
from flexarm_model.linkage import moment_arm
from flexarm_sim.plant import PlantCore, SensorNoise

W = WireConfig()
QUIET = SensorNoise(encoder=0.0, encoder_velocity=0.0, force=0.0, tracker=0.0)


def _frames(core, t):
    frames, line, truth = core.sample(t)
    return dict(frames), line, truth


def test_starts_at_rest_in_equilibrium_and_holds():
    p = load_params()
    core = PlantCore(p, theta0=0.6, noise=QUIET)
    ref = ArmModel(p).equilibrium(0.6)
    assert np.allclose(core.x, ref)
    for k in range(200):  # no command yet: the drive holds the start pose exactly
        core.sample(k * 1e-3)
        core.advance(k * 1e-3)
    assert np.allclose(core.x, ref, atol=1e-9)


def test_sensor_frames_carry_the_truth():
    core = PlantCore(load_params(), theta0=0.4, noise=QUIET)
    fr, line, tr = _frames(core, 1.5)
    enc = decode_encoder(W.encoder_id, fr[W.encoder_id], W)
    assert abs(enc.theta - tr.theta) <= 0.5 * W.rad_per_count
    lc = decode_load_cell(W.load_cell_id, fr[W.load_cell_id], W)
    # load cell * moment arm = hub torque: the start lock's static torque, from the first sample on
    assert float(moment_arm(tr.theta)) * lc.force == pytest.approx(tr.torque, abs=0.1)
    assert tr.torque == pytest.approx(ArmModel(load_params()).holding_torque(0.4), rel=1e-9)
    s = decode_tracker_line(line)
    assert s.beam_ok and s.stamp == pytest.approx(1.5)
    # A tracker at the origin of base_link (the default pose): the model's planar tip (along, up)
    # is base_link (x, 0, z) (REP-103: z up, the arm moves in x-z).
    assert (s.x, s.y, s.z) == pytest.approx((tr.tip_x, 0.0, tr.tip_y), abs=1e-9)
    # omega(L) from the tracker's tip by projection is the model's tip deflection
    w = -s.x * math.sin(enc.theta) + s.z * math.cos(enc.theta)
    assert w == pytest.approx(tr.tip_deflection, abs=4.5 * W.rad_per_count)


def test_tracker_line_is_in_the_tracker_frame():
    from flexarm_driver.extrinsics import TrackerPose

    # A tracker at (1, 2, 3) m in base_link, turned 90 deg about z: its x axis is base_link's y,
    # its y axis base_link's -x. So base (X, 0, Z) is, in its frame, (-2, 1 - X, Z - 3).
    core = PlantCore(
        load_params(), theta0=0.4, noise=QUIET, tracker_pose=TrackerPose((1.0, 2.0, 3.0), (0.0, 0.0, math.pi / 2))
    )
    _, line, tr = _frames(core, 0.5)
    s = decode_tracker_line(line)
    assert (s.x, s.y, s.z) == pytest.approx((-2.0, 1.0 - tr.tip_x, tr.tip_y - 3.0), abs=2e-9)


def test_torque_command_and_device_timeout():
    p = load_params()
    core = PlantCore(p, theta0=0.3, noise=QUIET, device_timeout=0.05)
    tau = core.tau_hold0 + 100.0
    assert core.on_command_frame(W.torque_id, encode_torque(tau, 1, True, W), 0.0)
    x_ref = core.x.copy()
    model = ArmModel(p)
    for k in range(20):
        core.sample(k * 1e-3)
        core.advance(k * 1e-3)
        x_ref = model.step(x_ref, round(tau / W.torque_lsb) * W.torque_lsb)
    assert np.allclose(core.x, x_ref, atol=1e-12)
    # 60 ms later without a frame the drive's own watchdog has switched it off: the valve
    # closes, the oil is trapped at the torque it applied, about the angle of this instant.
    theta, theta_dot = core.x[0], core.x[model.N]
    core.advance(0.08)
    assert core.stats.device_timeouts == 1 and core.stats.drive_locks == 1 and core.lock.engaged
    tau_q = round(tau / W.torque_lsb) * W.torque_lsb
    assert core.torque == pytest.approx(tau_q - core.lock.k * 0.0 - core.lock.c * theta_dot)
    assert core.lock.theta == theta and core.lock.tau == tau_q
    # An enabled frame releases the lock (the drive applies its command again); a disabled
    # frame locks it at once; bad frames are counted, ignored.
    core.on_command_frame(W.torque_id, encode_torque(tau, 2, True, W), 0.09)
    core.advance(0.09)
    assert core.torque == tau_q and not core.lock.engaged
    core.on_command_frame(W.torque_id, encode_torque(0.0, 3, False, W), 0.1)
    theta = core.x[0]
    core.advance(0.1)
    assert core.lock.engaged and core.lock.theta == theta and core.stats.drive_locks == 2
    assert not core.on_command_frame(W.torque_id, b"\x00\x01", 0.1)
    assert core.stats.bad_command_frames == 1
    # The valve frame is not this (torque) drive's.
    assert not core.on_command_frame(W.valve_id, encode_valve(0.5, 1, True, W), 0.1)


def test_faults_at_the_wire():
    core = PlantCore(load_params(), theta0=0.3, seed=3)
    core.faults.encoder_dropout = True
    fr, _, _ = _frames(core, 0.0)
    assert W.encoder_id not in fr and W.load_cell_id in fr
    core.faults.encoder_dropout = False
    fr1, _, _ = _frames(core, 0.001)
    core.faults.encoder_frozen = True
    fr2, _, _ = _frames(core, 0.002)
    assert fr2[W.encoder_id] == fr1[W.encoder_id]  # same bytes, counter included
    core.faults.encoder_frozen = False
    core.faults.tracker_beam_interrupt = True
    _, line, _ = _frames(core, 0.003)
    assert not decode_tracker_line(line).beam_ok
    core.faults.tracker_beam_interrupt = False
    core.faults.tracker_dropout = True
    assert _frames(core, 0.004)[1] is None
    core.faults.tracker_dropout = False
    core.faults.can_corrupt_rate = 1.0
    fr, _, _ = _frames(core, 0.005)
    with pytest.raises(WireFormatError):
        decode_encoder(W.encoder_id, fr[W.encoder_id], W)
    core.faults.can_corrupt_rate = 0.0
    core.faults.can_loss_rate = 1.0
    assert _frames(core, 0.006)[0] == {}
    assert core.stats.lost_frames == 2 and core.stats.corrupted_frames == 2


def test_noise_statistics():
    core = PlantCore(
        load_params(),
        theta0=0.3,
        seed=1,
        noise=SensorNoise(encoder=0.0, encoder_velocity=2e-4, force=5.0, tracker=1.5e-5),
    )
    f, e = [], []
    for k in range(2000):
        fr, line, tr = _frames(core, k * 1e-3)
        f.append(decode_load_cell(W.load_cell_id, fr[W.load_cell_id], W).force - tr.rod_force)
        s = decode_tracker_line(line)
        e.append((s.x - tr.tip_x, s.y, s.z - tr.tip_y))  # default pose: base (tip_x, 0, tip_y)
    assert np.std(f) == pytest.approx(5.0, rel=0.1) and abs(np.mean(f)) < 0.5
    assert np.std(e, axis=0) == pytest.approx([1.5e-5] * 3, rel=0.1)


def test_hydraulic_mode_holds_then_raises():
    core = PlantCore(load_params(), actuator="hydraulic", theta0=0.5, noise=QUIET)
    th0 = core.x[0]
    for k in range(500):  # spool centred (drive has no command yet): the cylinder holds
        core.sample(k * 1e-3)
        core.advance(k * 1e-3)
    assert abs(core.x[0] - th0) < math.radians(0.2)  # leakage drift only
    t = 0.5
    for k in range(500):
        core.on_command_frame(W.valve_id, encode_valve(0.2, k % 16, True, W), t)
        core.sample(t)
        core.advance(t)
        t += 1e-3
    assert core.x[0] > th0 + math.radians(1.0)
    # Stuck valve: a closing command no longer moves the spool.
    core.faults.valve_stuck = True
    spool = core.hyd.state.spool
    for k in range(50):
        core.on_command_frame(W.valve_id, encode_valve(-1.0, k % 16, True, W), t)
        core.advance(t)
        t += 1e-3
    assert core.hyd.state.spool == spool


def test_refuses_bad_setup():
    with pytest.raises(ValueError):
        PlantCore(load_params(), actuator="pneumatic")
    with pytest.raises(ValueError):
        PlantCore(load_params(), theta0=2.0)


def test_tip_force_disturbance_acts_and_is_in_the_ground_truth():
    p = load_params()
    quiet, pushed = (PlantCore(p, theta0=0.6, noise=QUIET) for _ in range(2))
    pushed.disturbances.tip_force = 150.0
    assert pushed.disturbances.active() == ["tip_force=150 N"]
    for k in range(30):
        for core in (quiet, pushed):
            core.sample(k * 1e-3)
            core.advance(k * 1e-3)
    assert pushed.truth().tip_force == 150.0 and quiet.truth().tip_force == 0.0
    assert pushed.truth().tip_deflection > quiet.truth().tip_deflection + 1e-4


def test_payload_step_changes_the_plant_and_the_arm_sags_more():
    p = load_params()
    core = PlantCore(p, theta0=0.3, noise=QUIET)
    core.disturbances.payload_change = 10.0
    assert core.disturbances.active() == ["payload_change=+10 kg"]
    w0 = core.truth().tip_deflection
    for k in range(2000):  # 2 s held by the start lock
        core.sample(k * 1e-3)
        core.advance(k * 1e-3)
    tr = core.truth()
    assert tr.payload == p.M + 10.0 and core.model.params.M == p.M + 10.0
    assert tr.tip_deflection < w0 - 1e-3  # 10 kg more at the tip: it sags further


def test_payload_change_that_leaves_no_payload_is_refused():
    p = load_params()
    core = PlantCore(p, theta0=0.3, noise=QUIET)
    assert core.payload_change_error(5.0) is None
    assert "must be finite and >= 0" in core.payload_change_error(-p.M - 1.0)
    core.disturbances.payload_change = -p.M - 1.0
    core.sample(0.0)
    with pytest.raises(ValueError, match=">= 0"):
        core.advance(0.0)
