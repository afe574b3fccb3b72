"""docs/real-sitl.md's "Run it by hand" parameter file is the one the tests fly the real SITL
with (tests/companion/safety_harness.py ARDUPILOT_PARAMS), and the companion accepts it
(issue 21, row 14: before, it lacked WPNAV_ACCEL 350 and PSC_ANGLE_MAX 25 and was refused)."""

from __future__ import annotations

import asyncio
import re
from pathlib import Path

from .flights import fly
from .safety_harness import ARDUPILOT_PARAMS

DOC = Path(__file__).resolve().parents[2] / "docs" / "real-sitl.md"


def doc_params() -> dict[str, float]:
    """The NAME VALUE lines of the printf that writes uavvlc.parm in docs/real-sitl.md."""
    m = re.search(r"printf '([^']*)' > uavvlc\.parm", DOC.read_text())
    assert m, "no uavvlc.parm printf in docs/real-sitl.md"
    out = {}
    for line in m.group(1).split("\\n"):
        if line.strip():
            name, value = line.split()
            out[name] = float(value)
    return out


def test_the_documented_parameter_file_is_the_tested_one():
    assert doc_params() == {k: float(v) for k, v in ARDUPILOT_PARAMS.items()}


async def test_the_companion_accepts_the_documented_parameters(tmp_path):
    # the mock with exactly these values on top of its ArduCopter defaults (as the SITL with
    # copter.parm plus the file), the parameter check refusing as in the field
    args = [a for k, v in doc_params().items() for a in ("--param", f"{k}={v:g}")]

    async def stop_when_read(comp, _gcs):
        while comp.autopilot_params is None:
            await asyncio.sleep(0.02)
        comp.request_stop("test")

    result, comp, _ = await fly(tmp_path, flavor="ardupilot", slots=2, mock_args=args, motion_presets=False,
                                cfg={"safety": {"param_check": "refuse"}}, during=stop_when_read)
    rep = comp.autopilot_params
    assert rep.problems == [] and rep.refused == [], rep.problems + rep.refused
    assert result.stop_reason == "test"  # the start-up went past the check
    assert not comp.state.armed  # (stopped before arming: the vehicle's own heartbeat)
