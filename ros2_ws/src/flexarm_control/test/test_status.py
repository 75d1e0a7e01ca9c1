"""The controller's /diagnostics status: what it says armed, predicting, refusing and safe; when
it goes out at once; the refusal throttle; the stale plan."""

from __future__ import annotations

import math
import time
from types import SimpleNamespace

from diagnostic_msgs.msg import DiagnosticStatus

from flexarm_control.core import ControllerConfig, CycleOutput
from flexarm_control.status import StateReport, TrajectoryWatch, controller_status


class Guard:
    def __init__(self, notes=(), wrong_type=()):
        self._notes, self.wrong_type = list(notes), list(wrong_type)
        self.sources = SimpleNamespace(foreign=[])

    def notes(self):
        return list(self._notes)

    def e_stop_text(self):
        return "clear"


CORE = {"trajectory_count": 3, "trajectories_ignored": 1, "last_trajectory_error": ""}


def _status(out, guard=None, trajectory=None, lifecycle=None, failed=False):
    return controller_status(
        "pde_controller",
        lifecycle,
        out,
        failed,
        CORE,
        {"missed": 0, "period_p99_ms": 0.25},
        ControllerConfig(),
        trajectory or TrajectoryWatch(1.0),
        10.0,
        guard or Guard(),
    )


def _values(st):
    return {kv.key: kv.value for kv in st.values}


def test_armed_plain_then_with_notes_then_safe_with_its_reasons():
    armed = CycleOutput(1400.0, 0.0, True, [], theta_d=0.5, e=1e-4)
    st = _status(armed)
    assert (st.level, st.message) == (DiagnosticStatus.OK, "armed")
    v = _values(st)
    assert v["tau_Nm"] == "1400.000" and v["trajectories"] == "3" and v["period_p99_ms"] == "0.25"
    assert v["foreign_publishers"] == "none" and v["e_stop"] == "clear"

    predicting = CycleOutput(
        1400.0, 0.0, True, [], theta_d=0.5, e=0.0, estimate=SimpleNamespace(predicting=True, tip_age=0.3)
    )
    st = _status(predicting, Guard(["second source(s), ignored: x"], ["/e_stop: std_msgs/msg/String"]))
    assert st.level == DiagnosticStatus.WARN
    assert st.message == (
        "armed; tracker beam lost 0.30 s: estimator predicting; wrong-type publisher(s): "
        "/e_stop: std_msgs/msg/String; second source(s), ignored: x"
    )
    assert _values(st)["estimator_predicting"] == "True"

    safe = CycleOutput(1400.0, 0.0, False, ["/joint_states stale (600.0 ms > 500.0 ms)"])
    st = _status(safe, Guard(["tip_deflection refused: y"]))
    assert st.level == DiagnosticStatus.ERROR
    assert st.message == "safe state (valve closed / holding): /joint_states stale (600.0 ms > 500.0 ms); " + (
        "tip_deflection refused: y"
    )
    assert "tau_Nm" not in _values(st)


def test_before_the_first_cycle_a_failed_cycle_and_inactive():
    assert _status(None).message == "starting"
    assert _status(None, failed=True).message == "safe state: control cycle failed"
    st = _status(CycleOutput(0.0, 0.0, True, []), lifecycle="inactive")
    assert (st.level, st.message) == (DiagnosticStatus.ERROR, "inactive (lifecycle): no commands")


def test_trajectory_watch_stale_plan_and_refusal_throttle():
    tw = TrajectoryWatch(warn_timeout_s=1.0)
    tw.accepted(0.0)  # sim time before the first /clock: no age to judge from
    assert tw.age_text(5.0) == "-" and not tw.update(5.0)
    tw.accepted(5.0)
    assert not tw.update(5.5) and tw.update(6.5)
    assert tw.notes(6.5, math.radians(10.0))[0].startswith("no /desired_trajectory for 1.50 s")
    assert tw.refused("malformed") is True
    assert tw.refused("malformed") is False  # within 0.1 s: not said again at once
    time.sleep(0.11)
    assert tw.refused("malformed") is True
    assert any("refused, previous reference kept: malformed" in n for n in tw.notes(6.5, 0.0))


def test_state_report_publishes_on_a_change_of_state_or_of_the_kind_of_fault_only():
    logs = []
    logger = SimpleNamespace(
        info=lambda m, **k: logs.append(("info", m)),
        warning=lambda m, **k: logs.append(("warn", m)),
        error=lambda m, **k: logs.append(("error", m)),
    )

    def core_status():
        return {"reasons": ["/joint_states stale"], "latched": False}

    rep = StateReport()
    armed = CycleOutput(1.0, 0.0, True, [])
    assert rep.update(armed, False, core_status, logger) is True
    assert rep.update(armed, False, core_status, logger) is False
    assert rep.update(armed, True, core_status, logger) is True  # the plan went stale
    stale_a = CycleOutput(1.0, 0.0, False, ["/joint_states stale (501.0 ms > 500.0 ms)"])
    stale_b = CycleOutput(1.0, 0.0, False, ["/joint_states stale (640.0 ms > 500.0 ms)"])
    assert rep.update(stale_a, True, core_status, logger) is True
    assert rep.update(stale_b, True, core_status, logger) is False  # only the figures changed
    assert rep.update(None, True, core_status, logger) is True and rep.failed
    assert any(level == "warn" and "safe state" in m for level, m in logs)
