"""The companion's exception tree (small on purpose).

``CompanionError`` is the root; every error the companion raises on purpose derives from
it, so ``except CompanionError`` is the one catch-all a caller needs. Errors carry the
values that explain them (MAVSDK style: result, origin, arguments).
"""

from __future__ import annotations

from typing import Any


class CompanionError(Exception):
    """Root of the companion's errors."""


class ConfigError(CompanionError, ValueError):
    """A bad configuration file or value; the message names the offending key."""


class LinkError(CompanionError):
    """The MAVLink link could not be opened, or was lost."""


class LinkTimeout(LinkError):
    """Nothing (or not the awaited message) arrived within the timeout."""


class CommandError(CompanionError):
    """A COMMAND_LONG was refused or not acknowledged.

    result: the MAV_RESULT name (``"DENIED"``, ``"TIMEOUT"``, ...); command: the MAV_CMD
    name or number; params: the seven parameters sent.
    """

    def __init__(self, result: str, command: str, params: tuple[float, ...] = ()) -> None:
        self.result = result
        self.command = command
        self.params = tuple(params)
        super().__init__(f"command {command} failed: {result} (params {list(self.params)})")


class MissionAborted(CompanionError):
    """The mission stopped before completion (pilot takeover, link lost for good, ...)."""

    def __init__(self, reason: str, detail: Any = None) -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"mission aborted: {reason}" + (f" ({detail})" if detail else ""))


class ReportError(CompanionError, ValueError):
    """A user report (MQTT) that is malformed, stale or out of range; never fatal."""

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


class LedError(CompanionError):
    """The LED driver could not apply a command (bad command or device error)."""
