"""``uav-vlc demo``: a whole mission against the bundled mock autopilot, on loopback.

Starts ``python -m sitl_mock`` as its own process (UDP on 127.0.0.1, or a pseudo-terminal
serial link with ``--link pty``), flies the companion against it over real MAVLink with
simulated users and the chosen policy, lands at home, and writes into ``--out``:
``flight.tlog``, ``slots.parquet`` (+ the crash-safe ``slots.jsonl``), ``events.jsonl``,
``summary.json``, ``trajectory_3d.png``, ``power.png``, ``rates.png`` and ``mock.log``.
Exit status 0 only when the mission completed and the vehicle is back home and disarmed.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import os
import re
import signal
import sys
import time
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

DEFAULT_SPEEDUP = 5.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    from companion.cli import count, out_dir, policy_spec, positive_float

    p.add_argument("--out", default="demo-out", type=out_dir, help="output directory (default demo-out)")
    p.add_argument("--flavor", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--leds", type=count(1), default=0, metavar="N", help="LEDs N (default: the profile's)")
    p.add_argument("--users", type=count(1), default=0, metavar="K", help="users K (default: the profile's)")
    p.add_argument("--slots", type=count(1), default=0, metavar="L", help="slots L (default: the profile's)")
    p.add_argument("--speedup", type=positive_float, default=DEFAULT_SPEEDUP, metavar="X",
                   help=f"sim time runs X times wall time (default {DEFAULT_SPEEDUP:g})")
    p.add_argument("--policy", type=policy_spec, default="meta-sac", help="FILE | meta-sac | sac | greedy | random")
    p.add_argument("--profile", choices=("physical", "paper", "field", "field-ambient"), default="physical")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated users")
    p.add_argument("--lockstep", action="store_true",
                   help="deterministic: mission time in lock-step with the mock (same --seed, same "
                        "records); runs as fast as the machine computes, --speedup is ignored")
    p.add_argument("--link", choices=("udp", "pty"), default="udp",
                   help="MAVLink transport to the mock: UDP on loopback or a pseudo-terminal")
    p.add_argument("--config", default=None, help="companion TOML config (link.url is set by the demo)")
    p.add_argument("--mock-arg", action="append", default=[], metavar="ARG",
                   help="extra argument for the mock (repeatable), e.g. --mock-arg=--fault-link-drop=20:5")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no per-slot progress lines")
    p.add_argument("--view", nargs="?", const="127.0.0.1:8765", default=None, metavar="HOST:PORT",
                   help="serve the operator's page of this flight (uav-vlc view, its own process) at "
                        "HOST:PORT (default 127.0.0.1:8765); it keeps serving after the flight until Ctrl-C")
    p.add_argument("--field-seed", type=int, default=None, metavar="S",
                   help="fly in the field conditions of field-profile task S (wind, gusts, payload, drag, "
                        "CSI error); with --profile field the task's own (--seed) are flown by default")
    p.add_argument("--sorties", type=count(1), default=1, metavar="N",
                   help="fly N sorties of the same task and conditions, adapting the policy from each "
                        "before the next (lock-step; OUT/sortie-1 ...; needs torch to adapt)")
    p.add_argument("--adapt-steps", type=count(1), default=5, metavar="K",
                   help="adaptation updates between sorties (default 5)")


class MockProcess:
    """The mock autopilot as a child process; ``url`` is the companion's end of the link."""

    def __init__(self, argv: list[str], log_path: Path) -> None:
        self.argv = argv
        self.log_path = log_path
        self.proc: asyncio.subprocess.Process | None = None
        self.url = ""
        self.ready_line = ""
        self.links: list[str] = []
        self.pty_path = ""
        self._drain: asyncio.Task[None] | None = None

    async def start(self, link: str, timeout_s: float = 30.0) -> str:
        self._log = open(self.log_path, "wb")  # noqa: SIM115 - closed in stop()
        self.proc = await asyncio.create_subprocess_exec(
            *self.argv, stdout=asyncio.subprocess.PIPE, stderr=self._log,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})
        assert self.proc.stdout is not None
        pty_path = ""
        try:
            async with asyncio.timeout(timeout_s):
                while True:
                    raw = await self.proc.stdout.readline()
                    if not raw:
                        raise RuntimeError(f"mock autopilot exited early (status {await self.proc.wait()}); "
                                           f"see {self.log_path}")
                    line = raw.decode(errors="replace").strip()
                    self._log.write(raw)
                    m = re.match(r"sitl_mock: pty (\S+)", line)
                    if m:
                        pty_path = m.group(1)
                    if line.startswith("sitl_mock: ready"):
                        self.ready_line = line
                        break
        except TimeoutError:
            raise RuntimeError(f"mock autopilot not ready within {timeout_s:g} s; see {self.log_path}") from None
        self._drain = asyncio.create_task(self._drain_stdout())
        m = re.search(r"links=(\S+)", self.ready_line)
        self.links = m.group(1).split(",") if m else []
        self.pty_path = pty_path
        if link == "pty":
            if not pty_path:
                raise RuntimeError(f"mock did not print its pty path: {self.ready_line!r}")
            self.url = f"serial://{pty_path}:921600"
        else:
            udp = [u for u in self.links if u.startswith("udpin://")]
            if not udp:
                raise RuntimeError(f"mock has no udpin link: {self.ready_line!r}")
            hostport = udp[0].removeprefix("udpin://")
            self.url = f"udpout://{hostport}"
        return self.url

    async def _drain_stdout(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        while True:
            raw = await self.proc.stdout.readline()
            if not raw:
                return
            self._log.write(raw)

    async def stop(self, timeout_s: float = 5.0) -> int | None:
        if self.proc is None:
            return None
        if self.proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGTERM)
            try:
                async with asyncio.timeout(timeout_s):
                    await self.proc.wait()
            except TimeoutError:
                self.proc.kill()
                await self.proc.wait()
        if self._drain is not None:
            self._drain.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._drain
        self._log.close()
        return self.proc.returncode


def mock_argv(flavor: str, speedup: float, link: str, extra: list[str], profile: str = "physical") -> list[str]:
    """The command line that starts the bundled mock (its own process, loopback only)."""
    mav = "pty" if link == "pty" else "udpin://127.0.0.1:0"
    return [sys.executable, "-m", "sitl_mock", "--flavor", flavor, "--mavlink", mav, "--sysid", "1",
            "--speedup", repr(float(speedup)), "--profile", profile, *extra]


async def run_demo(args: argparse.Namespace) -> tuple[int, dict[str, Any]]:
    from companion import config as cfgmod
    from companion.outputs import prepare_log_dir

    if not args.speedup > 0:
        raise cfgmod.ConfigError(f"--speedup must be > 0, got {args.speedup!r}")
    out = Path(args.out)

    reserve = prepare_log_dir(out, "--out")  # written, or one line naming it
    try:
        return await _demo_flight(args, out, reserve)
    finally:
        reserve.release()  # (already released for summary.json unless the flight failed)


async def _demo_flight(args: argparse.Namespace, out: Path, reserve: Any) -> tuple[int, dict[str, Any]]:
    from companion import config as cfgmod
    from companion.app import (
        Progress,
        build_params,
        build_planner,
        flight_track,
        load_policy,
        write_closing_files,
    )
    from companion.clock import Clock
    from companion.leds import SimulationLedDriver
    from companion.mission import Companion
    from companion.plots import plot_flight
    from companion.users import SimulatedUsers
    from vlc.alloc.baselines import GreedyAllocator

    for old in ("flight.tlog", "slots.jsonl", "events.jsonl", "slots.parquet", "summary.json", "transitions.jsonl",
                "field.json"):
        (out / old).unlink(missing_ok=True)
    cfg = cfgmod.load(args.config, config_overrides(args))
    params = build_params(cfg)
    t_start = time.monotonic()
    allocator, _ = load_policy(cfg.mission.policy, params)
    planner = build_planner(params, cfg.mission.planner_horizon_slots, cfg.mission.tracking_margin,
                            accel_margin=cfg.safety.accel_margin)
    users = SimulatedUsers(params, seed=cfg.mission.seed, csi_draw=getattr(args, "csi_draw", 0),
                           conditions=field_conditions(getattr(args, "field_seed", None), args.profile))
    lockstep = bool(getattr(args, "lockstep", False))
    speedup = 1.0 if lockstep else args.speedup
    field_args: list[str] = []
    if users.conditions is not None:  # the mock flies the same conditions, from the file
        (out / "field.json").write_text(json.dumps(users.conditions.to_dict(), indent=1) + "\n")
        field_args = ["--field-file", str(out / "field.json")]
    # the mock starts with the autopilot parameters docs/deploy.md sets (the companion checks them)
    mock = MockProcess(mock_argv(args.flavor, speedup, args.link,
                                 ["--deploy-params", *(["--lockstep"] if lockstep else []), *field_args,
                                  *args.mock_arg], args.profile),
                       out / "mock.log")
    progress = Progress(params.flight.n_slots)
    if not args.quiet:
        print(f"uav-vlc demo: {args.flavor} mock, {params.led.n_leds} LEDs, {params.comm.n_users} users, "
              f"{params.flight.n_slots} slots, policy {getattr(allocator, 'name', cfg.mission.policy)}, "
              f"{'lock-step' if lockstep else f'speed-up {args.speedup:g}x'} -> {out}/")
    mqtt = None
    if cfg.mqtt.enabled:  # the demo publishes like fly does when its --config asks for it
        from companion.mqtt import MqttTelemetry

        mqtt = MqttTelemetry(cfg.mqtt, 1)  # the mock's system id (mock_argv: --sysid 1)
    try:
        url = await mock.start(args.link)
        cfg = cfg.with_(link={"url": url, "connect_timeout_s": 60.0, "lockstep": lockstep})
        comp = Companion(cfg, params, allocator=allocator, fallback=GreedyAllocator(params), mqtt=mqtt,
                         planner=planner, users=users, leds=SimulationLedDriver(), out_dir=out,
                         clock=Clock(speedup),
                         on_slot=None if args.quiet else progress.slot,
                         on_phase=None if args.quiet else progress.phase,
                         on_progress=None if args.quiet else progress.info)
        result = await comp.run()
    finally:
        rc = await mock.stop()
    if progress.tty and not args.quiet:
        print()
    summary = result.summary
    summary["mock_exit_status"] = rc
    summary["flavor"] = args.flavor
    summary["link"] = {**summary.get("link", {}), "transport": args.link}
    summary["wall_time_s"] = round(time.monotonic() - t_start, 2)
    summary["lockstep"] = lockstep
    plots = None
    if not args.no_plots and cfg.log.plots:
        def plots(failures: dict[str, str]) -> None:
            plot_flight(out, comp.slot_records, flight_track(comp), params.comm.r_min_bit_s_hz, failures)
    write_closing_files(out, summary, plots=plots, reserve=reserve)
    code = 0 if result.ok else 1
    return code, summary


class ViewProcess:
    """``uav-vlc view OUT`` beside the demo: its own process (niced, so that it never competes
    with the flight), started before the flight so that the page is live from the first line."""

    def __init__(self, out: str, listen: str) -> None:
        import subprocess

        self.proc = subprocess.Popen(
            [sys.executable, "-m", "companion", "view", out, "--listen", listen],
            stdout=subprocess.PIPE, stderr=None, text=True, preexec_fn=lambda: os.nice(5))
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline().strip()  # "view: http://... (...)" or nothing on failure
        if not line.startswith("view: "):
            code = self.proc.wait()
            raise RuntimeError(f"the view did not start (status {code})")
        self.url = line.split()[1]

    def linger(self) -> None:
        """Keep serving the finished flight until Ctrl-C or SIGTERM (or the view ends)."""
        def stop(signum: int, frame: Any) -> None:
            raise KeyboardInterrupt
        old = signal.signal(signal.SIGTERM, stop)
        print(f"view: still serving {self.url} (the finished flight, with its replay); Ctrl-C to stop",
              flush=True)
        try:
            while self.proc.poll() is None:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
        finally:
            signal.signal(signal.SIGTERM, old)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except Exception:
                self.proc.kill()
                self.proc.wait()
def config_overrides(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """What the demo's options set in the companion's config; in the field conditions (and
    without ``--config``) the home tolerance is ``landing.FIELD_HOME_TOLERANCE_M``."""
    mission: dict[str, Any] = {"profile": args.profile, "n_leds": args.leds, "n_users": args.users,
                               "n_slots": args.slots, "policy": args.policy, "seed": args.seed, "auto_arm": True}
    if args.config is None and (args.profile.startswith("field") or getattr(args, "field_seed", None) is not None):
        from companion.landing import FIELD_HOME_TOLERANCE_M
        mission["home_tolerance_m"] = FIELD_HOME_TOLERANCE_M  # the autopilot's LAND in the gusts
    return {"mission": mission}


def field_conditions(field_seed: int | None, profile_name: str = "field") -> Any:
    """``--field-seed S``: the conditions of task S of the field profile flown (``field-ambient``
    when it is that one, else ``field``); else None: the task's own."""
    if field_seed is None:
        return None
    from vlc.field import sample_conditions
    from vlc.params import profile

    return sample_conditions(field_seed, profile(profile_name if profile_name.startswith("field") else "field"))


def run(args: argparse.Namespace) -> int:
    view = None
    if args.view is not None:
        from companion.view.app import listen_address

        try:
            listen_address(args.view)
        except argparse.ArgumentTypeError as exc:
            print(f"uav-vlc demo: argument --view: {exc}", file=sys.stderr)
            return 2
        Path(args.out).mkdir(parents=True, exist_ok=True)
        try:
            view = ViewProcess(args.out, args.view)
        except RuntimeError as exc:
            print(f"uav-vlc demo: {exc}", file=sys.stderr)
            return 2
        print(f"uav-vlc demo: view at {view.url}", flush=True)
    try:
        return _run(args, view)
    finally:
        if view is not None:
            view.stop()


def _run(args: argparse.Namespace, view: ViewProcess | None) -> int:
    from companion.errors import ConfigError

    if getattr(args, "sorties", 1) > 1:
        from companion.sorties import run_sorties

        return run_sorties(args)
    try:
        if args.lockstep:  # mission time follows the mock's steps (companion.lockstep)
            from companion import lockstep

            code, s = lockstep.run(run_demo(args))
        else:
            code, s = asyncio.run(run_demo(args))
    except ConfigError as exc:
        print(f"uav-vlc demo: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:
        print(f"uav-vlc demo: {exc}", file=sys.stderr)
        return 1
    if not args.quiet:
        fs = s.get("failsafes") or {}
        def fmt(key: str, spec: str) -> str:
            v = s.get(key)
            return "n/a" if v is None else format(v, spec)

        print(f"mission complete: {s.get('mission_complete')}  slots {s.get('slots')}  "
              f"home error {fmt('home_error_m', '.2f')} m  "
              f"feasible {fmt('feasible_slot_fraction', '.0%')}  "
              f"mean sum rate {fmt('mean_sum_rate_bit_s_hz', '.2f')} bit/s/Hz  "
              f"mean power {fmt('mean_power_w', '.1f')} W (measured {fmt('mean_p_battery_w', '.1f')} W)  "
              f"EE {fmt('energy_efficiency_bit_j_hz', '.4f')} bit/J/Hz  "
              f"failsafes {fs or 'none'}  wall {fmt('wall_time_s', '.1f')} s  -> {args.out}")
        if s.get("abort_reason"):
            print(f"aborted: {s['abort_reason']}")
    from companion.outputs import logs_line

    if logs := logs_line(s):
        print(f"uav-vlc demo: logs incomplete: {logs}", file=sys.stderr)
    if view is not None:
        view.linger()
    return code
