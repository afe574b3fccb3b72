"""A real ArduCopter SITL for the ``real_sitl`` tests, when one is named.

Environment:
  ARDUPILOT_SITL_BIN      the ``arducopter`` SITL binary (build: docs/real-sitl.md)
  ARDUPILOT_DEFAULTS      its ``Tools/autotest/default_params/copter.parm``
  ARDUPILOT_SITL_SPEEDUP  simulation speed-up (default 1)

Without ARDUPILOT_SITL_BIN every test here is skipped, so CI stays self-contained. The SITL
gets the parameters docs/deploy.md asks for on top of copter.parm, talks to the companion
over UDP on loopback (``--serial0 udpclient:127.0.0.1:<port>``, the companion listens with
``udpin://127.0.0.1:<port>``), and a second client watches on its TCP serial port 1.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import socket
import subprocess
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest

from tests.companion.safety_harness import ARDUPILOT_PARAMS

BIN = os.environ.get("ARDUPILOT_SITL_BIN", "")
DEFAULTS = os.environ.get("ARDUPILOT_DEFAULTS", "")
SPEEDUP = float(os.environ.get("ARDUPILOT_SITL_SPEEDUP", "1"))
HOME = "-35.363261,149.165230,584,353"


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _tcp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        return s.connect_ex(("127.0.0.1", port)) != 0


def sim_wind_params(conditions: Any) -> dict[str, float]:
    """ArduPilot SITL's own wind for ``vlc.field.FieldConditions`` (libraries/SITL/SITL.cpp):
    SIM_WIND_SPD [m/s], SIM_WIND_DIR [deg] the direction the wind comes FROM (SIM_Aircraft.cpp
    ``update_wind``: the air moves along -(cos DIR, sin DIR) in NED), SIM_WIND_TURB [m/s]
    (its turbulence: a random walk of the direction and a low-passed normal speed whose
    standard deviation is about SIM_WIND_TURB; not the Dryden spectrum of the conditions' gusts,
    only their size), SIM_WIND_T 1 (no height profile: SITL's default square-law profile
    would give sqrt(h / 60 m) of the wind at the mission's 15 m)."""
    east, north = conditions.wind_mean_m_s
    return {"SIM_WIND_SPD": math.hypot(east, north),
            "SIM_WIND_DIR": math.degrees(math.atan2(-east, -north)) % 360.0,
            "SIM_WIND_TURB": float(conditions.gust_std_m_s), "SIM_WIND_T": 1}


class Sitl:
    """One ArduCopter SITL process in its own directory (eeprom, logs); ``params``: more
    parameters on top of docs/deploy.md's (e.g. :func:`sim_wind_params`)."""

    def __init__(self, workdir: Path, params: dict[str, float] | None = None) -> None:
        self.workdir = workdir
        self.params = {**ARDUPILOT_PARAMS, **(params or {})}
        self.port = _free_udp_port()
        # instance i listens on TCP 5760 + 10 i (+2: SERIAL1, the observer's port)
        self.instance = next(i for i in range(20) if all(_tcp_free(5760 + 10 * i + k) for k in (0, 2, 3)))
        self.observer_url = f"tcpout://127.0.0.1:{5762 + 10 * self.instance}"
        self.companion_url = f"udpin://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        parm = self.workdir / "uavvlc.parm"
        parm.write_text("".join(f"{k} {v}\n" for k, v in self.params.items()))
        self.log = open(self.workdir / "sitl.log", "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            [BIN, "-w", "--model", "+", "--speedup", repr(SPEEDUP), "-I", str(self.instance),
             "--defaults", f"{DEFAULTS},{parm}", "--home", HOME,
             "--serial0", f"udpclient:127.0.0.1:{self.port}"],
            cwd=self.workdir, stdout=self.log, stderr=subprocess.STDOUT)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self.log.close()


def require_binary() -> None:
    if not BIN:
        pytest.skip("ARDUPILOT_SITL_BIN is not set (a real ArduCopter SITL binary, docs/real-sitl.md)")
    if not (Path(BIN).is_file() and os.access(BIN, os.X_OK)):
        pytest.fail(f"ARDUPILOT_SITL_BIN={BIN!r} is not an executable file")
    if not Path(DEFAULTS).is_file():
        pytest.fail(f"ARDUPILOT_DEFAULTS={DEFAULTS!r} is not a file (copter.parm)")


@contextlib.asynccontextmanager
async def running_sitl(tmp_path: Path, params: dict[str, float] | None = None) -> AsyncIterator[Sitl]:
    """A started SITL (``params`` on top of the deploy ones), stopped at the end."""
    require_binary()
    s = Sitl(tmp_path, params)
    s.start()
    await asyncio.sleep(1.0)
    if s.proc is not None and s.proc.poll() is not None:
        s.stop()
        pytest.fail(f"the SITL exited at once: {(tmp_path / 'sitl.log').read_text()[-2000:]}")
    try:
        yield s
    finally:
        s.stop()


@pytest.fixture
async def sitl(tmp_path):
    async with running_sitl(tmp_path) as s:
        yield s
