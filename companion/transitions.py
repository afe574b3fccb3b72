"""The transition journal: what adapting a policy from a flown sortie needs, one slot a line.

``transitions.jsonl`` in the flight folder, a JSON-lines journal like ``slots.jsonl``
(appended and flushed every slot, so ``kill -9`` loses at most the slot in flight; a torn
last line is skipped by the reader). Its first line is the header::

    {"kind": "header", "format": "uav-vlc-transitions", "version": 1,
     "policy": {"name", "algo", "path", "sha256", "action_mode", "profile", "n_leds", "n_users"},
     "profile", "n_leds", "n_users", "n_slots", "slot_s", "task_seed", "csi_draw",
     "field_conditions": {... vlc.field.FieldConditions.to_dict()} | null,
     "avionics_power_w", "flavor"}

then one line per flown slot (``kind: "slot"``, units in the names): ``slot``, ``t_s``,
``slots_left``, ``policy_input`` [O] and ``action_raw`` [D] (the policy's own input and raw
action, ``vlc.alloc.types.Allocation``; null on a slot a fallback decided, whose
``fallback`` gives the reason), ``allocator``, the measured power (``p_battery_w`` = mean
voltage x current of the autopilot's battery telemetry over the slot, ``p_battery_samples``,
``p_battery_source``, ``p_battery_coverage``, ``p_battery_reason``; ``p_tot_measured_w`` =
p_battery_w - avionics; ``p_prop_measured_w`` = that minus the model's ``p_led_w`` and
``p_cir_w``), the model's ``p_prop_w``, ``p_led_w``, ``p_cir_w``, ``p_tot_w``,
``rates_bit_s_hz`` [K], ``sum_rate_bit_s_hz``, ``feasible``, ``violation`` [9],
``wind_estimate_m_s`` (east, north, or null), ``vel_m_s`` (the mean ENU velocity over the
slot from the vehicle's telemetry), ``interrupted`` and ``done`` (the mission's last slot). The next observation of slot l is slot l + 1's ``policy_input``
(docs/companion.md); :func:`read_transitions` pairs them (``next_policy_input``).

Writing never stops the flight (a full disk: the journal stops and says so once, like
the others, ``records.Journal``). Nothing here imports torch: the flight install records.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from companion.records import Journal

log = logging.getLogger(__name__)

FORMAT = "uav-vlc-transitions"
VERSION = 1
FILE = "transitions.jsonl"


def policy_info(allocator: Any, params: Any) -> dict[str, Any]:
    """What the header says about the policy that flew (``sha256`` of its file, when it has one)."""
    meta = getattr(allocator, "meta", None) or {}
    path = meta.get("path") if isinstance(meta, dict) else None
    info: dict[str, Any] = {"name": getattr(allocator, "name", "?"), "algo": getattr(allocator, "algo", None),
                            "path": path, "sha256": None, "action_mode": getattr(allocator, "action_mode", None),
                            "profile": params.name, "n_leds": params.led.n_leds, "n_users": params.comm.n_users}
    if path:
        try:
            info["sha256"] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
        except OSError as exc:
            log.warning("policy file %s not readable for its checksum: %s", path, exc)
        if str(path).endswith(".npz"):  # the .pt it was made from (vlc/alloc/npz.py)
            from vlc.alloc.npz import NumpyError, read_npz

            try:
                info["source_sha256"] = read_npz(Path(path))[0].get("source_sha256")
            except (NumpyError, OSError, ValueError):
                info["source_sha256"] = None
    return info


def header(allocator: Any, params: Any, *, task_seed: int | None, csi_draw: int, conditions: Any,
           flavor: str = "") -> dict[str, Any]:
    return {"kind": "header", "format": FORMAT, "version": VERSION, "policy": policy_info(allocator, params),
            "profile": params.name, "n_leds": params.led.n_leds, "n_users": params.comm.n_users,
            "n_slots": params.flight.n_slots, "slot_s": params.flight.slot_s, "task_seed": task_seed,
            "csi_draw": csi_draw, "field_conditions": None if conditions is None else conditions.to_dict(),
            "avionics_power_w": params.rotor.avionics_power_w, "flavor": flavor}


def flight_header(c: Any) -> dict[str, Any]:
    """The header of a :class:`~companion.mission.Companion`'s flight (its users say which
    task, CSI draw and field conditions; MQTT users: none)."""
    users = c.users
    task = getattr(users, "task", None)
    return header(c.allocator, c.params, task_seed=c.cfg.mission.seed if task is not None else None,
                  csi_draw=int(getattr(users, "csi_draw", 0)), conditions=getattr(users, "conditions", None),
                  flavor="")


def _vec(v: Any) -> list[float] | None:
    if v is None:
        return None
    a = np.asarray(v, dtype=float).ravel()
    return [float(x) for x in a]


def slot_line(rec: Any) -> dict[str, Any]:
    """One slot's line from its :class:`~companion.slot_record.SlotRecord` (filled at its end)."""
    sc = rec.score
    line: dict[str, Any] = {
        "kind": "slot", "slot": rec.slot, "t_s": round(rec.t_s, 4), "slots_left": rec.slots_left,
        "policy_input": _vec(rec.policy_input), "action_raw": _vec(rec.action_raw),
        "fallback": rec.fallback, "allocator": rec.allocator,
    }
    line.update(rec.measured())
    line.update({
        "p_prop_w": None if sc is None else sc.p_prop_w, "p_led_w": None if sc is None else sc.p_led_w,
        "p_cir_w": None if sc is None else sc.p_cir_w, "p_tot_w": None if sc is None else sc.p_tot_w,
        "rates_bit_s_hz": None if sc is None else list(sc.rates_bit_s_hz),
        "sum_rate_bit_s_hz": None if sc is None else sc.sum_rate_bit_s_hz,
        "feasible": None if sc is None else sc.feasible, "violation": None if sc is None else list(sc.violation),
        "wind_estimate_m_s": _vec(rec.wind_estimate_m_s),
        "vel_m_s": None if rec.kinematics is None else rec.kinematics.mean_vel_m_s,
        "interrupted": rec.interrupted,
        "done": rec.slots_left <= 1,
    })
    return line


class TransitionJournal:
    """``transitions.jsonl`` of one flight: the header at once, then a line per slot."""

    def __init__(self, path: str | Path, head: dict[str, Any]) -> None:
        self.journal = Journal(path)
        self.path = self.journal.path
        self.unwritable = 0
        self.journal.write(head)

    def write(self, rec: Any) -> None:
        """Never raises: a slot whose line cannot be built (a policy that returned something
        other than numbers) is left out of this journal, counted and said once; its record
        stays in slots.jsonl."""
        try:
            line = slot_line(rec)
        except (TypeError, ValueError, AttributeError, OverflowError) as exc:
            self.unwritable += 1
            if self.unwritable == 1:
                log.warning("%s: slot %s left out (%s: %s)", self.path.name, getattr(rec, "slot", "?"),
                            type(exc).__name__, str(exc)[:80])
            return
        self.journal.write(line)

    def close(self) -> None:
        self.journal.close()


class TransitionError(ValueError):
    """A transition journal that cannot be used (one line naming the file and why)."""


def read_transitions(path: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]], int]:
    """(header, slot lines in slot order, corrupt lines skipped) of one journal.

    A line that is not JSON (torn by a crash, damaged), not an object, or a slot line with
    wrong types or lengths is skipped and counted; a missing, unreadable or foreign header is
    a :class:`TransitionError`. Each slot line gets ``next_policy_input`` (the next slot's
    ``policy_input`` when that slot directly follows, else None)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise TransitionError(f"{p}: cannot read ({exc.strerror or exc})") from None
    head: dict[str, Any] | None = None
    slots: dict[int, dict[str, Any]] = {}
    bad = 0
    for raw in text.splitlines():
        raw = raw.strip()
        if not raw:
            continue
        try:
            d = json.loads(raw)
        except (json.JSONDecodeError, RecursionError, ValueError):
            bad += 1
            continue
        if not isinstance(d, dict):
            bad += 1
            continue
        if head is None:
            if d.get("kind") != "header":
                raise TransitionError(f"{p}: no header line (not a transition journal, or its start is damaged)")
            if d.get("format") != FORMAT:
                raise TransitionError(f"{p}: not a transition journal (format {d.get('format')!r})")
            if d.get("version") != VERSION:
                raise TransitionError(f"{p}: transition journal version {d.get('version')!r}, this "
                                      f"code reads version {VERSION}")
            problem = _head_problem(d)
            if problem:
                raise TransitionError(f"{p}: damaged header: {problem}")
            head = d
            continue
        if d.get("kind") != "slot" or not _slot_ok(d, head):
            bad += 1
            continue
        slots[int(d["slot"])] = d
    if head is None:
        raise TransitionError(f"{p}: no header line (empty or not a transition journal)")
    ordered = [slots[k] for k in sorted(slots)]
    for a, b in zip(ordered, [*ordered[1:], None], strict=False):
        a["next_policy_input"] = b["policy_input"] if b is not None and int(b["slot"]) == int(a["slot"]) + 1 else None
    return head, ordered, bad


#: header integers and their bounds (a journal the companion wrote is far inside them)
_HEAD_INTS = {"n_slots": 10**6, "n_leds": 10**4, "n_users": 10**3}
#: a slot's power [W] is within what the battery meter accepts at all: 100 V x 400 A
#: (``companion.battery``: frames above 100 V or 400 A are refused)
MAX_POWER_W = 100.0 * 400.0


def _head_problem(d: dict[str, Any]) -> str:
    """Why a header cannot be used ("" if it can): each value named with what it should be."""
    for key, top in _HEAD_INTS.items():
        v = d.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= top:
            return f"{key} {v!r} (an integer in [1, {top}])"
    for key in ("policy", "field_conditions"):
        if d.get(key) is not None and not isinstance(d.get(key), dict):
            return f"{key} {str(d.get(key))[:40]!r} (an object)"
    if not isinstance(d.get("profile"), str):
        return f"profile {str(d.get('profile'))[:40]!r} (a profile name)"
    for key in ("slot_s", "avionics_power_w"):
        v = d.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0):
            return f"{key} {v!r} (a finite number >= 0)"
    return ""


def _finite_list(v: Any, n: int | None = None) -> bool:
    return (isinstance(v, list) and (n is None or len(v) == n)
            and all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v))


def _slot_ok(d: dict[str, Any], head: dict[str, Any]) -> bool:
    s = d.get("slot")
    if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < head["n_slots"]:
        return False
    k = head["n_users"]
    for key in ("policy_input", "action_raw"):
        v = d.get(key)
        if v is not None and not (_finite_list(v) and len(v) > 0):
            return False
    if d.get("rates_bit_s_hz") is not None and not _finite_list(d["rates_bit_s_hz"], k):
        return False
    if d.get("violation") is not None and not _finite_list(d["violation"]):
        return False
    for key in ("p_battery_w", "p_prop_measured_w", "p_tot_measured_w", "p_led_w", "p_cir_w", "p_prop_w", "p_tot_w"):
        v = d.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)
                              or abs(v) > MAX_POWER_W):
            return False
    return d.get("feasible") is None or isinstance(d.get("feasible"), bool)
