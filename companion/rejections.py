"""Counting what the companion refuses: one counter per reason, one log line per reason per second.

Everything that arrives from outside (MAVLink bytes and frames, telemetry values, user
reports) and everything refused on the way out (a setpoint outside the limits) is counted
here by reason; the counts go to ``summary.json``. A hostile or broken sender can produce
thousands of rejections a second, so each reason is logged at most once per
``log_interval_s`` (wall seconds) with the number suppressed since the last line, and
never with a traceback.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable
from typing import Any


class Rejections:
    """``reject(reason, detail)`` counts and logs (rate-limited); ``as_dict()`` for the summary."""

    def __init__(self, what: str, logger: logging.Logger, *, level: int = logging.WARNING,
                 log_interval_s: float = 1.0, clock: Callable[[], float] = time.monotonic,
                 quiet: tuple[str, ...] = ()) -> None:
        self.what = what
        self._quiet = quiet  # reasons that are normal in small numbers: logged at INFO
        self.counts: Counter[str] = Counter()
        self._log = logger
        self._level = level
        self._interval = log_interval_s
        self._clock = clock
        self._last_log: dict[str, float] = {}
        self._suppressed: Counter[str] = Counter()

    def reject(self, reason: str, detail: str = "") -> None:
        self.counts[reason] += 1
        now = self._clock()
        last = self._last_log.get(reason)
        if last is not None and now - last < self._interval:
            self._suppressed[reason] += 1
            return
        self._last_log[reason] = now
        more = self._suppressed.pop(reason, 0)
        level = logging.INFO if reason in self._quiet else self._level
        self._log.log(level, "%s rejected (%s)%s%s", self.what, reason,
                      f": {detail}" if detail else "",
                      f" [+{more} more since the last line]" if more else "")

    def __getitem__(self, reason: str) -> int:
        return self.counts[reason]

    @property
    def total(self) -> int:
        return int(sum(self.counts.values()))

    def as_dict(self) -> dict[str, int]:
        return {k: int(v) for k, v in sorted(self.counts.items())}


def io_summary(link: Any, state: Any, autopilot: Any) -> dict[str, Any]:
    """What the companion refused at its boundary, by reason (for ``summary.json``)."""
    return {"link": link.stats.as_dict(), "telemetry": state.rejections.as_dict(),
            "setpoints": autopilot.setpoint_rejections.as_dict(), "position_reanchors": state.reanchors,
            "ground_station": link.gcs_stats.as_dict()}


def rejected_frames(link: Any, state: Any) -> int:
    """Frames refused so far at the link (framing, signing) and by the telemetry checks, the
    ``before_autopilot`` ones left out (telemetry before the first heartbeat is normal): the
    operator's "rejected frames" figure (slot records, MQTT state)."""
    telemetry = state.rejections.total - state.rejections["before_autopilot"]
    return int(link.rx_errors + telemetry)
