"""After the landing the companion does not replay its flight into its own log (issue 21,
row 15): before, `fly` re-read its tlog for the plots' track and every autopilot message
went through `VehicleState` again, so the process log showed `mode STABILIZE -> GUIDED`,
`Arming motors` after "Disarming", a re-arm that never happened. Each mode change and each
autopilot text of a real mock flight is in the log exactly as often as the autopilot sent
it, as seen by an independent ground station on a second link."""

from __future__ import annotations

import itertools
import json
import logging
import re
from collections import Counter

import pytest

from companion.analyze import analyze
from companion.vehicle import ARDUPILOT

from .fly_process import fly_process

pytestmark = pytest.mark.integration

_MODE = re.compile(r"companion\.vehicle: mode (\S+) -> (\S+)$")
_TEXT = re.compile(r"companion\.vehicle: autopilot: (.*)$")


def _transitions(modes: list[int]) -> list[tuple[str, str]]:
    out = []
    for a, b in itertools.pairwise(modes):
        if ARDUPILOT.mode_key(a) != ARDUPILOT.mode_key(b):
            out.append((ARDUPILOT.mode_name(a), ARDUPILOT.mode_name(b)))
    return out


@pytest.mark.timeout(150)
async def test_the_log_after_a_flight_holds_each_autopilot_message_once(tmp_path, caplog):
    log_file = tmp_path / "fly.log"
    async with fly_process(tmp_path, "ardupilot", slots=4, plots=True, verbose=True, log_to=log_file) as f:
        code = await f.wait_exit(120)
        gcs_modes = list(f.gcs.modes)
        gcs_texts = Counter(t.rstrip("\x00") for t in f.gcs.state.statustext)
        out = f.out
    text = log_file.read_text(errors="replace")
    assert code == 0, text[-3000:]
    assert not f.gcs.state.armed  # the vehicle, from its own heartbeat: disarmed
    lines = text.splitlines()
    modes = [m.groups() for m in map(_MODE.search, lines) if m]
    texts = Counter(m.group(1) for m in map(_TEXT.search, lines) if m)
    # the ground station saw the flight from before the companion's start to after its end
    assert modes == _transitions(gcs_modes), (modes, _transitions(gcs_modes))
    assert ("STABILIZE", "GUIDED") in modes and modes.count(("STABILIZE", "GUIDED")) == 1
    assert texts["Arming motors"] == gcs_texts["Arming motors"] == 1, (texts, gcs_texts)
    assert all(texts[t] <= gcs_texts[t] for t in texts), (texts, gcs_texts)
    # nothing of the vehicle's is logged after the flight's end (the landing, disarmed)
    end = max(i for i, x in enumerate(lines) if "stage land -> " in x)
    assert not [x for x in lines[end + 1:] if "companion.vehicle:" in x], lines[end + 1:]
    # events.jsonl: each event once (no record repeated, one start, one landing)
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    assert len({json.dumps(e, sort_keys=True) for e in events}) == len(events)
    kinds = Counter(e["event"] for e in events)
    assert kinds["start"] == 1 and kinds["landed"] == 1, kinds
    # and `uav-vlc analyze` re-reads the tlog silently too (its replay logs nothing)
    caplog.clear()
    with caplog.at_level(logging.DEBUG):
        s = analyze(out, plots=False)
    assert s["tlog"]["modes"][:2] == ["STABILIZE", "GUIDED"]
    assert not [r for r in caplog.records if r.name.startswith("companion.vehicle")], caplog.text[-2000:]
