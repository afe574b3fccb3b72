"""Which records of a flight's journals ``uav-vlc analyze`` can use.

A journal may have been written by an older version, cut by a crash, edited by hand or
forged: every field the analysis reads is checked for its kind (a whole slot number in
range, a finite number or null, a flag, a list of finite numbers), and a record that fails
is skipped and counted, with its position and the bad field named (``line 4: slot = inf``,
``line 7: slot = null``, ``line 9: torn (the file ends inside it)``); the good records are
still analysed. Fields not listed here are kept as they are.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable
from typing import Any

#: slot-record fields ``analyze`` reads, by kind (others are kept as they are)
_REQUIRED = ("slot", "x_m", "y_m", "z_m")
_INDEX = ("slot", "slots_left", "n_active", "tel_samples")  # whole numbers in 0 .. _MAX_INDEX
_MAX_INDEX = 10_000_000  # no flight has more slots (a record claiming more would hang the count)
_POSITION = ("x_m", "y_m", "z_m")  # finite
# finite, or missing: null (the journal's NaN) or NaN (Parquet's), as the companion writes
# a value it has not got (no plan in the last slot); never an infinity
_NUMBER = ("t_s", "wall_unix_s", "vx_m_s", "vy_m_s", "vz_m_s", "decision_ms", "planner_ms", "i_dc_a",
           "battery_pct", "sum_rate_bit_s_hz", "p_led_w", "p_cir_w", "p_prop_w", "p_tot_w", "ee_bit_j_hz",
           "max_speed_m_s", "max_accel_m_s2")
_FLAG = ("feasible", "in_box", "interrupted")  # true / false / null
_NUMBERS = ("rates_bit_s_hz", "user_pos_m", "violation")  # lists of such numbers


def _show(v: Any) -> str:
    text = "null" if v is None else json.dumps(v) if isinstance(v, str) else repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def finite(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _number_or_missing(v: Any) -> bool:
    return v is None or finite(v) or (isinstance(v, float) and math.isnan(v))


def slot_problem(r: dict[str, Any]) -> str:
    """'' for a slot record ``analyze`` can use, else what is wrong with it (naming the
    field and its value: ``slot = inf``, ``slot = null``, ``x_m = "12"``)."""
    for k in _REQUIRED:
        if k not in r:
            return f"no {k}"
    for k in _INDEX:
        v = r.get(k, 0)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                or v != int(v) or not 0 <= v <= _MAX_INDEX:
            return f"{k} = {_show(v)}"
    for k in _POSITION:
        if not finite(r[k]):
            return f"{k} = {_show(r[k])}"
    for k in _NUMBER:
        if not _number_or_missing(r.get(k)):
            return f"{k} = {_show(r.get(k))}"
    for k in _FLAG:
        v = r.get(k)
        if v is not None and not isinstance(v, bool):
            return f"{k} = {_show(v)}"
    for k in _NUMBERS:
        v = r.get(k)
        if v is None:
            continue
        if not isinstance(v, list) or not all(_number_or_missing(x) for x in v):
            return f"{k} = {_show(v)}"
    up = r.get("user_pos_m")
    if up is not None and len(up) % 3:
        return f"user_pos_m has {len(up)} values (3 per user)"
    return ""


def event_problem(e: dict[str, Any]) -> str:
    """'' for an event ``analyze`` can use, else what is wrong with it."""
    kind = e.get("event")
    if not isinstance(kind, str):
        return f"event = {_show(kind)}"
    if kind == "landed" and e.get("home_error_m") is not None and not finite(e["home_error_m"]):
        return f"home_error_m = {_show(e['home_error_m'])}"
    if kind == "start":
        sp = e.get("speedup")
        if sp is not None and not (finite(sp) and sp > 0):
            return f"speedup = {_show(sp)}"
        if e.get("lockstep") is not None and not isinstance(e["lockstep"], bool):
            return f"lockstep = {_show(e['lockstep'])}"
    return ""


class Skipped:
    """The records of one file ``analyze`` could not use: counted, the first few named."""

    SHOWN = 3

    def __init__(self, name: str) -> None:
        self.name = name
        self.count = 0
        self.examples: list[str] = []

    def add(self, where: str, why: str) -> None:
        self.count += 1
        if len(self.examples) < self.SHOWN:
            self.examples.append(f"{where}: {why}")

    def line(self) -> str:
        more = f", +{self.count - len(self.examples)} more" if self.count > len(self.examples) else ""
        return (f"{self.name}: {self.count} bad record{'s' if self.count != 1 else ''} skipped "
                f"({'; '.join(self.examples)}{more})")

    def as_dict(self) -> dict[str, Any]:
        return {"count": self.count, "first": list(self.examples)}


def checked(rows: Iterable[tuple[int, dict[str, Any] | None, str]], name: str,
            problem: Callable[[dict[str, Any]], str], skipped: dict[str, Skipped],
            where: str = "line") -> list[dict[str, Any]]:
    """The usable records of ``rows`` (``(position, record or None, why)``); the others
    counted in ``skipped[name]``."""
    sk = Skipped(name)
    good: list[dict[str, Any]] = []
    for i, rec, why in rows:
        why = why or ("no record" if rec is None else problem(rec))
        if why or rec is None:
            sk.add(f"{where} {i}", why)
        else:
            good.append(rec)
    if sk.count:
        skipped[name] = sk
    return good
