"""``uav-vlc fly --connect URL [--config FILE]``: the companion against a real autopilot.

Start-up: heartbeat as an onboard controller (component 191) from the first second, wait
for the autopilot, set message rates, wait for position and home, then either arm and
take off (``--auto-arm``) or wait for the pilot to take off; pre-stream setpoints, enter
OFFBOARD (PX4) or GUIDED (ArduPilot) and fly the mission. A mode change by anyone else
stops all commands until the mode is ours again. Logs go to a new directory under
``log.dir`` (or ``--out``). ``--print-config`` prints the effective configuration.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

EXIT_OK = 0  # mission complete, vehicle home and disarmed
EXIT_FAILED = 1  # the mission did not complete (failsafe, abort, not home)
EXIT_USAGE = 2  # bad command line or configuration
EXIT_NO_AUTOPILOT = 3  # start-up failed: no autopilot answered, or it never became ready
EXIT_STOPPED = 4  # stopped by a signal (SIGTERM, SIGINT, SIGHUP, ...); the controlled end was carried out

#: signals whose default action ends the process but that are not faults of the process
#: itself: each one is a stop request (the controlled end of SIGTERM), so that a dropped ssh
#: session (SIGHUP), Ctrl-backslash (SIGQUIT), a stray ``kill -USR1`` or a resource limit never ends
#: the companion with the vehicle in the air. Faults (SIGSEGV, SIGBUS, SIGFPE, SIGILL,
#: SIGABRT, SIGTRAP, SIGSYS) cannot be survived; SIGKILL and SIGSTOP cannot be caught.
_STOP_SIGNAL_NAMES = ("SIGTERM", "SIGINT", "SIGHUP", "SIGQUIT", "SIGUSR1", "SIGUSR2", "SIGALRM",
                      "SIGVTALRM", "SIGPROF", "SIGXCPU", "SIGPWR", "SIGIO", "SIGSTKFLT")
#: terminal job-control signals that would stop (suspend) the process: ignored in flight
_SUSPEND_SIGNAL_NAMES = ("SIGTSTP", "SIGTTIN", "SIGTTOU")


def stop_signals() -> list[tuple[int, str]]:
    """(number, name) of the signals ``fly`` turns into a stop request (see
    :data:`_STOP_SIGNAL_NAMES`), plus the real-time signals (their default action ends the
    process too). (Python itself ignores SIGPIPE and SIGXFSZ: a write then fails instead.)"""
    sigs = [(int(getattr(signal, n)), n) for n in _STOP_SIGNAL_NAMES if hasattr(signal, n)]
    if hasattr(signal, "SIGRTMIN"):
        lo = int(signal.SIGRTMIN)
        sigs += [(n, f"SIGRTMIN+{n - lo}") for n in range(lo, int(signal.SIGRTMAX) + 1)]
    return sigs


def suspend_signals() -> list[tuple[int, str]]:
    return [(int(getattr(signal, n)), n) for n in _SUSPEND_SIGNAL_NAMES if hasattr(signal, n)]


def add_arguments(p: argparse.ArgumentParser) -> None:
    from companion.cli import out_dir, policy_spec, positive_float

    p.add_argument("--connect", metavar="URL", default=None,
                   help="autopilot link, e.g. serial:///dev/ttyAMA0:921600, udpin://0.0.0.0:14540")
    p.add_argument("--config", metavar="FILE", default=None, help="TOML config (examples/companion.toml)")
    p.add_argument("--auto-arm", action="store_true", default=None,
                   help="arm and take off by ourselves (otherwise wait for the pilot)")
    p.add_argument("--signing-key-file", metavar="FILE", default=None, help="MAVLink 2 signing key")
    p.add_argument("--forward", metavar="URL", default=None, help="forward the link to a ground station")
    p.add_argument("--policy", type=policy_spec, default=None, help="FILE | meta-sac | sac | greedy | random")
    p.add_argument("--out", type=out_dir, default=None, help="log directory of this flight")
    p.add_argument("--speedup", type=positive_float, default=1.0, metavar="X",
                   help="the autopilot's simulation runs X times faster than wall time "
                        "(a SITL run with a speed-up; default 1 = real time)")
    p.add_argument("--print-config", action="store_true", help="print the effective config and exit")
    from companion.config import add_mqtt_arguments

    add_mqtt_arguments(p)


def _overrides(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    from companion.config import mqtt_overrides

    o: dict[str, dict[str, Any]] = {"link": {}, "mission": {}, "mqtt": mqtt_overrides(args)}
    if args.connect:
        o["link"]["url"] = args.connect
    if args.signing_key_file:
        o["link"]["signing_key_file"] = args.signing_key_file
    if args.forward:
        o["link"]["forward_url"] = args.forward
    if args.auto_arm:
        o["mission"]["auto_arm"] = True
    if args.policy:
        o["mission"]["policy"] = args.policy
    return o


async def fly(cfg: Any, out: Path, speedup: float = 1.0, quiet: bool = False,
              reserve: Any = None) -> tuple[int, dict[str, Any]]:
    from companion.app import (
        Progress,
        build_params,
        build_planner,
        flight_track,
        load_policy,
        write_closing_files,
    )
    from companion.clock import Clock
    from companion.leds import make_led_driver
    from companion.mission import Companion
    from companion.mqtt import MqttTelemetry
    from companion.outputs import prepare_log_dir
    from companion.plots import plot_flight
    from companion.users import ReportStore, SimulatedUsers
    from vlc.alloc.baselines import GreedyAllocator

    if reserve is None:  # the log directory proved writable before anything is armed
        reserve = prepare_log_dir(out)
    params = build_params(cfg)
    allocator, _ = load_policy(cfg.mission.policy, params)
    planner = build_planner(params, cfg.mission.planner_horizon_slots, cfg.mission.tracking_margin,
                            accel_margin=cfg.safety.accel_margin)
    if cfg.users.source == "mqtt":
        users: Any = ReportStore(params, max_age_s=cfg.users.report_max_age_s,
                                 max_range_m=cfg.users.max_range_m, max_csi=cfg.users.max_csi)
    else:
        users = SimulatedUsers(params, seed=cfg.mission.seed)
    leds = make_led_driver(cfg.leds.driver, cfg.leds.serial_port, cfg.leds.serial_baud)
    mqtt = None
    if cfg.mqtt.enabled:
        sysid = cfg.link.system_id or cfg.link.target_system or 1
        mqtt = MqttTelemetry(cfg.mqtt, sysid, on_report=users.ingest if cfg.users.source == "mqtt" else None)
    elif cfg.users.source == "mqtt":
        from companion.errors import ConfigError

        raise ConfigError("users.source = 'mqtt' needs mqtt.enabled = true")
    progress = Progress(params.flight.n_slots)
    comp = Companion(cfg, params, allocator=allocator, fallback=GreedyAllocator(params), planner=planner,
                     users=users, leds=leds, out_dir=out, clock=Clock(speedup),
                     on_slot=None if quiet else progress.slot, on_phase=None if quiet else progress.phase,
                     on_progress=None if quiet else progress.info, mqtt=mqtt)
    loop = asyncio.get_running_loop()
    # systemd's stop, Ctrl-C, a dropped ssh session, ...: the controlled end, a second one the
    # fast end; a stop of the process (Ctrl-Z, a background write to the terminal) would
    # leave the vehicle alone: refused with a log line
    signals = stop_signals()
    for num, name in signals:
        loop.add_signal_handler(num, comp.request_stop, name)
    suspend = suspend_signals()
    for num, name in suspend:
        loop.add_signal_handler(num, _refuse_suspend, name)
    try:
        result = await comp.run()
        # the closing files while the signal handlers still hold (a signal now cannot cut
        # them short; each is written whole or not at all)
        plots = None
        if cfg.log.plots and comp.slot_records:
            def plots(failures: dict[str, str]) -> None:
                plot_flight(out, comp.slot_records, flight_track(comp), params.comm.r_min_bit_s_hz, failures)
        write_closing_files(out, result.summary, plots=plots, reserve=reserve)
    finally:
        reserve.release()
        for num, _name in (*signals, *suspend):
            loop.remove_signal_handler(num)
    return exit_status(result), result.summary


def _refuse_suspend(name: str) -> None:
    import logging

    logging.getLogger(__name__).warning("%s ignored: a stopped companion would leave the vehicle alone "
                                        "(stop it with SIGTERM)", name)


def exit_status(result: Any) -> int:
    """0 mission complete, home, disarmed; 1 mission failed; 3 start-up failed (no autopilot,
    or it never became ready: nothing was flown); 4 stopped by a signal (:func:`stop_signals`)."""
    if result.ok:
        return EXIT_OK
    if result.stop_reason:
        return EXIT_STOPPED
    if result.failed_stage == "startup":
        return EXIT_NO_AUTOPILOT
    return EXIT_FAILED


def run(args: argparse.Namespace) -> int:
    from companion import config as cfgmod
    from companion.errors import ConfigError

    try:
        cfg = cfgmod.load(args.config, _overrides(args))
        if args.print_config:
            sys.stdout.write(cfg.to_toml())
            return 0
        if not args.connect and args.config is None:
            raise ConfigError("fly needs --connect URL (or link.url in --config FILE)")
        from companion.transport import parse_url

        parse_url(cfg.link.url)
        out = Path(args.out) if args.out else Path(cfg.log.dir) / time.strftime("%Y%m%d-%H%M%S")
        from companion.outputs import prepare_log_dir

        # created and written (a read-only, full or unwritable directory: one line, exit 2)
        reserve = prepare_log_dir(out, "--out" if args.out else "log.dir")
        if cfg.link.lockstep:  # mission time follows the simulator (companion.lockstep)
            from companion import lockstep

            code, s = lockstep.run(fly(cfg, out, speedup=1.0, reserve=reserve))
        else:
            code, s = asyncio.run(fly(cfg, out, speedup=args.speedup, reserve=reserve))
    except ConfigError as exc:
        print(f"uav-vlc fly: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:
        from companion.errors import LinkError

        if isinstance(exc, LinkError):
            print(f"uav-vlc fly: {exc}", file=sys.stderr)
            return EXIT_USAGE
        raise
    from companion.outputs import logs_line

    try:
        print(final_line(code, s, out), flush=True)
        if logs := logs_line(s):  # what the logs hold when the disk failed them
            print(f"uav-vlc fly: logs incomplete: {logs}", file=sys.stderr)
    except OSError:  # the console went away during the flight (SIGHUP of a dropped session)
        with contextlib.suppress(OSError):
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - nothing more to say on it
    return code


def final_line(code: int, s: dict[str, Any], out: Path) -> str:
    """The one line ``fly`` ends with (and what its last word did with an airborne vehicle)."""
    ho = s.get("handed_over")
    tail = ""
    if isinstance(ho, dict):
        what = {"handed_over": "vehicle handed to the autopilot's", "left_to_autopilot": "vehicle left to the "
                "autopilot's", "left_to_pilot": "vehicle left to the pilot in",
                "handover_failed": "the autopilot took neither RTL nor LAND, vehicle in"}.get(str(ho.get("action")), "")
        tail = f"; {what} {ho.get('mode')}"
    if code == EXIT_NO_AUTOPILOT:
        return f"uav-vlc fly: start-up failed: {s.get('abort_reason')}{tail} (logs in {out}/)"
    home = s.get("home_error_m")
    home_s = f"{home:.2f} m" if isinstance(home, float) and home == home else "n/a"
    if code == EXIT_STOPPED:
        return (f"uav-vlc fly: stopped by {s.get('stop_reason')} after {s.get('slots')} slots; "
                f"landed home {s.get('landed_home')}, disarmed {s.get('disarmed')}, home error {home_s}{tail}, "
                f"logs in {out}/")
    return (f"uav-vlc fly: mission complete {s.get('mission_complete')}, home error {home_s}{tail}, "
            f"logs in {out}/")
