"""PlantRig and its parts (ROS-free): latency queue, disturbance schedule, faults from
parameters, decimation, lag bookkeeping, the plant's config dataclasses."""

import dataclasses
import math

import pytest

from flexarm_driver.hardware import load_hardware
from flexarm_node.config_params import ConfigError, from_parameters, param_specs
from flexarm_sim.config import PlantConfig
from flexarm_sim.plant import Disturbances
from flexarm_sim.rig import LatencyQueue, PlantRig, changed_parameters, scheduled_disturbances

HW = load_hardware()
ENC, LC = HW.wire.encoder_id, HW.wire.load_cell_id


def _cfg(**params):
    return from_parameters(PlantConfig(), params)


class FakeBus:
    stats = type("Stats", (), {"clients": 0, "bad_commands": 0})

    def __init__(self):
        self.sent = []  # (can_id, data, t)

    def send_frame(self, can_id, data, t):
        self.sent.append((can_id, data, t))

    def stop(self):
        pass


class FakeTracker:
    clients = 0

    def __init__(self):
        self.lines = []

    def send(self, line):
        self.lines.append(line)

    def stop(self):
        pass


def _rig(**params):
    rig = PlantRig(_cfg(**params), hardware=HW)
    rig.bus, rig.tracker_tcp = FakeBus(), FakeTracker()  # the wire without sockets
    return rig


# --- the parts --------------------------------------------------------------------------------
def test_latency_queue_releases_by_due_time_then_push_order():
    q = LatencyQueue()
    q.push(10.003, "c")
    q.push(10.001, "a")
    q.push(10.003, "d")
    q.push(10.002, "b")
    assert q.next_due == 10.001 and len(q) == 4
    assert q.pop_due(10.0009) == []
    assert q.pop_due(10.002) == ["a", "b"]
    assert q.pop_due(10.5) == ["c", "d"]  # equal due times: in the order pushed
    assert q.next_due is None and len(q) == 0


def test_a_tip_force_impulse_starts_when_set_and_lasts_its_duration():
    d = scheduled_disturbances(Disturbances(), _cfg(**{"disturbance.tip_force": 40.0}).disturbance, 2.0, True)
    assert d.tip_force_at(2.0) == 40.0 and d.tip_force_at(1e6) == 40.0  # duration 0: until reset
    cfg = _cfg(**{"disturbance.tip_force": 40.0, "disturbance.tip_force_duration": 0.5}).disturbance
    d = scheduled_disturbances(Disturbances(), cfg, 2.0, True)
    assert d.tip_force_at(2.0) == 40.0 and d.tip_force_at(2.499) == 40.0 and d.tip_force_at(2.5) == 0.0
    # A payload step set later keeps the running impulse where it is.
    step = dataclasses.replace(cfg, payload_change=3.0)
    later = scheduled_disturbances(d, step, 2.2, False)
    assert later.payload_change == 3.0 and later.tip_force_at(2.499) == 40.0 and later.tip_force_at(2.5) == 0.0


def test_plant_config_keeps_the_parameter_names_and_refuses_bad_values():
    names = set(param_specs(PlantConfig))
    assert {"rate_hz", "can.port", "tracker.decimation", "latency.load_cell", "noise.force"} <= names
    assert {"fault.valve_stuck", "ground_truth.full_decimation", "lockstep_timeout", "executor"} <= names
    assert {"fault.can_loss_rate", "disturbance.tip_force", "hydraulics.supply_pressure", "hardware_file"} <= names
    assert {"tracker_to_base.translation", "realtime.priority", "realtime.switch_interval_ms"} <= names
    assert not [n for n in names if n.startswith(("wire.", "linkage."))]  # from the hardware file
    with pytest.raises(ValueError, match="can.host must be a loopback address"):
        _cfg(**{"can.host": "10.0.0.1"})
    with pytest.raises(ConfigError, match="fault.can_loss_rate"):
        _cfg(**{"fault.can_loss_rate": 1.5})
    assert changed_parameters(PlantConfig(), _cfg(**{"latency.tracker": 0.002})) == {"latency.tracker"}


# --- the rig ----------------------------------------------------------------------------------
def test_realtime_frames_leave_after_their_sensors_latency():
    rig = _rig(**{"latency.encoder": 0.0003, "latency.load_cell": 0.0005, "latency.tracker": 0.001})
    tick = rig.sample(50.0)
    rig.emit(tick, tick_perf=100.0)
    assert rig.send_due(100.0002) == pytest.approx(100.0003) and not rig.bus.sent
    rig.send_due(100.0003)
    assert [f[0] for f in rig.bus.sent] == [ENC] and rig.bus.sent[0][2] == 50.0  # stamped with the tick
    assert rig.send_due(100.0005) == pytest.approx(100.001)
    assert [f[0] for f in rig.bus.sent] == [ENC, LC] and not rig.tracker_tcp.lines
    assert rig.send_due(100.001) is None and len(rig.tracker_tcp.lines) == 1


def test_lockstep_sends_at_once_and_counts_command_timeouts():
    rig = _rig(timing="lockstep", lockstep_timeout=0.01)
    rig.emit(rig.sample(0.0), tick_perf=0.0)
    assert {f[0] for f in rig.bus.sent} == {ENC, LC} and len(rig.tracker_tcp.lines) == 1
    assert rig.wait_command() is False and rig.wait_command() is False  # nobody commands
    assert rig.status()["values"]["lockstep_timeouts"] == "2"


def test_tracker_and_ground_truth_decimation():
    rig = _rig(**{"tracker.decimation": 3, "ground_truth.decimation": 2, "ground_truth.full_decimation": 4})
    ticks = []
    for k in range(9):
        ticks.append(rig.sample(k * 1e-3))
        rig.advance(k * 1e-3)
    assert [k for k, t in enumerate(ticks) if t.line is not None] == [0, 3, 6]
    assert [k for k, t in enumerate(ticks) if t.publish_truth] == [0, 2, 4, 6, 8]
    assert [k for k, t in enumerate(ticks) if t.full] == [0, 4, 8]


def test_a_fault_set_at_run_time_acts_and_is_reported_from_its_tick():
    rig = _rig()
    rig.sample(0.25)
    assert rig.status()["level"] == "OK" and "faults_changed_at" not in rig.status()["values"]
    rig.configure(_cfg(**{"fault.encoder_dropout": True}))
    st = rig.status()
    assert (st["level"], st["message"]) == ("WARN", "faults: encoder_dropout")
    assert st["values"]["faults_changed_at"] == "0.250000" and st["values"]["faults"] == "encoder_dropout"
    assert [f[0] for f in rig.sample(0.251).frames] == [LC]  # the encoder sends nothing
    rig.configure(_cfg())
    assert (rig.status()["level"], rig.status()["values"]["faults"]) == ("OK", "none")
    assert {f[0] for f in rig.sample(0.252).frames} == {ENC, LC}


def _force_ticks(rig, t0, n):
    """Ticks (of n from t0) whose step had a tip force acting (the truth of the next sample)."""
    out = []
    for k in range(n):
        rig.advance(t0 + k * rig.dt)
        if rig.sample(t0 + (k + 1) * rig.dt).truth.tip_force != 0.0:
            out.append(k)
    return out


def test_a_tip_force_impulse_acts_for_its_duration_and_a_second_set_restarts_it():
    rig = _rig()
    rig.sample(1.0)
    # 10.5 ms from t = 1.0 s at 1 kHz: the steps from 1.000 .. 1.010 s, eleven of them.
    impulse = _cfg(**{"disturbance.tip_force": 50.0, "disturbance.tip_force_duration": 0.0105})
    rig.configure(impulse)
    assert rig.status()["values"]["disturbance_changed_at"] == "1.000000"
    assert _force_ticks(rig, 1.0, 30) == list(range(11))
    # The same values again change nothing ...
    rig.configure(impulse)
    assert _force_ticks(rig, 1.03, 5) == []
    # ... unless set again (the node passes the names that were set): the impulse starts anew.
    rig.configure(impulse, touched={"disturbance.tip_force"})
    assert _force_ticks(rig, 1.035, 30) == list(range(11))


def test_an_impossible_payload_is_refused_and_a_step_reaches_the_model():
    rig = _rig()
    M = rig.sample(0.0).truth.payload
    bad = _cfg(**{"disturbance.payload_change": -(M + 1.0)})
    assert "disturbance.payload_change" in rig.check(bad)
    with pytest.raises(ValueError, match="payload"):
        rig.configure(bad)
    with pytest.raises(ValueError, match="payload"):
        PlantRig(bad, hardware=HW)  # set at launch: refused at start
    rig.configure(_cfg(**{"disturbance.payload_change": 2.0}))
    rig.advance(0.0)
    assert rig.sample(1e-3).truth.payload == pytest.approx(M + 2.0)


def test_lag_counts_overruns_and_a_stall_skips_whole_ticks():
    rig = _rig()  # dt = 1 ms
    assert rig.note_lag(0.0005) == 0.0
    assert rig.note_lag(0.0015) == 0.0
    skip = rig.note_lag(0.2504)
    assert skip == pytest.approx(0.250) and math.isclose(skip / rig.dt, round(skip / rig.dt))
    v = rig.status()["values"]
    assert (v["overruns"], v["resyncs"], v["max_lag_ms"]) == ("2", "1", "250.400")


def test_hydraulic_rig_refuses_a_supply_that_cannot_hold_the_arm():
    # The rig's arm needs ~64 bar to hold at 0 deg: 30 bar cannot.
    with pytest.raises(ValueError, match="outside"):
        PlantRig(_cfg(actuator="hydraulic", **{"hydraulics.supply_pressure": 3e6}), hardware=HW)
    assert PlantRig(_cfg(actuator="hydraulic"), hardware=HW).core.actuator == "hydraulic"
