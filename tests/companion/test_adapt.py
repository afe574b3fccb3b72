"""``uav-vlc adapt``: what it refuses (one line each), what it skips and says, what it
writes; ``demo --sorties``' plumbing. The adaptation function itself is the learning
side's (vlc.alloc.adapt); here a stand-in that records what it was given stands in for it
where the test is about the flight side."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path
from typing import ClassVar

import pytest

from companion import adapt as adapt_mod
from companion.cli import main
from companion.transitions import read_transitions

from .flights import fly

MODELS = Path(__file__).resolve().parents[2] / "vlc" / "models"
P_PT = MODELS / "meta-sac_physical_n10_k4.pt"
P_NPZ = P_PT.with_suffix(".npz")


class StandIn:
    """Records the call; ``save`` writes the policy unchanged (a .pt and its .npz twin)."""

    calls: ClassVar[list[tuple[str, list, dict]]] = []

    def __init__(self, path: str, sorties: list, **kw) -> None:  # the _Adapter interface
        StandIn.calls.append((path, sorties, kw))
        self.path = Path(path)

    def save(self, out) -> None:
        out = Path(out)
        shutil.copyfile(self.path, out.with_suffix(".pt"))
        shutil.copyfile(self.path.with_suffix(".npz"), out.with_suffix(".npz"))


@pytest.fixture
def stand_in(monkeypatch):
    StandIn.calls = []
    monkeypatch.setattr(adapt_mod, "adaptation_function", lambda: StandIn)
    return StandIn


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _folder(tmp_path: Path, name: str, *, sha=None, n_leds=10, slots=None, extra: str = "") -> Path:
    d = tmp_path / name
    d.mkdir()
    head = {"kind": "header", "format": "uav-vlc-transitions", "version": 1,
            "policy": {"name": "meta-sac", "path": str(P_NPZ), "sha256": sha or _sha(P_NPZ)},
            "profile": "physical", "n_leds": n_leds, "n_users": 4, "n_slots": 60, "task_seed": 0, "csi_draw": 0}
    lines = [head] + (slots if slots is not None else [
        {"kind": "slot", "slot": k, "policy_input": [0.1] * 5, "action_raw": [0.2] * 3, "p_prop_measured_w": 160.0,
         "rates_bit_s_hz": [1.0] * 4, "violation": [0.0] * 9, "feasible": True} for k in range(3)])
    (d / "transitions.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines) + extra)
    return d


def _err(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("uav-vlc adapt: "), err
    return err


def test_adapt_refuses_what_it_cannot_use_in_one_line(tmp_path, capsys, stand_in) -> None:
    q = str(tmp_path / "q.pt")
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "no transitions.jsonl" in _err(capsys, ["adapt", str(empty), "--policy", str(P_PT), "--out", q])
    other = _folder(tmp_path, "other", sha="0" * 64)
    assert "another policy" in _err(capsys, ["adapt", str(other), "--policy", str(P_PT), "--out", q])
    nk = _folder(tmp_path, "nk", n_leds=20)
    assert "N=20" in _err(capsys, ["adapt", str(nk), "--policy", str(P_PT), "--out", q])
    fb = _folder(tmp_path, "fallback", slots=[{"kind": "slot", "slot": 0, "policy_input": None, "action_raw": None,
                                                "fallback": "overrun"}])
    assert "no transitions to learn from" in _err(capsys, ["adapt", str(fb), "--policy", str(P_PT), "--out", q])
    head_gone = tmp_path / "broken"
    head_gone.mkdir()
    (head_gone / "transitions.jsonl").write_text('{"kind": "hea')
    assert "no header" in _err(capsys, ["adapt", str(head_gone), "--policy", str(P_PT), "--out", q])
    good = _folder(tmp_path, "good")
    assert "is the policy being adapted" in _err(capsys, ["adapt", str(good), "--policy", str(P_PT), "--out",
                                                          str(P_NPZ), "--force"])
    (tmp_path / "q.npz").write_text("old")
    assert "exists (--force replaces it)" in _err(capsys, ["adapt", str(good), "--policy", str(P_PT), "--out", q])
    assert (tmp_path / "q.npz").read_text() == "old" and not stand_in.calls  # nothing written, nothing adapted
    assert "no such file" in _err(capsys, ["adapt", str(good), "--policy", str(tmp_path / "none.pt"), "--out", q])


def test_a_damaged_journal_is_refused_or_skipped_in_one_line_never_a_traceback(tmp_path, capsys, stand_in) -> None:
    q = str(tmp_path / "q.pt")
    d = _folder(tmp_path, "template")
    lines = (d / "transitions.jsonl").read_text().splitlines()
    head = json.loads(lines[0])
    for i, (key, bad) in enumerate([("n_slots", "abc"), ("n_slots", None), ("n_slots", 10**30), ("n_slots", -1),
                                    ("n_users", [4]), ("n_leds", 10.5), ("policy", "x"), ("profile", 3),
                                    ("slot_s", float("inf"))]):
        f = tmp_path / f"h{i}"
        f.mkdir()
        (f / "transitions.jsonl").write_text("\n".join([json.dumps({**head, key: bad}), *lines[1:]]) + "\n")
        err = _err(capsys, ["adapt", str(f), "--policy", str(P_PT), "--out", q])
        assert f"damaged header: {key} " in err, err
    # slot lines with absurd values are skipped and counted; when nothing is left, one line says why
    slots = [json.loads(x) for x in lines[1:]]
    wild = [{**slots[0], "p_prop_measured_w": 1e300}, {**slots[1], "p_prop_measured_w": "x"},
            {**slots[2], "violation": None, "feasible": "yes"}]
    f = _folder(tmp_path, "wild", slots=wild)
    assert "3 damaged lines skipped" in _err(capsys, ["adapt", str(f), "--policy", str(P_PT), "--out", q])
    # an unmeasured slot is passed as measured-unknown (null), for the adaptation to leave out
    f = _folder(tmp_path, "unmeasured", slots=[{**slots[0], "p_prop_measured_w": None}, *slots[1:]])
    assert main(["adapt", str(f), "--policy", str(P_PT), "--out", q]) == 0
    assert "1 slot without measured power (left out of the adaptation" in capsys.readouterr().out
    (_, sorties, _), = stand_in.calls
    assert sorties[0][0]["p_prop_measured_w"] is None and "p_prop_source" not in sorties[0][0]


def test_adapt_skips_corrupt_lines_says_so_and_records_its_sources(tmp_path, capsys, stand_in) -> None:
    d = _folder(tmp_path, "s1", extra='{"kind": "slot", "slot": 3, "policy_in')  # torn by kill -9
    (tmp_path / "q.pt").write_text("old")
    assert main(["adapt", str(d), "--policy", str(P_PT), "--out", str(tmp_path / "q.pt"), "--force",
                 "--steps", "3", "--seed", "7"]) == 0
    out = capsys.readouterr().out
    assert "1 corrupt line of transitions.jsonl skipped" in out and "3 transitions" in out
    (path, sorties, kw), = stand_in.calls
    assert path == str(P_PT) and kw["steps"] == 3 and kw["seed"] == 7 and kw["params"].led.n_leds == 10
    assert [s["slot"] for s in sorties[0]] == [0, 1, 2] and sorties[0][0]["next_policy_input"] == [0.1] * 5
    assert _sha(tmp_path / "q.pt") == _sha(P_PT) and (tmp_path / "q.npz").is_file()  # P itself untouched
    rec = json.loads((tmp_path / "q.adapt.json").read_text())
    assert rec["policy"]["sha256"] == _sha(P_PT) and rec["sorties"][0]["corrupt_lines"] == 1
    assert rec["sorties"][0]["transitions_sha256"] == _sha(d / "transitions.jsonl")


def test_adapt_without_torch_says_which_extra(tmp_path, capsys, monkeypatch) -> None:
    def no_torch():
        raise ModuleNotFoundError("No module named 'torch'", name="torch")

    monkeypatch.setattr(adapt_mod, "adaptation_function", no_torch)
    d = _folder(tmp_path, "s1")
    assert main(["adapt", str(d), "--policy", str(P_PT), "--out", str(tmp_path / "q.pt")]) == 2
    assert capsys.readouterr().err == ("uav-vlc adapt: needs torch, which is not installed "
                                       "(pip install 'uav-vlc[train]')\n")


async def test_a_flown_sortie_is_what_adapt_reads(tmp_path, capsys, stand_in) -> None:
    # the committed physical Meta-SAC flies (its .npz, no torch) and records its own input and action
    out = tmp_path / "flight"
    out.mkdir()
    result, comp, _ = await fly(out, slots=4, policy="meta-sac")
    assert result.ok, result.summary.get("abort_reason")
    head, slots, bad = read_transitions(out / "transitions.jsonl")
    assert bad == 0 and len(slots) == 4 and head["policy"]["sha256"] == _sha(P_NPZ)
    assert head["policy"]["source_sha256"] == _sha(P_PT)  # the .pt the flown .npz was made from
    pol = comp.allocator
    for s in slots:
        assert len(s["policy_input"]) == pol.net.n_obs and len(s["action_raw"]) == pol.net.n_act
        assert s["p_prop_measured_w"] is not None and s["p_battery_samples"] >= 9
    assert main(["adapt", str(out), "--policy", str(P_PT), "--out", str(tmp_path / "q.pt")]) == 0
    (_, sorties, _), = stand_in.calls
    assert len(sorties[0]) == 4 and sorties[0][0]["next_policy_input"] == slots[1]["policy_input"]


def test_demo_two_sorties_fly_the_same_conditions_with_the_adapted_policy(tmp_path, capsys, stand_in) -> None:
    out = tmp_path / "two"
    code = main(["demo", "--sorties", "2", "--field-seed", "3", "--slots", "4", "--policy", "meta-sac",
                 "--no-plots", "--quiet", "--out", str(out)])
    rows = json.loads((out / "sorties.json").read_text())
    # both missions flown to the end; in task 3's gusts a landing may end beyond the 1 m
    # home tolerance (exit 1 for that sortie) without ending the series
    assert [r["mission_complete"] for r in rows] == [True, True], capsys.readouterr()
    assert code == max(r["exit"] for r in rows)
    h1, s1, _ = read_transitions(out / "sortie-1" / "transitions.jsonl")
    h2, s2, _ = read_transitions(out / "sortie-2" / "transitions.jsonl")
    assert h1["field_conditions"] == h2["field_conditions"] and h1["field_conditions"]["seed"] == 3
    assert (h1["task_seed"], h1["csi_draw"], h2["csi_draw"]) == (0, 0, 1)
    assert h1["policy"]["path"] == str(P_NPZ) and h2["policy"]["path"] == str(out / "adapted-1.npz")
    (path, sorties, kw), = stand_in.calls  # adapted once, from sortie 1, starting from P's .pt
    assert path == str(P_PT) and len(sorties) == 1 and len(sorties[0]) == 4 and kw["steps"] == 5
    assert (out / "sortie-1" / "field.json").read_text() == (out / "sortie-2" / "field.json").read_text()
    assert [r["sortie"] for r in rows] == [1, 2] and rows[1]["p_battery_change"] is not None
    assert all(r["p_battery_slots"] == 4 for r in rows)
    # fresh CSI draws, the same users: the estimates differ, the true gains' users do not
    assert s1[0]["policy_input"] != s2[0]["policy_input"]


async def test_the_learning_sides_adaptation_writes_a_policy_the_companion_flies(tmp_path, capsys) -> None:
    # the real vlc.alloc.adapt (torch): the physical Meta-SAC has no context, so 3 SAC
    # updates fine-tune it on the sortie's transitions; the .npz it writes then flies
    import numpy as np

    from vlc.alloc.npz import read_npz

    first = tmp_path / "sortie-1"
    first.mkdir()
    result, _, _ = await fly(first, slots=4, policy="meta-sac")
    assert result.ok
    q = tmp_path / "q.pt"
    assert main(["adapt", str(first), "--policy", str(P_PT), "--out", str(q), "--steps", "3"]) == 0
    capsys.readouterr()
    _, w0 = read_npz(P_NPZ)
    meta, w1 = read_npz(q.with_suffix(".npz"))
    assert meta["source_sha256"] == _sha(q) and set(w0) == set(w1)
    assert any(not np.array_equal(w0[k], w1[k]) for k in w0)  # the updates moved the actor
    second = tmp_path / "sortie-2"
    second.mkdir()
    result, _, _ = await fly(second, slots=3, policy=str(q.with_suffix(".npz")))
    assert result.ok, result.summary.get("abort_reason")
    head, slots, _ = read_transitions(second / "transitions.jsonl")
    assert head["policy"]["sha256"] == _sha(q.with_suffix(".npz")) and head["policy"]["source_sha256"] == _sha(q)
    assert all(s["action_raw"] is not None for s in slots)
