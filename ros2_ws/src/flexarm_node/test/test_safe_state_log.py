"""The console's account of the safe state: entries said at once, flapping summarised."""

from flexarm_node.safe_state_log import SafeStateLog


def test_entries_and_rearming_are_said_at_once_with_their_level():
    log = SafeStateLog(window_s=5.0, burst=3)
    assert log.update(0.0, False, ["no /joint_states received yet"], False) == [
        ("info", "not armed yet: no /joint_states received yet")
    ]
    assert log.update(0.1, False, ["no /joint_states received yet"], False) == []
    assert log.update(0.2, True, [], False) == [("info", "armed: the law drives the actuator")]
    assert log.update(0.3, True, [], False) == []
    ((level, text),) = log.update(1.0, False, ["/joint_states stale (60.0 ms > 50.0 ms)"], False)
    assert level == "warn" and "until the inputs recover" in text and "stale" in text
    assert log.update(1.1, True, [], False) == [("info", "armed again: the law drives the actuator")]
    ((level, text),) = log.update(2.0, False, ["tracking error 5.10 deg beyond 5.00 deg"], True)
    assert level == "error" and "latched" in text and "tracking error" in text


def test_a_flapping_state_is_summarised_once_per_window():
    log = SafeStateLog(window_s=5.0, burst=3)
    log.update(0.0, True, [], False)
    said = []
    t = 0.0
    for _ in range(20):  # 20 entries in 2 s: a watchdog flapping on a starved machine
        t += 0.05
        said += log.update(t, False, ["/joint_states stale"], False)
        t += 0.05
        said += log.update(t, True, [], False)
    entries = [s for s in said if s[0] == "warn"]
    assert len(entries) == 3 and log.pending  # the burst, then silence
    assert not [s for s in said if "summar" in s[1] or "flapping" in s[1]]
    while log.pending and t < 20.0:
        t += 0.001
        summary = log.update(t, True, [], False)
        if summary:
            break
    ((level, text),) = summary
    assert level == "warn" and "17 more time(s)" in text and "flapping" in text and "stale" in text
    assert abs(t - (0.35 + 5.0)) < 0.01 and not log.pending  # the window opened at the 4th entry
    assert log.entries_total == 20


def test_a_node_gives_its_own_words():
    log = SafeStateLog(
        what="valve safe state",
        waiting="valve closed until the first command ({reasons})",
        live="valve live",
        live_again="valve live again",
        transient="valve safe state: {reasons}",
        latched="VALVE SAFE STATE: {reasons}",
    )
    assert log.update(0.0, False, ["no fresh command"]) == [
        ("info", "valve closed until the first command (no fresh command)")
    ]
    assert log.update(0.1, True) == [("info", "valve live")]
    assert log.update(0.2, False, ["watchdog: no command for 20 ms"]) == [
        ("warn", "valve safe state: watchdog: no command for 20 ms")
    ]
    assert log.update(0.3, True) == [("info", "valve live again")]
    assert log.update(0.4, False, ["e-stop engaged"], latched=True) == [("error", "VALVE SAFE STATE: e-stop engaged")]


def test_a_latched_entry_is_said_even_while_flapping():
    log = SafeStateLog(window_s=5.0, burst=3)
    log.update(0.0, True)
    t = 0.0
    for _ in range(6):
        t += 0.05
        log.update(t, False, ["/joint_states stale"])
        t += 0.05
        log.update(t, True)
    assert log.pending
    ((level, text),) = log.update(t + 0.01, False, ["tracking error 5.63 deg beyond 5.00 deg"], latched=True)
    assert level == "error" and "tracking error" in text
