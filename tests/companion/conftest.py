"""Fixtures for the companion tests: a real mosquitto broker, the mock autopilot process."""

import os
import shutil
import socket
import subprocess
import time
from pathlib import Path

import pytest

from companion.lockstep import LockstepLoop


def pytest_asyncio_loop_factories(config, item):
    """Every async test here runs on the companion's lock-step loop: like asyncio's own loop
    (its clock is the wall clock) until a flight attaches a lock-step link (flights.fly)."""
    return {"lockstep": LockstepLoop}

MOSQUITTO = shutil.which("mosquitto") or ("/usr/sbin/mosquitto" if os.path.exists("/usr/sbin/mosquitto") else None)


def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Broker:
    def __init__(self, tmp: Path) -> None:
        self.port = free_port()
        self.conf = tmp / "mosquitto.conf"
        self.conf.write_text(f"listener {self.port} 127.0.0.1\nallow_anonymous true\npersistence false\n")
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        self.proc = subprocess.Popen([MOSQUITTO, "-c", str(self.conf)], stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=0.2).close()
                return
            except OSError:
                time.sleep(0.05)
        raise RuntimeError("mosquitto did not start")

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.terminate()
            self.proc.wait(5)
            self.proc = None


@pytest.fixture
def broker(tmp_path):
    if MOSQUITTO is None:
        pytest.skip("mosquitto binary not found (apt-get install mosquitto; .ci/run installs it)")
    b = Broker(tmp_path)
    b.start()
    yield b
    b.stop()


@pytest.fixture
def broker_factory(tmp_path):
    """A broker that is not started yet (for outage tests)."""
    if MOSQUITTO is None:
        pytest.skip("mosquitto binary not found (apt-get install mosquitto; .ci/run installs it)")
    b = Broker(tmp_path)
    yield b
    b.stop()


# Flights against the mock get a bounded time: 150 s, ten times their normal length, so
# that a hang fails the test instead of the whole run.
_FLIGHT_MODULES = {"test_failsafes", "test_integration", "test_crash", "test_mqtt", "test_signals",
                   "test_startup"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.module.__name__.rsplit(".", 1)[-1] in _FLIGHT_MODULES:
            item.add_marker(pytest.mark.timeout(150))


@pytest.fixture(scope="session")
def view_demo(tmp_path_factory):
    """A finished lock-step demo's flight folder (8 slots), shared by the view's tests."""
    from .viewkit import lockstep_demo

    return lockstep_demo(tmp_path_factory.mktemp("view-demo") / "demo-out", slots=8)
