"""Command line of the mock autopilot: ``uav-vlc sitl ...`` and ``python -m sitl_mock ...``.

Prints ``sitl_mock: pty /dev/pts/N`` for each pseudo-terminal link and then one line
``sitl_mock: ready sysid=N flavor=F links=URL,URL`` (flushed) once all links are open; exits
0 on SIGTERM/SIGINT or when ``--duration`` sim seconds have passed, 2 on a bad option.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import math
import signal
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sitl_mock.autopilot import Faults, MockConfig

log = logging.getLogger(__name__)


def _window(text: str) -> tuple[float, float]:
    t0, sep, dur = text.partition(":")
    try:
        if not sep:
            raise ValueError
        out = (float(t0), float(dur))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START:DURATION in sim seconds, got {text!r}") from None
    if out[0] < 0 or out[1] <= 0:
        raise argparse.ArgumentTypeError(f"expected START>=0:DURATION>0, got {text!r}")
    return out


def _home(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        if len(parts) != 3:
            raise ValueError
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LAT,LON,ALT (deg, deg, m AMSL), got {text!r}") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise argparse.ArgumentTypeError(f"home latitude/longitude out of range: {text!r}")
    return lat, lon, alt


def _wind(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        vals = [float(p) for p in parts] + ([0.0] if len(parts) == 2 else [])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N,E[,D] in m/s, got {text!r}") from None
    return vals[0], vals[1], vals[2]


def _pair(text: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        a, b = (float(x) for x in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N,E in m/s, got {text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise argparse.ArgumentTypeError(f"expected finite numbers, got {text!r}")
    return a, b


def _nonneg(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return v


def _key(text: str) -> bytes:
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise argparse.ArgumentTypeError("signing key must be 64 hex characters") from None
    if len(key) != 32:
        raise argparse.ArgumentTypeError(f"signing key must be 32 bytes (64 hex chars), got {len(key)} bytes")
    return key


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


def _command_id(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a MAV_CMD number, got {text!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``uav-vlc sitl`` (see docs/sitl_mock.md)."""
    from sitl_mock.modes import DEFAULT_HOME, DEFAULT_LINKS, HEALTH_NAMES

    parser.add_argument("--flavor", default="px4", metavar="NAME",
                        help="personality: px4 or ardupilot (or another sitl_mock.<NAME> module; default px4)")
    parser.add_argument("--mavlink", action="append", metavar="URL", default=None,
                        help="link, repeatable: udpout://H:P, udpin://H:P, tcpin://H:P, serial:///dev/X:BAUD, pty "
                             f"(default: {' and '.join(DEFAULT_LINKS)})")
    parser.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default 1)")
    parser.add_argument("--speedup", type=_positive, default=1.0, help="sim time / wall time (default 1)")
    parser.add_argument("--lockstep", action="store_true",
                        help="sim time advances only when the first client that sends TIMESYNC asks "
                             "(its ts1 = the sim time to reach, ns): the companion's lock-step mode")
    parser.add_argument("--home", type=_home, default=DEFAULT_HOME, metavar="LAT,LON,ALT",
                        help="home (deg, deg, m AMSL); LOCAL_NED origin (default %(default)s)")
    parser.add_argument("--profile", choices=("physical", "paper", "field", "field-ambient"), default="physical",
                        help="vlc.params profile whose rotor drives the battery (default physical)")
    parser.add_argument("--battery-capacity-wh", type=_positive, default=74.0, metavar="WH",
                        help="usable pack energy in Wh (default 74 = 4S 5000 mAh)")
    parser.add_argument("--battery-start-pct", type=float, default=100.0, metavar="PCT",
                        help="state of charge at boot, 0..100 (default 100)")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="preset a parameter of the flavour (repeatable)")
    parser.add_argument("--deploy-params", action="store_true",
                        help="start with the parameters docs/deploy.md sets on this autopilot "
                             "(--param presets come after and win)")
    parser.add_argument("--ready-after", type=float, default=3.0, metavar="S",
                        help="sim seconds until pre-arm checks pass (default 3)")
    parser.add_argument("--signing-key", type=_key, default=None, metavar="HEX",
                        help="MAVLink 2 signing key, 64 hex chars")
    parser.add_argument("--seed", type=int, default=0, help="seed of the mock's RNG (default 0)")
    parser.add_argument("--list-params", action="store_true",
                        help="print the flavour's parameters (name, default, range, meaning) and exit")
    parser.add_argument("--duration", type=_positive, default=None, metavar="S",
                        help="exit after S sim seconds (default: run until SIGTERM/SIGINT)")
    g = parser.add_argument_group("faults (sim seconds)")
    g.add_argument("--fault-link-drop", type=_window, action="append", default=[], metavar="T0:DUR",
                   help="drop all traffic from T0 for DUR seconds (repeatable)")
    g.add_argument("--fault-heartbeat-silence", type=_window, action="append", default=[], metavar="T0:DUR",
                   help="send no HEARTBEAT from T0 for DUR seconds (repeatable)")
    g.add_argument("--fault-deny-command", type=_command_id, action="append", default=[], metavar="ID",
                   help="answer this MAV_CMD with MAV_RESULT_DENIED (repeatable)")
    g.add_argument("--fault-packet-loss", type=float, default=0.0, metavar="P",
                   help="drop each packet with probability P in [0, 1)")
    g.add_argument("--fault-health", action="append", default=[], choices=HEALTH_NAMES, metavar="NAME",
                   help=f"report a failed sensor ({', '.join(HEALTH_NAMES)}), repeatable")
    g.add_argument("--wind", type=_wind, default=None, metavar="N,E[,D]",
                   help="steady wind m/s NED (the velocity the air moves with); with field conditions "
                        "it replaces their steady wind")
    f = parser.add_argument_group("field conditions (docs/sitl_mock.md; vlc.field.FieldConditions)")
    f.add_argument("--field-seed", type=int, default=None, metavar="S",
                   help="the conditions of field-profile task S (vlc.field.sample_conditions)")
    f.add_argument("--field-file", default=None, metavar="FILE",
                   help="the conditions from a JSON file (FieldConditions.to_dict(), as uav-vlc demo writes it)")
    f.add_argument("--payload-kg", type=_nonneg, default=None, metavar="KG", help="payload beside the airframe")
    f.add_argument("--drag-area-m2", type=_positive, default=None, metavar="M2",
                   help="equivalent flat-plate drag area S_FP (Zeng's d0 s A = 0.0151)")
    f.add_argument("--gust-std", type=_nonneg, default=None, metavar="M_S", help="along-wind gust std [m/s]")
    f.add_argument("--gust-tau", type=_positive, default=None, metavar="S", help="gust correlation time [s]")
    f.add_argument("--wind-estimate-error", type=_pair, default=None, metavar="N,E",
                   help="what the autopilot's wind estimate is off by [m/s, NED]")


def _build(args: argparse.Namespace) -> tuple[MockConfig, Faults]:
    from sitl_mock.autopilot import Faults, MockConfig
    from sitl_mock.modes import DEFAULT_LINKS
    from sitl_mock.parameters import parse_param_assignment
    from sitl_mock.personality import personality_class

    params: dict[str, float] = dict(personality_class(args.flavor).deploy_params) if args.deploy_params else {}
    params.update(parse_param_assignment(p) for p in args.param)
    conditions, wind = field_conditions(args)
    faults = Faults(
        link_drops=list(args.fault_link_drop), heartbeat_silences=list(args.fault_heartbeat_silence),
        deny_commands=set(args.fault_deny_command), packet_loss=args.fault_packet_loss,
        failed_health=set(args.fault_health), wind_ned_m_s=wind)
    config = MockConfig(
        flavor=args.flavor, links=tuple(args.mavlink or DEFAULT_LINKS), sysid=args.sysid,
        speedup=args.speedup, home=args.home, profile=args.profile,
        battery_capacity_wh=args.battery_capacity_wh, battery_start_pct=args.battery_start_pct,
        params=params, ready_after_s=args.ready_after, signing_key=args.signing_key, seed=args.seed,
        lockstep=args.lockstep, field_conditions=conditions)
    return config, faults


def field_conditions(args: argparse.Namespace) -> tuple[dict[str, Any] | None, tuple[float, float, float]]:
    """(the conditions' dict or None, the constant fault wind NED) from the options:
    ``--field-seed`` / ``--field-file`` first, then each explicit option replaces its value;
    explicit options alone start from still air with the profile's airframe. Without any
    field option ``--wind`` is the old constant wind (a fault, estimated exactly)."""
    from sitl_mock.config import MockError

    wind = args.wind if args.wind is not None else (0.0, 0.0, 0.0)
    explicit = {k: getattr(args, k) for k in ("payload_kg", "drag_area_m2", "gust_std", "gust_tau",
                                                "wind_estimate_error") if getattr(args, k) is not None}
    if args.field_seed is None and args.field_file is None and not explicit:
        return None, wind
    from vlc.field import FieldConditions, sample_conditions
    from vlc.params import profile

    d: dict[str, Any]
    if args.field_file is not None:
        try:
            with open(args.field_file, encoding="utf-8") as fh:
                d = json.load(fh)
        except (OSError, ValueError) as exc:
            raise MockError(f"--field-file {args.field_file}: {exc}") from None
    elif args.field_seed is not None:
        d = sample_conditions(args.field_seed, profile("field")).to_dict()
    else:
        rotor = profile(args.profile).rotor
        d = {"seed": 0, "payload_kg": 0.0,
             "drag_area_m2": rotor.fuselage_drag_ratio * rotor.rotor_solidity * rotor.rotor_disc_area_m2,
             "wind_mean_m_s": [0.0, 0.0], "gust_std_m_s": 0.0, "gust_tau_s": 1.0,
             "wind_estimate_error_m_s": [0.0, 0.0], "csi_error_rel": profile(args.profile).optics.csi_error_rel}
    names = {"payload_kg": "payload_kg", "drag_area_m2": "drag_area_m2", "gust_std": "gust_std_m_s",
             "gust_tau": "gust_tau_s"}
    for k, v in explicit.items():
        if k == "wind_estimate_error":
            d["wind_estimate_error_m_s"] = [v[1], v[0]]  # N,E -> (east, north)
        else:
            d[names[k]] = v
    if args.wind is not None:  # the steady wind (east, north); the vertical stays a constant fault
        d["wind_mean_m_s"] = [args.wind[1], args.wind[0]]
        wind = (0.0, 0.0, args.wind[2])
    try:
        FieldConditions.from_dict(d)
    except (TypeError, ValueError) as exc:
        raise MockError(f"field conditions: {exc}") from None
    return d, wind


async def _serve(args: argparse.Namespace) -> int:
    from sitl_mock.autopilot import MockAutopilot

    config, faults = _build(args)
    mock = MockAutopilot(config, faults)  # type: ignore[arg-type]
    await mock.start()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    try:
        for link in mock.links:
            path = getattr(link, "pty_path", "")
            if path:
                print(f"sitl_mock: pty {path}", flush=True)
        print(f"sitl_mock: ready sysid={config.sysid} flavor={mock.personality.name} "
              f"links={','.join(mock.link_urls)}", flush=True)
        if args.duration is None:
            await stop.wait()
        else:
            while not stop.is_set() and mock.sim_time_s < args.duration:
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(stop.wait(), 0.05)
    finally:
        await mock.stop()
    return 0


def run(args: argparse.Namespace) -> int:
    """Run the mock until SIGTERM/SIGINT (or --duration); 2 on a bad option."""
    from sitl_mock.autopilot import MockError
    from sitl_mock.parameters import ParamError
    from sitl_mock.transport import LinkError

    clients = logging.getLogger("sitl_mock.clients")
    if clients.getEffectiveLevel() > logging.INFO:
        clients.setLevel(logging.INFO)  # "client appeared / lost" lines are always shown
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if getattr(args, "list_params", False):
        from sitl_mock.personality import personality_class

        try:
            specs = personality_class(args.flavor).params
        except MockError as exc:
            print(f"sitl_mock: error: {exc}", file=sys.stderr)
            return 2
        for spec in sorted(specs, key=lambda x: x.name):
            kind = "int" if spec.is_int else "float"
            print(f"{spec.name:18s} {spec.default:<8g} {kind:5s} [{spec.lo:g}, {spec.hi:g}]  {spec.doc}")
        return 0
    try:
        return asyncio.run(_serve(args))
    except (MockError, ParamError, LinkError) as exc:
        print(f"sitl_mock: error: {exc}", file=sys.stderr)
        return 2


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m sitl_mock``."""
    parser = argparse.ArgumentParser(prog="python -m sitl_mock",
                                     description="mock MAVLink autopilot (PX4 or ArduCopter flavour)")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (stderr)")
    add_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose > 1 else logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        return run(args)
    except KeyboardInterrupt:
        return 0
