"""The companion's own stall is a stall, not a link loss (issue 21, row 6): after its event loop
was blocked or its process stopped, what the autopilot sent meanwhile is read before the
link is judged, and the documented own-stall recovery runs (PX4: OFFBOARD asked back after
its offboard-loss failsafe). On wall time: only wall time shows a stopped process."""

from __future__ import annotations

import asyncio
import json
import os
import signal

import numpy as np
import pytest

from companion.fly import EXIT_OK
from companion.records import read_journal

from .fly_process import fly_process

pytestmark = pytest.mark.integration

#: the companion process stopped this long [wall s] at speed-up 2: 8 mission s, the case of the
#: issue (before: handled as a link loss, the companion passive, exit 1, armed at 13 m in Hold)
STOP_WALL_S = 4.0
SPEEDUP = 2.0


async def test_a_4s_stop_of_the_companion_is_a_stall_and_the_mission_resumes(tmp_path):
    # PX4 with docs/deploy.md's parameters: COM_OF_LOSS_T 0.5 s, COM_OBL_RC_ACT 5 (Hold)
    async with fly_process(tmp_path, "px4", capture=True, lockstep=False, speedup=SPEEDUP,
                           mock_args=["--deploy-params"], slots=10) as f:
        await f.wait_slots(3)
        assert f.gcs.state.in_our_mode and f.gcs.state.armed
        os.kill(f.proc.pid, signal.SIGSTOP)
        await asyncio.sleep(STOP_WALL_S)
        os.kill(f.proc.pid, signal.SIGCONT)
        code = await f.wait_exit(120.0)
        stdout = f.proc.stdout.read().decode(errors="replace")
        # the vehicle's own telemetry: on the ground, disarmed, at home
        assert not f.gcs.state.armed, stdout[-3000:]
        assert float(np.linalg.norm(f.gcs.state.pos_m - f.gcs.state.home_enu_m)) < 1.0
    assert code == EXIT_OK, stdout[-3000:]
    s = json.loads((f.out / "summary.json").read_text())
    assert s["mission_complete"] and s["slots"] == 10
    assert max(s["own_stalls_s"]) >= 0.9 * STOP_WALL_S * SPEEDUP, s["own_stalls_s"]
    fs = s["failsafes"]
    assert "link_lost" not in fs and "pilot_takeover" not in fs and "mode_lost_during_link_loss" not in fs, fs
    kinds = [e["event"] for e in read_journal(f.out / "events.jsonl")]
    assert kinds.index("mode_lost_to_own_stall") < kinds.index("mode_retaken_after_own_stall")
