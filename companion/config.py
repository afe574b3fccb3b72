"""Companion configuration: one TOML file, validated once at start.

Every option lives in a frozen dataclass section (``[link]``, ``[mission]``, ``[leds]``,
``[mqtt]``, ``[users]``, ``[log]``); ``examples/companion.toml`` lists them all with
their defaults. A bad file or value raises :class:`~companion.errors.ConfigError` with a
one-line message naming the key (``mqtt.qos must be 0, 1 or 2, got 5``); the CLI turns
it into exit status 2. ``to_toml()`` prints the effective values (``--print-config``),
secrets masked: a set ``mqtt.password`` is printed as a comment, never its value.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, get_type_hints

from companion.errors import ConfigError


def _err(section: str, key: str, msg: str, value: Any) -> ConfigError:
    return ConfigError(f"{section}.{key} {msg}, got {value!r}")


@dataclass(frozen=True)
class LinkConfig:
    """MAVLink link to the autopilot."""

    url: str = "udpin://0.0.0.0:14540"  # MAVSDK or pymavlink URL form
    system_id: int = 0  # our MAVLink system id; 0 = the autopilot's own (usual for onboard)
    component_id: int = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: int = 0  # 0 = the first autopilot heard
    target_component: int = 1
    heartbeat_timeout_s: float = 3.0  # link considered lost after this long without heartbeat
    connect_timeout_s: float = 60.0  # wait this long for the first autopilot heartbeat
    reconnect_backoff_min_s: float = 0.5
    reconnect_backoff_max_s: float = 8.0
    command_timeout_s: float = 1.5  # per COMMAND_LONG attempt
    command_retries: int = 3
    telemetry_rate_hz: float = 20.0  # LOCAL_POSITION_NED rate requested
    status_rate_hz: float = 2.0  # SYS_STATUS / BATTERY_STATUS / EXTENDED_SYS_STATE rate
    battery_rate_hz: float = 10.0  # BATTERY_STATUS rate: the measured power of each slot (companion/battery.py)
    signing_key_file: str = ""  # MAVLink 2 signing key: 64 hex chars, 32 raw bytes or a passphrase
    signing_link_id: int = 0
    forward_url: str = ""  # optional ground-station forward (e.g. udpout://192.168.1.10:14550)
    lockstep: bool = False  # mission time in lock-step with a simulator (sitl_mock --lockstep only)

    def __post_init__(self) -> None:
        s = "link"
        if not self.url:
            raise _err(s, "url", "must not be empty", self.url)
        for k in ("system_id", "target_system"):
            if not 0 <= getattr(self, k) <= 255:
                raise _err(s, k, "must be in 0..255", getattr(self, k))
        for k in ("component_id", "target_component"):
            if not 0 <= getattr(self, k) <= 255:
                raise _err(s, k, "must be in 0..255", getattr(self, k))
        for k in ("heartbeat_timeout_s", "connect_timeout_s", "reconnect_backoff_min_s",
                  "reconnect_backoff_max_s", "command_timeout_s", "telemetry_rate_hz",
                  "status_rate_hz", "battery_rate_hz"):
            _positive(s, k, getattr(self, k))
        if self.reconnect_backoff_max_s < self.reconnect_backoff_min_s:
            raise _err(s, "reconnect_backoff_max_s", "must be >= reconnect_backoff_min_s",
                       self.reconnect_backoff_max_s)
        if self.command_retries < 1:
            raise _err(s, "command_retries", "must be >= 1", self.command_retries)
        if not 0 <= self.signing_link_id <= 255:
            raise _err(s, "signing_link_id", "must be in 0..255", self.signing_link_id)


@dataclass(frozen=True)
class MissionConfig:
    """What to fly and how to decide."""

    profile: str = "physical"  # vlc.params profile
    n_leds: int = 0  # 0 = the profile's N
    n_users: int = 0  # 0 = the profile's K
    n_slots: int = 0  # 0 = the profile's L
    policy: str = "meta-sac"  # meta-sac | sac | greedy | random | oracle | a policy file
    seed: int = 0  # seeds simulated users and CSI errors
    auto_arm: bool = False  # arm and take off by ourselves (otherwise wait for the pilot)
    land_at_end: bool = True  # land at home after the last slot
    setpoint_rate_hz: float = 20.0  # setpoint stream rate (>= 10)
    prestream_s: float = 1.5  # stream setpoints this long before asking for OFFBOARD/GUIDED
    slot_budget_ms: float = 300.0  # allocator budget per slot (mission ms); overrun -> greedy
    planner_horizon_slots: int = 20  # receding-horizon length of each solve (0 = whole mission)
    tracking_margin: float = 0.7  # planner uses this fraction of V_max (of a_max: safety.accel_margin)
    low_battery_pct: float = 20.0  # remaining capacity that triggers return-home
    home_tolerance_m: float = 1.0  # "back home" means within this of the launch point
    takeoff_timeout_s: float = 60.0
    handback_timeout_s: float = 300.0  # paused (pilot or link) this long: the mission ends, the autopilot's RTL unless it lands or a pilot flies
    stop_action: str = "land"  # on SIGTERM/SIGINT/...: hold, then "land" at home or "handover" (the autopilot's RTL)
    require_estimator_report: bool = False  # before arming, wait for EKF_STATUS_REPORT / ESTIMATOR_STATUS

    def __post_init__(self) -> None:
        s = "mission"
        if self.stop_action not in ("land", "handover"):
            raise _err(s, "stop_action", "must be 'land' or 'handover'", self.stop_action)
        if self.profile not in ("physical", "paper", "field", "field-ambient"):
            raise _err(s, "profile", "must be 'physical', 'paper', 'field' or 'field-ambient'", self.profile)
        for k in ("n_leds", "n_users"):
            if getattr(self, k) < 0:
                raise _err(s, k, "must be >= 0 (0 = profile default)", getattr(self, k))
        if self.n_slots < 0 or self.n_slots == 1:
            raise _err(s, "n_slots", "must be 0 (profile default) or >= 2", self.n_slots)
        if not self.policy:
            raise _err(s, "policy", "must not be empty", self.policy)
        if self.planner_horizon_slots < 0 or self.planner_horizon_slots == 1:
            raise _err(s, "planner_horizon_slots", "must be 0 (whole mission) or >= 2",
                       self.planner_horizon_slots)
        if not 0.1 <= self.tracking_margin <= 1.0:
            raise _err(s, "tracking_margin", "must be in [0.1, 1]", self.tracking_margin)
        if not 10.0 <= self.setpoint_rate_hz <= 200.0:
            raise _err(s, "setpoint_rate_hz", "must be in [10, 200]", self.setpoint_rate_hz)
        for k in ("prestream_s", "slot_budget_ms", "home_tolerance_m", "takeoff_timeout_s",
                  "handback_timeout_s"):
            _positive(s, k, getattr(self, k))
        if not 0.0 <= self.low_battery_pct < 100.0:
            raise _err(s, "low_battery_pct", "must be in [0, 100)", self.low_battery_pct)


@dataclass(frozen=True)
class LedConfig:
    """The LED driver."""

    driver: str = "simulation"  # simulation | null | serial
    serial_port: str = ""  # e.g. /dev/ttyUSB0 (driver = serial)
    serial_baud: int = 115200

    def __post_init__(self) -> None:
        if self.driver not in ("simulation", "null", "serial"):
            raise _err("leds", "driver", "must be 'simulation', 'null' or 'serial'", self.driver)
        if self.driver == "serial" and not self.serial_port:
            raise _err("leds", "serial_port", "must be set when driver = 'serial'", self.serial_port)
        if self.serial_baud <= 0:
            raise _err("leds", "serial_baud", "must be > 0", self.serial_baud)


@dataclass(frozen=True)
class MqttConfig:
    """Telemetry and user reports over MQTT (aiomqtt)."""

    enabled: bool = False
    host: str = "127.0.0.1"  # broker host name or IP address
    port: int = 1883  # 8883 is the usual port of MQTT over TLS
    username: str = ""
    password: str = ""  # never printed; prefer password_file
    password_file: str = ""  # file whose first line is the password (instead of password)
    tls: bool = False  # MQTT over TLS; the broker's certificate is always verified
    tls_ca_file: str = ""  # CA certificate(s) (PEM) of the broker; empty = the system's CAs
    tls_cert_file: str = ""  # client certificate (PEM), for brokers that require one
    tls_key_file: str = ""  # its private key (PEM); empty = in tls_cert_file
    client_id: str = ""  # empty = uavvlc-<sysid>; stable: the broker keeps the session under it
    persistent_session: bool = True  # clean_session false: the broker queues reports while we are away
    topic_prefix: str = "uavvlc"  # topics <prefix>/<sysid>/state, /slot, /status
    qos: int = 1  # QoS of state, slot and event messages (1: resent until the broker has them; status is QoS 1, retained)
    state_rate_hz: float = 5.0  # >= 5 for the operator view (uav-vlc view mqtt://...)
    queue_size: int = 256  # bounded outgoing queue; overflow drops the oldest (counted)
    keepalive_s: int = 10
    reconnect_backoff_min_s: float = 0.5
    reconnect_backoff_max_s: float = 10.0
    reports_topic: str = ""  # empty = <prefix>/<sysid>/reports (users source = mqtt)

    def __post_init__(self) -> None:
        s = "mqtt"
        if not 1 <= self.port <= 65535:
            raise _err(s, "port", "must be in 1..65535", self.port)
        if self.qos not in (0, 1, 2):
            raise _err(s, "qos", "must be 0, 1 or 2", self.qos)
        _positive(s, "state_rate_hz", self.state_rate_hz)
        if self.queue_size < 1:
            raise _err(s, "queue_size", "must be >= 1", self.queue_size)
        if self.keepalive_s < 1:
            raise _err(s, "keepalive_s", "must be >= 1", self.keepalive_s)
        _positive(s, "reconnect_backoff_min_s", self.reconnect_backoff_min_s)
        if self.reconnect_backoff_max_s < self.reconnect_backoff_min_s:
            raise _err(s, "reconnect_backoff_max_s", "must be >= reconnect_backoff_min_s",
                       self.reconnect_backoff_max_s)
        for k in ("topic_prefix", "reports_topic"):
            v = getattr(self, k)
            if any(c in v for c in "#+") or v.startswith("/"):
                raise _err(s, k, "must not contain '#' or '+' or start with '/'", v)
        if not _HOST.fullmatch(self.host):
            raise _err(s, "host", "must be a host name or an IP address", self.host)
        if self.password and self.password_file:
            raise ConfigError("mqtt.password and mqtt.password_file are both set; use one")
        if (self.password or self.password_file) and not self.username:
            raise ConfigError("mqtt.password needs mqtt.username")
        if (self.tls_ca_file or self.tls_cert_file or self.tls_key_file) and not self.tls:
            raise _err(s, "tls", "must be true when a tls_*_file is set", self.tls)
        if self.tls_key_file and not self.tls_cert_file:
            raise ConfigError("mqtt.tls_key_file needs mqtt.tls_cert_file")
        if self.enabled:
            for k in ("password_file", "tls_ca_file", "tls_cert_file", "tls_key_file"):
                v = getattr(self, k)
                if v and not os.access(v, os.R_OK):
                    raise _err(s, k, "names a file that cannot be read", v)

    def secret(self) -> str:
        """The password (from ``password`` or the first line of ``password_file``)."""
        if self.password_file:
            try:
                with open(self.password_file, encoding="utf-8") as f:
                    return f.readline().rstrip("\r\n")
            except OSError as exc:
                raise ConfigError(f"mqtt.password_file {self.password_file!r} cannot be read: "
                                  f"{exc.strerror}") from exc
        return self.password


#: ``uav-vlc fly`` flags for the broker: ``--mqtt-<key>`` sets ``mqtt.<key>`` (and turns MQTT
#: on). No password flag: a command line is visible to every user of the machine (``ps``).
MQTT_FLAGS: tuple[tuple[str, Any, str], ...] = (
    ("host", str, "broker host name or IP address"),
    ("port", int, "broker port (8883: the usual MQTT over TLS)"),
    ("username", str, "broker login"),
    ("password_file", str, "file whose first line is the password"),
    ("tls", bool, "MQTT over TLS (the broker's certificate and host name are verified)"),
    ("tls_ca_file", str, "CA certificate(s) (PEM) of the broker; default: the system's CAs"),
    ("tls_cert_file", str, "client certificate (PEM)"),
    ("tls_key_file", str, "its private key (PEM)"),
    ("client_id", str, "client id of the persistent session (default uavvlc-<sysid>)"),
)


def add_mqtt_arguments(p: Any) -> None:
    """The ``--mqtt-*`` flags (an argparse parser)."""
    g = p.add_argument_group("MQTT broker (each flag sets the [mqtt] key of its name and turns MQTT on)")
    for key, typ, text in MQTT_FLAGS:
        flag = "--mqtt-" + key.replace("_", "-")
        if typ is bool:
            g.add_argument(flag, dest=f"mqtt_{key}", action="store_true", default=None, help=text)
        else:
            g.add_argument(flag, dest=f"mqtt_{key}", type=typ, default=None,
                           metavar="N" if typ is int else "FILE" if key.endswith("file") else key.upper(),
                           help=text)


def mqtt_overrides(args: Any) -> dict[str, Any]:
    """``[mqtt]`` values from the ``--mqtt-*`` flags given ({} when none)."""
    o = {key: getattr(args, f"mqtt_{key}") for key, _, _ in MQTT_FLAGS
         if getattr(args, f"mqtt_{key}", None) is not None}
    if o:
        o["enabled"] = True
    return o


# RFC 1123 host names (labels of letters, digits, '-', '_' tolerated) or IPv4/IPv6 literals.
_HOST = re.compile(r"(?=.{1,253}$)([A-Za-z0-9_]([A-Za-z0-9_-]{0,61}[A-Za-z0-9_])?\.?)+|"
                   r"\[?[0-9A-Fa-f:.]*:[0-9A-Fa-f:.]*\]?")


@dataclass(frozen=True)
class UsersConfig:
    """Where user positions / CSI come from."""

    source: str = "simulated"  # simulated | mqtt
    report_max_age_s: float = 3.0  # older reports are stale and dropped
    max_range_m: float = 1000.0  # reports farther from home are out of range
    max_csi: float = 1e-2  # a LoS gain above this is physically impossible (out of range)

    def __post_init__(self) -> None:
        if self.source not in ("simulated", "mqtt"):
            raise _err("users", "source", "must be 'simulated' or 'mqtt'", self.source)
        for k in ("report_max_age_s", "max_range_m", "max_csi"):
            _positive("users", k, getattr(self, k))


@dataclass(frozen=True)
class LogConfig:
    """Flight logs."""

    dir: str = "flights"  # a new sub-directory per flight (fly); demo writes into --out
    tlog: bool = True
    plots: bool = True
    level: str = "INFO"

    def __post_init__(self) -> None:
        if self.level.upper() not in ("DEBUG", "INFO", "WARNING", "ERROR"):
            raise _err("log", "level", "must be DEBUG, INFO, WARNING or ERROR", self.level)


@dataclass(frozen=True)
class SafetyConfig:
    """Setpoints the vehicle can be abandoned on (companion crash) and vehicle limits.

    The ``ap_*`` / ``px4_*`` values describe how the autopilot is configured (defaults =
    the values docs/deploy.md asks for); the guard bounds the vehicle's excursion after a
    crash from them (see companion/safety.py)."""

    guard: bool = True  # shape every setpoint (off: send the reference as it is)
    budget_decel_m_s2: float = 2.5  # stopping budget: braking distance at this deceleration
    budget_extra_m: float = 3.0  # ... plus this
    reserve_m: float = 0.5  # kept free in the budget (the vehicle lags its own desired state)
    lead_max_m: float = 1.5  # the position target never points further ahead of the vehicle
    accel_margin: float = 0.4  # planner uses this fraction of a_max (tracking_margin: of V_max)
    ap_guid_timeout_s: float = 0.1  # ArduCopter GUID_TIMEOUT
    ap_wpnav_accel_m_s2: float = 3.5  # WPNAV_ACCEL / 100
    ap_wpnav_accel_z_m_s2: float = 2.5  # WPNAV_ACCEL_Z / 100
    ap_psc_jerk_xy_m_s3: float = 10.0  # PSC_JERK_XY
    ap_psc_jerk_z_m_s3: float = 5.0  # PSC_JERK_Z
    ap_atc_accel_rp_max_deg_s2: float = 1100.0  # ATC_ACCEL_R_MAX / ATC_ACCEL_P_MAX / 100
    ap_angle_max_deg: float = 25.0  # PSC_ANGLE_MAX (ANGLE_MAX / 100 when it is 0): lean limit
    ap_response_lag_s: float = 0.4  # airframe + attitude response behind the desired stop
    px4_of_loss_t_s: float = 0.5  # COM_OF_LOSS_T
    px4_acc_hor_m_s2: float = 3.0  # MPC_ACC_HOR (Hold braking)
    px4_acc_down_m_s2: float = 3.0  # MPC_ACC_DOWN_MAX
    px4_jerk_auto_m_s3: float = 4.0  # MPC_JERK_AUTO
    px4_xy_p: float = 0.95  # MPC_XY_P
    px4_z_p: float = 1.0  # MPC_Z_P
    # The autopilot's parameters above are read at start-up (companion.apparams) and the
    # guard uses the values read; a value docs/deploy.md requires that is wrong or not
    # answered: "refuse" ends the start-up with one line naming it, "warn" logs it and flies.
    param_check: str = "refuse"
    param_timeout_s: float = 1.0  # wait per PARAM_REQUEST_READ try (mission s)
    param_retries: int = 3

    def __post_init__(self) -> None:
        s = "safety"
        for f in fields(self):
            if f.name not in ("guard", "param_check"):
                _positive(s, f.name, getattr(self, f.name))
        if self.param_check not in ("refuse", "warn"):
            raise _err(s, "param_check", 'must be "refuse" or "warn"', self.param_check)
        if not 0.1 <= self.accel_margin <= 1.0:
            raise _err(s, "accel_margin", "must be in [0.1, 1]", self.accel_margin)
        if not 0.1 <= self.ap_guid_timeout_s <= 5.0:
            raise _err(s, "ap_guid_timeout_s", "must be in [0.1, 5] (GUID_TIMEOUT range)",
                       self.ap_guid_timeout_s)


@dataclass(frozen=True)
class CompanionConfig:
    """The whole configuration."""

    link: LinkConfig = field(default_factory=LinkConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    leds: LedConfig = field(default_factory=LedConfig)
    mqtt: MqttConfig = field(default_factory=MqttConfig)
    users: UsersConfig = field(default_factory=UsersConfig)
    log: LogConfig = field(default_factory=LogConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    def with_(self, **sections: dict[str, Any]) -> CompanionConfig:
        """Copy with values replaced, validated like the file: ``cfg.with_(link={"url": u})``."""
        return from_dict(_merge(to_dict(self), sections))

    def to_toml(self) -> str:
        """The effective configuration as TOML (every key, in file order; secrets masked)."""
        lines: list[str] = []
        for sec in fields(self):
            lines.append(f"[{sec.name}]")
            obj = getattr(self, sec.name)
            for f in fields(obj):
                v = getattr(obj, f.name)
                if (sec.name, f.name) in _SECRETS and v:
                    lines.append(f"# {f.name} = (set, not shown)")
                    continue
                lines.append(f"{f.name} = {_toml_value(v)}")
            lines.append("")
        return "\n".join(lines)


_SECRETS = {("mqtt", "password")}

SECTIONS: dict[str, type] = {
    "link": LinkConfig, "mission": MissionConfig, "leds": LedConfig,
    "mqtt": MqttConfig, "users": UsersConfig, "log": LogConfig, "safety": SafetyConfig,
}


def _positive(section: str, key: str, v: Any) -> None:
    if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
        raise _err(section, key, "must be a finite number > 0", v)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    s = str(v).replace("\\", "\\\\").replace('"', '\\"')
    return f'"{s}"'


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = {k: dict(v) for k, v in base.items()}
    for sec, vals in over.items():
        if sec not in SECTIONS:
            raise ConfigError(f"unknown config section [{sec}]; known: {', '.join(SECTIONS)}")
        if not isinstance(vals, dict):
            raise ConfigError(f"[{sec}] must be a table, got {vals!r}")
        out.setdefault(sec, {}).update(vals)
    return out


def to_dict(cfg: CompanionConfig) -> dict[str, dict[str, Any]]:
    return {s.name: {f.name: getattr(getattr(cfg, s.name), f.name)
                     for f in fields(getattr(cfg, s.name))} for s in fields(cfg)}


def _coerce(section: str, key: str, typ: Any, v: Any) -> Any:
    if typ is bool:
        if not isinstance(v, bool):
            raise _err(section, key, "must be true or false", v)
        return v
    if typ is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise _err(section, key, "must be an integer", v)
        return v
    if typ is float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise _err(section, key, "must be a number", v)
        if not math.isfinite(v):
            raise _err(section, key, "must be finite", v)
        return float(v)
    if typ is str:
        if not isinstance(v, str):
            raise _err(section, key, "must be a string", v)
        return v
    return v


def from_dict(d: dict[str, Any]) -> CompanionConfig:
    """Build and validate a config from nested dicts; unknown keys are errors."""
    kwargs: dict[str, Any] = {}
    for sec, vals in d.items():
        if sec not in SECTIONS:
            raise ConfigError(f"unknown config section [{sec}]; known: {', '.join(SECTIONS)}")
        if not isinstance(vals, dict):
            raise ConfigError(f"[{sec}] must be a table, got {vals!r}")
        typ = SECTIONS[sec]
        hints = get_type_hints(typ)
        valid = {f.name for f in fields(typ)}
        clean: dict[str, Any] = {}
        for k, v in vals.items():
            if k not in valid:
                raise ConfigError(f"unknown config key {sec}.{k}")
            clean[k] = _coerce(sec, k, hints[k], v)
        try:
            kwargs[sec] = typ(**clean)
        except ConfigError:
            raise
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"[{sec}]: {exc}") from exc
    return CompanionConfig(**kwargs)


def load(path: str | Path | None, overrides: dict[str, dict[str, Any]] | None = None) -> CompanionConfig:
    """Load a TOML file (or defaults when ``path`` is None) and apply CLI overrides."""
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        try:
            raw = p.read_bytes()
        except OSError as exc:
            raise ConfigError(f"cannot read config file {str(p)!r}: {exc.strerror}") from exc
        try:
            text = raw.decode("utf-8")  # TOML is UTF-8 (its specification)
        except UnicodeDecodeError as exc:
            line = raw.count(b"\n", 0, exc.start) + 1
            raise ConfigError(f"config file {str(p)!r} is not UTF-8 text: byte "
                              f"{raw[exc.start]:#04x} on line {line} (TOML files are UTF-8)") from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config file {str(p)!r} is not valid TOML: {exc}") from exc
    cfg = from_dict(data)
    if overrides:
        cfg = from_dict(_merge(to_dict(cfg), {k: v for k, v in overrides.items() if v}))
    return cfg


__all__ = ["CompanionConfig", "LedConfig", "LinkConfig", "LogConfig", "MissionConfig",
           "MqttConfig", "SafetyConfig", "UsersConfig", "from_dict", "load", "replace", "to_dict"]
