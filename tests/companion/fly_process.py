"""`uav-vlc fly` as its own process against the bundled mock, watched by a ground station:
the set-up the crash (kill -9) and signal (SIGTERM / SIGINT) tests share."""

from __future__ import annotations

import asyncio
import contextlib
import subprocess
import sys
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.demo import MockProcess, mock_argv

from .flights import SPEEDUP, Gcs

# ArduCopter: the motion parameters docs/deploy.md sets (the setpoint guard reads them and
# flies with them), but its GCS failsafe off: these tests watch what the autopilot does on
# its own once the companion is gone (its RTL, BRAKE). PX4: its defaults (COM_OBL_RC_ACT 0,
# POSCTL after the offboard loss). The companion's parameter check only warns here.
MOCK_ARGS = {"ardupilot": ["--deploy-params", "--param", "FS_GCS_ENABLE=0"], "px4": []}


@dataclass
class FlyProcess:
    proc: subprocess.Popen[bytes]
    gcs: Gcs
    out: Path
    mock: MockProcess

    async def wait_slots(self, n: int, timeout_s: float = 90.0) -> None:
        """Until the companion has logged ``n`` slots."""
        journal = self.out / "slots.jsonl"
        async with asyncio.timeout(timeout_s):
            while not (journal.exists() and journal.read_text().count("\n") >= n):
                await asyncio.sleep(0.05)

    async def wait_exit(self, timeout_s: float = 60.0) -> int:
        async with asyncio.timeout(timeout_s):
            while self.proc.poll() is None:
                await asyncio.sleep(0.05)
        return int(self.proc.returncode)


@contextlib.asynccontextmanager
async def fly_process(tmp_path: Path, flavor: str, *, mission: str = "", capture: bool = False,
                      lockstep: bool = True, speedup: float = SPEEDUP, mock_args: list[str] | None = None,
                      slots: int = 40, out: Path | None = None, plots: bool = False,
                      verbose: bool = False, log_to: Path | None = None) -> AsyncIterator[FlyProcess]:
    """Mock + ground station + `uav-vlc fly --auto-arm` (``slots`` slots, greedy); ``mission``:
    more ``[mission]`` lines; ``capture``: the companion's stdout+stderr in ``proc.stdout``;
    ``lockstep=False``: both on wall time at ``speedup`` (what only wall time shows: a stopped
    process); ``mock_args``: the mock's parameters instead of MOCK_ARGS[flavor];
    ``out``: its log directory (default tmp_path/flight); ``verbose``: `uav-vlc -v` (INFO);
    ``log_to``: its stdout+stderr into this file (a pipe nobody reads could fill and stall it)."""
    # Lock-step: the companion's process drives the mock's time (its load cannot break the
    # mission); once it has exited or been killed, the mock's time follows the wall clock at
    # SPEEDUP after 5 s of silence (sitl_mock LOCKSTEP_RELEASE_S) and the vehicle flies on alone.
    margs = MOCK_ARGS[flavor] if mock_args is None else mock_args
    mock = MockProcess(mock_argv(flavor, speedup, "udp", ["--ready-after", "0.5", *margs,
                                                          *(["--lockstep"] if lockstep else []),
                                                          "--mavlink", "udpin://127.0.0.1:0"]),
                       tmp_path / "mock.log")
    out = out or tmp_path / "flight"
    await mock.start("udp")
    gcs = proc = None
    stack = contextlib.ExitStack()
    try:
        udp = [u for u in mock.links if u.startswith("udpin://")]
        gcs = Gcs("udpout://" + udp[-1].removeprefix("udpin://"), speedup, vehicle_clock=lockstep)
        await gcs.open()
        cfg = tmp_path / "c.toml"
        cfg.write_text(f'[link]\nurl = "{mock.url}"\nlockstep = {"true" if lockstep else "false"}\n'
                       f'[mission]\nn_slots = {slots}\npolicy = "greedy"\n'
                       f'auto_arm = true\n{mission}[log]\nplots = {str(plots).lower()}\n'
                       f'[safety]\nparam_check = "warn"\n')
        sink: Any = subprocess.PIPE if capture else subprocess.DEVNULL
        if log_to is not None:
            sink = stack.enter_context(open(log_to, "wb"))  # noqa: SIM115
        proc = subprocess.Popen([sys.executable, "-m", "companion", *(["-v"] if verbose else []), "fly",
                                 "--config", str(cfg), "--out", str(out),
                                 *([] if lockstep else ["--speedup", repr(float(speedup))])],
                                stdout=sink, stderr=subprocess.STDOUT if capture or log_to else subprocess.DEVNULL)
        yield FlyProcess(proc, gcs, out, mock)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(5)
        if gcs is not None:
            gcs.close()
        await mock.stop()
        stack.close()
