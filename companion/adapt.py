"""``uav-vlc adapt FLIGHT_DIR... --policy P --out Q``: adapt a policy from flown sorties.

Reads each flight folder's transition journal (``transitions.jsonl``, companion/transitions.py),
refuses with one line what it cannot use (no journal, a journal of another policy or of
other N / K / profile than P's, no slot the policy itself decided), skips and counts
corrupt lines (and says so), then calls the learning side's adaptation function
(``vlc.alloc.adapt.adapt_policy``, which needs torch: the ``[train]`` extra) and writes
``Q.pt`` with its torch-free ``Q.npz`` twin, plus ``Q.adapt.json``: what it adapted from
(each sortie's folder, journal checksum, slots used), the steps and the seed. It never
writes over P (or P's twin), and over an existing Q only with ``--force``.
``uav-vlc fly`` / ``demo --policy Q.npz`` then fly it without torch.
"""

from __future__ import annotations

import argparse
import hashlib
import inspect
import json
import logging
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.transitions import FILE, TransitionError, read_transitions

log = logging.getLogger(__name__)

FORMAT = "uav-vlc-adaptation"
DEFAULT_STEPS = 5


class AdaptError(ValueError):
    """Something ``adapt`` cannot use (one line naming it)."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from companion.cli import count

    p.add_argument("flights", nargs="+", metavar="FLIGHT_DIR", help="flight folders (each with transitions.jsonl)")
    p.add_argument("--policy", required=True, metavar="P", help="the policy the sorties flew (.pt, or a .npz beside its .pt)")
    p.add_argument("--out", required=True, metavar="Q", help="the adapted policy: writes Q.pt and its Q.npz twin")
    p.add_argument("--steps", type=count(1), default=DEFAULT_STEPS, metavar="K",
                   help=f"adaptation updates (default {DEFAULT_STEPS})")
    p.add_argument("--seed", type=int, default=0, help="seed of the updates (default 0)")
    p.add_argument("--force", action="store_true", help="replace an existing Q (never P)")


@dataclass
class Sortie:
    """One flown sortie's journal, checked against the policy."""

    folder: Path
    head: dict[str, Any]
    slots: list[dict[str, Any]]
    corrupt: int
    journal_sha256: str
    decided: int = 0  # slots the policy itself decided (policy input and raw action)
    notes: list[str] = field(default_factory=list)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def policy_files(policy: Path) -> tuple[Path, Path]:
    """(the .pt, the .npz twin) of a policy path given as either."""
    if policy.suffix not in (".pt", ".npz"):
        raise AdaptError(f"--policy {policy}: expected a .pt or .npz policy file")
    return policy.with_suffix(".pt"), policy.with_suffix(".npz")


def policy_identity(policy: Path) -> tuple[set[str], dict[str, Any]]:
    """(checksums a journal may name for this policy, its header: algo, N, K, profile), without torch."""
    from vlc.alloc.npz import NumpyError, read_npz

    pt, npz = policy_files(policy)
    if not policy.is_file():
        raise AdaptError(f"--policy {policy}: no such file")
    ids = {_sha(p) for p in (pt, npz) if p.is_file()}
    meta: dict[str, Any] = {}
    if npz.is_file():
        try:
            meta, _ = read_npz(npz)
        except (NumpyError, OSError, ValueError) as exc:
            raise AdaptError(f"--policy {policy}: its twin {npz.name} is not a policy ({exc})") from None
        if meta.get("source_sha256"):
            ids.add(str(meta["source_sha256"]))
    return ids, meta


def load_sortie(folder: Path, ids: set[str], meta: dict[str, Any], policy: Path) -> Sortie:
    """One flight folder's journal, or :class:`AdaptError` saying why it cannot be used."""
    j = folder / FILE
    if not folder.is_dir():
        raise AdaptError(f"{folder}: not a flight folder")
    if not j.is_file():
        raise AdaptError(f"{folder}: no {FILE} (a flight folder of an older companion, or not one)")
    try:
        head, slots, bad = read_transitions(j)
    except TransitionError as exc:
        raise AdaptError(str(exc)) from None
    pol = head.get("policy") or {}
    flown = {pol.get("sha256"), pol.get("source_sha256")} - {None}
    if not flown & ids:
        raise AdaptError(f"{folder}: flown with another policy ({pol.get('name')}, {pol.get('path')}), not {policy}")
    if meta:
        mine = (meta.get("n_leds"), meta.get("n_users"), (meta.get("params") or {}).get("name"))
        theirs = (head.get("n_leds"), head.get("n_users"), head.get("profile"))
        if mine != theirs:
            raise AdaptError(f"{folder}: flown with N={theirs[0]}, K={theirs[1]}, profile {theirs[2]}; "
                             f"{policy.name} is for N={mine[0]}, K={mine[1]}, profile {mine[2]}")
    s = Sortie(folder, head, slots, bad, _sha(j))
    s.decided = sum(1 for x in slots if x.get("policy_input") is not None and x.get("action_raw") is not None)
    if not s.decided:
        why = (f"{bad} damaged line{'s' if bad != 1 else ''} skipped" if bad and not slots
               else "none decided by the policy itself: fallbacks or a rule-based allocator")
        raise AdaptError(f"{folder}: no transitions to learn from ({len(slots)} slots, {why})")
    if bad:
        s.notes.append(f"{folder}: {bad} corrupt line{'s' if bad != 1 else ''} of {FILE} skipped")
    unmeasured = sum(1 for x in slots if x.get("p_prop_measured_w") is None and x.get("policy_input") is not None)
    if unmeasured:
        s.notes.append(f"{folder}: {unmeasured} slot{'s' if unmeasured != 1 else ''} without measured power "
                       f"(left out of the adaptation: the model's power would hide what the vehicle drew)")
    return s


def output_paths(out: Path, policy: Path, force: bool) -> tuple[Path, Path]:
    if out.suffix not in (".pt", ".npz", ""):
        raise AdaptError(f"--out {out}: expected a name ending in .pt (its .npz twin is written beside it)")
    q_pt, q_npz = out.with_suffix(".pt"), out.with_suffix(".npz")
    p_files = {p.resolve() for p in policy_files(policy)}
    if {q_pt.resolve(), q_npz.resolve()} & p_files:
        raise AdaptError(f"--out {out}: that is the policy being adapted ({policy}); choose another name")
    if not force:
        for q in (q_pt, q_npz):
            if q.exists():
                raise AdaptError(f"--out {out}: {q} exists (--force replaces it)")
    if not q_pt.parent.is_dir():
        raise AdaptError(f"--out {out}: no such directory {q_pt.parent}")
    return q_pt, q_npz


class _Adapter:
    """The learning side's adaptation (``vlc.alloc.adapt``: ``adapt_policy`` and
    ``save_adapted``, contract section 4) behind one call: ``adapter(P, sorties, steps=,
    seed=, params=)`` returns an object with ``save(path)``."""

    def __init__(self, path: str, sorties: list[list[dict[str, Any]]], *, steps: int, seed: int,
                 params: Any = None) -> None:
        import torch  # noqa: F401 - the [train] extra; missing: ModuleNotFoundError("torch")

        from vlc.alloc import adapt as learning

        self._save = learning.save_adapted
        try:
            self.policy = learning.adapt_policy(path, sorties, steps=steps, seed=seed, params=params)
        except learning.AdaptError as exc:
            raise AdaptError(str(exc)) from None

    def save(self, path: Path) -> None:
        self._save(self.policy, path)


def adaptation_function() -> Any:
    """The learning side's adaptation (imports torch: a missing torch propagates as
    ModuleNotFoundError, which the command line turns into the extra's one line)."""
    try:
        import vlc.alloc.adapt  # noqa: F401
    except ModuleNotFoundError as exc:
        if exc.name == "vlc.alloc.adapt":
            raise AdaptError("this build has no adaptation function (vlc.alloc.adapt)") from None
        raise
    return _Adapter


def records_for_adaptation(s: Sortie) -> list[dict[str, Any]]:
    """The sortie's slot lines as the adaptation function takes them (contract section 4):
    a slot the battery did not measure keeps ``p_prop_measured_w: null``, which the
    adaptation drops (the model's power in its place would hide the hidden payload)."""
    return [dict(x) for x in s.slots]


def flight_params(head: dict[str, Any]) -> Any:
    """The ``vlc`` parameters the sortie flew with (profile, N, K, L from its header)."""
    from vlc.params import profile

    p = profile(str(head.get("profile")))
    return p.with_(led={"n_leds": int(head["n_leds"])}, comm={"n_users": int(head["n_users"])},
                   flight={"n_slots": int(head["n_slots"])})


def adapt_flights(flights: list[str | Path], policy: str | Path, out: str | Path, *, steps: int = DEFAULT_STEPS,
                  seed: int = 0, force: bool = False, say: Any = None) -> dict[str, Any]:
    """Check the sorties, adapt ``policy`` from them, write Q.pt, Q.npz and Q.adapt.json;
    returns the record (Q.adapt.json's content). ``say(line)``: progress lines."""
    say = say or (lambda line: None)
    policy = Path(policy)
    ids, meta = policy_identity(policy)
    q_pt, q_npz = output_paths(Path(out), policy, force)
    sorties = [load_sortie(Path(f), ids, meta, policy) for f in flights]
    for s in sorties:
        for n in s.notes:
            say(n)
    adapt_policy = adaptation_function()
    pt, _ = policy_files(policy)
    source = pt if pt.is_file() else policy
    n_tr = sum(s.decided for s in sorties)
    say(f"adapting {source} from {len(sorties)} sortie{'s' if len(sorties) != 1 else ''} "
        f"({n_tr} transitions), {steps} update{'s' if steps != 1 else ''}, seed {seed}")
    t0 = time.monotonic()
    kw: dict[str, Any] = {"steps": steps, "seed": seed, "params": flight_params(sorties[0].head)}
    if "progress" in inspect.signature(adapt_policy).parameters:
        kw["progress"] = lambda k, n: say(f"  update {k}/{n}")
    adapted = adapt_policy(str(source), [records_for_adaptation(s) for s in sorties], **kw)
    tmp = q_pt.with_name(f".{q_pt.stem}.{os.getpid()}.tmp.pt")
    try:
        adapted.save(tmp)
        tmp.replace(q_pt)
        tmp.with_suffix(".npz").replace(q_npz)
    finally:
        for t in (tmp, tmp.with_suffix(".npz")):
            t.unlink(missing_ok=True)
    record = {"format": FORMAT, "version": 1, "policy": {"path": str(source), "sha256": _sha(source)},
              "out": {"pt": str(q_pt), "npz": str(q_npz), "sha256": _sha(q_pt)}, "steps": steps, "seed": seed,
              "sorties": [{"folder": str(s.folder), "transitions_sha256": s.journal_sha256, "slots": len(s.slots),
                           "decided_by_policy": s.decided, "corrupt_lines": s.corrupt,
                           "task_seed": s.head.get("task_seed"), "csi_draw": s.head.get("csi_draw")}
                          for s in sorties],
              "wall_s": round(time.monotonic() - t0, 2), "argv": sys.argv[1:]}
    q_pt.with_suffix(".adapt.json").write_text(json.dumps(record, indent=2) + "\n")
    say(f"wrote {q_pt} and {q_npz.name} ({record['wall_s']:.1f} s); what it adapted from: "
        f"{q_pt.with_suffix('.adapt.json').name}")
    return record


def run(args: argparse.Namespace) -> int:
    try:
        adapt_flights(args.flights, args.policy, args.out, steps=args.steps, seed=args.seed, force=args.force,
                      say=lambda line: print(line, flush=True))
    except AdaptError as exc:
        print(f"uav-vlc adapt: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"uav-vlc adapt: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    return 0
