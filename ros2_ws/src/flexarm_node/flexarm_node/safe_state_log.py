"""What a node says on the console about its safe state (ROS-free).

The controller and the valve driver enter a safe state on any doubt; an operator
must see that on the console, not only on /diagnostics, and must not be flooded
when it flaps (a watchdog on a starved machine trips and recovers many times a
second). :meth:`SafeStateLog.update` takes the node's verdict whenever it may have
changed and returns the lines to log, as (level, text), level "info" | "warn" |
"error":

* entering the safe state, at once: ERROR when latched (needs a reset), WARN when it
  clears by itself once the inputs recover;
* leaving it, at once (INFO);
* more than ``burst`` entries within ``window_s``: no line per entry; one WARN per
  window counts them and names the last reasons (call update while ``pending``). A
  latched entry is always said.
"""

from __future__ import annotations


class SafeStateLog:
    def __init__(
        self,
        window_s: float = 5.0,
        burst: int = 3,
        *,
        waiting: str = "not armed yet: {reasons}",
        live: str = "armed: the law drives the actuator",
        live_again: str = "armed again: the law drives the actuator",
        transient: str = "safe state until the inputs recover: {reasons}",
        latched: str = "SAFE STATE (latched until ~/reset): {reasons}",
        what: str = "safe state",
    ):
        self.window_s = float(window_s)
        self.burst = int(burst)
        self.texts = {
            "waiting": waiting,
            "live": live,
            "live_again": live_again,
            "transient": transient,
            "latched": latched,
        }
        self.what = what
        self._ok = None
        self._entries = []  # times of the entries within the window
        self._suppressed = 0
        self._window_start = 0.0
        self._last_reasons = ""
        self.entries_total = 0

    @property
    def pending(self) -> bool:
        """True while a flapping summary is still to be said (keep calling update)."""
        return self._suppressed > 0

    def update(self, now: float, ok: bool, reasons=(), latched: bool = False) -> list[tuple[str, str]]:
        out = []
        if self._suppressed and now - self._window_start >= self.window_s:
            out.append(
                (
                    "warn",
                    f"{self.what} entered {self._suppressed} more time(s) in the last "
                    f"{now - self._window_start:.1f} s (flapping); last: {self._last_reasons}",
                )
            )
            self._suppressed = 0
            self._window_start = now
        if ok == self._ok:
            return out
        first = self._ok is None
        self._ok = ok
        if ok:
            if not self._suppressed:
                out.append(
                    (
                        "info",
                        self.texts["live" if first or not self.entries_total else "live_again"].format(
                            reasons=self._last_reasons
                        ),
                    )
                )
            return out
        text = "; ".join(reasons) or "unknown"
        if first:
            out.append(("info", self.texts["waiting"].format(reasons=text)))
            return out
        self.entries_total += 1
        self._last_reasons = text
        self._entries = [t for t in self._entries if now - t < self.window_s] + [now]
        if latched:  # needs an operator: always said, flapping or not
            return out + [("error", self.texts["latched"].format(reasons=text))]
        if len(self._entries) > self.burst:
            if not self._suppressed:
                self._window_start = now
            self._suppressed += 1
            return out
        out.append(("warn", self.texts["transient"].format(reasons=text)))
        return out


def log_lines(logger, lines) -> None:
    """Log (level, text) pairs on an rclpy logger: one call site per severity (rclpy refuses a
    call site whose severity changes between calls)."""
    for level, text in lines:
        if level == "error":
            logger.error(text)
        elif level == "warn":
            logger.warning(text)
        else:
            logger.info(text)
