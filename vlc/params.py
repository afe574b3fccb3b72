"""Parameters of the UAV-MIMO-VLC system: frozen, validated, units in field names.

Two profiles (DESIGN 3.5):

- ``physical`` (default): Zeng et al. (TWC 2019) rotorcraft, high-power LEDs, physical
  photodiode noise. K, R_min and the hotspot size come from the feasibility study
  (``benchmarks/feasibility.py``, written up in ``docs/model.md``).
- ``paper``: the numbers printed in the paper, with errata E1-E10 applied, and a
  normalised noise level chosen so that P1 is feasible.

Every number's source is listed in ``docs/model.md``. Symbols follow the paper; where the
paper reuses a letter (E3) the code uses distinct names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

RateModel = Literal["shannon", "imdd"]
PROFILES = ("physical", "paper", "field", "field-ambient")


def _check_finite(obj: Any) -> None:
    for f in fields(obj):
        v = getattr(obj, f.name)
        vals = v if isinstance(v, tuple) else (v,)
        for x in vals:
            if isinstance(x, bool) or not isinstance(x, int | float):
                continue
            if not math.isfinite(x):
                raise ValueError(f"{type(obj).__name__}.{f.name} must be finite, got {v!r}")


def _positive(obj: Any, *names: str) -> None:
    for n in names:
        v = getattr(obj, n)
        if not v > 0:
            raise ValueError(f"{type(obj).__name__}.{n} must be > 0, got {v!r}")


def _nonnegative(obj: Any, *names: str) -> None:
    for n in names:
        v = getattr(obj, n)
        if not v >= 0:
            raise ValueError(f"{type(obj).__name__}.{n} must be >= 0, got {v!r}")


@dataclass(frozen=True)
class OpticsParams:
    """LED array and photodiode receiver optics (DESIGN 3.1)."""

    pd_area_m2: float = 1e-4  # A_VLC = 1 cm^2
    fov_deg: float = 60.0  # Psi_c, receiver field of view (half angle)
    refractive_index: float = 1.5  # n_R of the optical concentrator
    half_power_angle_deg: float = 60.0  # Phi_1/2 of each LED
    responsivity_a_per_w: float = 0.53  # R_pd of the photodiode
    eo_efficiency_w_per_a: float = 1.0  # eta_eo, LED electro-optical efficiency
    led_tilt_deg: float = 30.0  # tilt of LEDs 1..N-1 away from nadir (E7)
    csi_error_rel: float = 0.05  # delta_csi: |e_nk| <= delta_csi |h_nk| (E4)
    user_height_m: float = 0.0  # z_k of the photodiodes

    def __post_init__(self) -> None:
        _check_finite(self)
        _positive(self, "pd_area_m2", "refractive_index", "responsivity_a_per_w",
                  "eo_efficiency_w_per_a")
        _nonnegative(self, "csi_error_rel")
        if not 0 < self.fov_deg <= 90:
            raise ValueError(f"OpticsParams.fov_deg must be in (0, 90], got {self.fov_deg!r}")
        if not 0 < self.half_power_angle_deg < 90:
            raise ValueError(
                f"OpticsParams.half_power_angle_deg must be in (0, 90), got {self.half_power_angle_deg!r}"
            )
        if not 0 <= self.led_tilt_deg < 90:
            raise ValueError(f"OpticsParams.led_tilt_deg must be in [0, 90), got {self.led_tilt_deg!r}")
        if self.csi_error_rel >= 1:
            raise ValueError(f"OpticsParams.csi_error_rel must be < 1, got {self.csi_error_rel!r}")

    @property
    def lambertian_order(self) -> float:
        """m = -ln 2 / ln cos(Phi_1/2); 1 for Phi_1/2 = 60 deg."""
        return -math.log(2.0) / math.log(math.cos(math.radians(self.half_power_angle_deg)))

    @property
    def concentrator_gain(self) -> float:
        """g = n_R^2 / sin^2(Psi_c); 3 for n_R = 1.5, Psi_c = 60 deg."""
        return self.refractive_index**2 / math.sin(math.radians(self.fov_deg)) ** 2


@dataclass(frozen=True)
class LedParams:
    """LED drive currents, dimming and LED power model (DESIGN 3.2, 3.4, E5)."""

    n_leds: int = 10  # N
    i_low_a: float = 0.0  # I_l
    i_dc0_a: float = 0.5  # I_0, the bias giving 100 % of nominal brightness
    i_high_a: float = 1.0  # I_h
    v_led_v: float = 3.5  # forward voltage V_led
    zeta_amp: float = 1.2  # amplifier factor (paper's zeta double-dot)
    phi_conv: float = 1.0  # DC conversion factor (paper's varphi)
    dimming_eta: float = 0.5  # target dimming level eta in (0, 1]

    def __post_init__(self) -> None:
        _check_finite(self)
        if isinstance(self.n_leds, bool) or not isinstance(self.n_leds, int) or self.n_leds < 1:
            raise ValueError(f"LedParams.n_leds must be an integer >= 1, got {self.n_leds!r}")
        _nonnegative(self, "i_low_a", "zeta_amp", "phi_conv")
        _positive(self, "v_led_v")
        if not self.i_low_a <= self.i_dc0_a <= self.i_high_a or self.i_low_a == self.i_high_a:
            raise ValueError(
                "LedParams currents must satisfy i_low_a <= i_dc0_a <= i_high_a with "
                f"i_low_a < i_high_a, got ({self.i_low_a!r}, {self.i_dc0_a!r}, {self.i_high_a!r})"
            )
        if not 0 < self.dimming_eta <= 1:
            raise ValueError(f"LedParams.dimming_eta must be in (0, 1], got {self.dimming_eta!r}")


@dataclass(frozen=True)
class CommParams:
    """Link budget, QoS and transmit-power budget (DESIGN 3.3, 3.5)."""

    n_users: int = 4  # K
    r_min_bit_s_hz: float = 0.5  # R_min (C1); physical default from the feasibility study
    p_max_w: float = 40.0  # P_max on transmit power P_led + P_cir (C2, E6); feasibility study
    bandwidth_hz: float = 2e6  # B: modulation bandwidth of a phosphor white LED (docs/model.md)
    noise_var_a2: float = 2e-15  # sigma^2 = N0 B, N0 = 1e-21 A^2/Hz
    rate_model: RateModel = "shannon"
    sic_check: bool = False  # a user's rate is the min over the users that decode it
    p_cir_fixed_w: float = 1.0  # circuit power, fixed part
    p_cir_per_led_w: float = 0.1  # circuit power per active LED

    def __post_init__(self) -> None:
        _check_finite(self)
        if isinstance(self.n_users, bool) or not isinstance(self.n_users, int) or self.n_users < 1:
            raise ValueError(f"CommParams.n_users must be an integer >= 1, got {self.n_users!r}")
        _nonnegative(self, "r_min_bit_s_hz", "p_cir_fixed_w", "p_cir_per_led_w")
        _positive(self, "p_max_w", "bandwidth_hz", "noise_var_a2")
        if self.rate_model not in ("shannon", "imdd"):
            raise ValueError(f"CommParams.rate_model must be 'shannon' or 'imdd', got {self.rate_model!r}")


@dataclass(frozen=True)
class RotorParams:
    """Rotary-wing propulsion model of Zeng, Xu, Zhang (TWC 2019), Table I defaults."""

    profile_drag_coeff: float = 0.012  # delta
    air_density_kg_m3: float = 1.225  # rho
    rotor_solidity: float = 0.05  # s
    rotor_disc_area_m2: float = 0.503  # A
    blade_angular_velocity_rad_s: float = 300.0  # Omega
    rotor_radius_m: float = 0.4  # R
    induced_power_correction: float = 0.1  # k
    aircraft_weight_n: float = 20.0  # W
    fuselage_drag_ratio: float = 0.6  # d0
    avionics_power_w: float = 15.0  # constant load beside propulsion (battery model only)

    def __post_init__(self) -> None:
        _check_finite(self)
        _positive(self, "profile_drag_coeff", "air_density_kg_m3", "rotor_solidity",
                  "rotor_disc_area_m2", "blade_angular_velocity_rad_s", "rotor_radius_m",
                  "aircraft_weight_n")
        _nonnegative(self, "induced_power_correction", "fuselage_drag_ratio", "avionics_power_w")

    @property
    def tip_speed_m_s(self) -> float:
        """U_tip = Omega R."""
        return self.blade_angular_velocity_rad_s * self.rotor_radius_m

    @property
    def blade_profile_power_w(self) -> float:
        """P0 = delta/8 rho s A Omega^3 R^3 (79.86 W with Zeng's table)."""
        return (self.profile_drag_coeff / 8.0 * self.air_density_kg_m3 * self.rotor_solidity
                * self.rotor_disc_area_m2 * self.blade_angular_velocity_rad_s**3
                * self.rotor_radius_m**3)

    @property
    def induced_power_w(self) -> float:
        """Pi = (1 + k) W^1.5 / sqrt(2 rho A) (88.63 W with Zeng's table)."""
        return ((1.0 + self.induced_power_correction) * self.aircraft_weight_n**1.5
                / math.sqrt(2.0 * self.air_density_kg_m3 * self.rotor_disc_area_m2))

    @property
    def mean_induced_velocity_m_s(self) -> float:
        """v0 = sqrt(W / (2 rho A)), the mean rotor induced velocity in hover."""
        return math.sqrt(self.aircraft_weight_n / (2.0 * self.air_density_kg_m3 * self.rotor_disc_area_m2))


@dataclass(frozen=True)
class FlightParams:
    """Slots, trajectory limits and geofence (C4-C7), ENU metres with origin at home."""

    slot_s: float = 1.0  # tau
    n_slots: int = 60  # L, slots of one mission (episode)
    v_max_m_s: float = 10.0  # V_max (E9)
    a_max_m_s2: float = 6.0  # a_max
    box_min_m: tuple[float, float, float] = (-60.0, -60.0, 5.0)  # q_min (hover >= 6 m with the margin)
    box_max_m: tuple[float, float, float] = (60.0, 60.0, 40.0)  # q_max
    box_margin_m: float = 1.0  # planner keeps this far inside the box
    home_m: tuple[float, float, float] = (0.0, 0.0, 15.0)  # mission start/end point above launch
    # How the companion executes a velocity wish (the MDP models it, vlc/env/batched.py): the
    # wish decided in slot l is flown from the next slot boundary (companion/slots.py plans
    # from there), by a planner limited to these fractions of V_max and a_max (the companion's
    # mission.tracking_margin and safety.accel_margin). 0 / 1.0 / 1.0: the paper's MDP.
    actuation_delay_slots: int = 1
    plan_speed_fraction: float = 0.7
    plan_accel_fraction: float = 0.4

    def __post_init__(self) -> None:
        _check_finite(self)
        _positive(self, "slot_s", "v_max_m_s", "a_max_m_s2")
        _nonnegative(self, "box_margin_m")
        if self.actuation_delay_slots not in (0, 1) or isinstance(self.actuation_delay_slots, bool):
            raise ValueError(f"FlightParams.actuation_delay_slots must be 0 or 1, got {self.actuation_delay_slots!r}")
        for name in ("plan_speed_fraction", "plan_accel_fraction"):
            if not 0.1 <= getattr(self, name) <= 1.0:
                raise ValueError(f"FlightParams.{name} must be in [0.1, 1], got {getattr(self, name)!r}")
        if isinstance(self.n_slots, bool) or not isinstance(self.n_slots, int) or self.n_slots < 2:
            raise ValueError(f"FlightParams.n_slots must be an integer >= 2, got {self.n_slots!r}")
        for name in ("box_min_m", "box_max_m", "home_m"):
            v = getattr(self, name)
            if len(v) != 3:
                raise ValueError(f"FlightParams.{name} must have 3 components, got {v!r}")
        for i in range(3):
            lo = self.box_min_m[i] + self.box_margin_m
            hi = self.box_max_m[i] - self.box_margin_m
            if not lo < hi:
                raise ValueError(
                    f"FlightParams box is empty after the margin on axis {i}: "
                    f"box_min_m={self.box_min_m!r}, box_max_m={self.box_max_m!r}, margin {self.box_margin_m!r}"
                )
            if not lo <= self.home_m[i] <= hi:
                raise ValueError(f"FlightParams.home_m={self.home_m!r} lies outside the box with margin")


@dataclass(frozen=True)
class TaskParams:
    """Distribution of tasks (user layouts and mobility) an allocator is trained on."""

    hotspot_radius_m: float = 5.0  # users uniform in a disc of this radius (feasibility study)
    hotspot_center_max_m: float = 30.0  # hotspot centre uniform within this distance of home
    user_speed_max_m_s: float = 1.0  # users walk at constant speed up to this (random heading)

    def __post_init__(self) -> None:
        _check_finite(self)
        _positive(self, "hotspot_radius_m")
        _nonnegative(self, "hotspot_center_max_m", "user_speed_max_m_s")


@dataclass(frozen=True)
class FieldRanges:
    """Ranges the ``field`` profile draws each task's hidden conditions from
    (vlc/field.py ``sample_conditions``; sources in docs/field.md)."""

    payload_max_kg: float = 1.2  # payload uniform in [0, max] beside the airframe's W
    drag_area_m2: tuple[float, float] = (0.015, 0.12)  # equivalent flat-plate area S_FP, uniform
    wind_distribution: str = "uniform"  # steady wind speed: "uniform" [0, max] or "rayleigh" (mean wind_mean_m_s)
    wind_mean_m_s: float = 4.5  # mean of the Rayleigh-distributed steady wind speed
    wind_max_m_s: float = 10.0  # operating limit: faster steady winds are redrawn
    gust_scale: float = 1.0  # factor on the Dryden low-altitude gust intensity
    wind_estimate_std_m_s: float = 0.5  # autopilot wind-estimate error per axis (normal)
    csi_error_rel: tuple[float, float] = (0.01, 0.15)  # this sortie's delta_csi, uniform
    # the receivers' noise variance relative to comm.noise_var_a2 (ambient light), log-uniform;
    # (1, 1): the design noise on every sortie (the field profile), field-ambient: docs/field.md
    noise_rel: tuple[float, float] = (1.0, 1.0)

    def __post_init__(self) -> None:
        _check_finite(self)
        _nonnegative(self, "payload_max_kg", "wind_mean_m_s", "wind_max_m_s", "gust_scale",
                      "wind_estimate_std_m_s")
        if self.wind_distribution not in ("rayleigh", "uniform"):
            raise ValueError(f"FieldRanges.wind_distribution must be 'rayleigh' or 'uniform', "
                             f"got {self.wind_distribution!r}")
        for name in ("drag_area_m2", "csi_error_rel"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi or (name == "csi_error_rel" and hi >= 1):
                raise ValueError(f"FieldRanges.{name} must be 0 < min <= max"
                                 f"{' < 1' if name == 'csi_error_rel' else ''}, got {getattr(self, name)!r}")
        lo, hi = self.noise_rel
        if not 0 < lo <= hi <= 1:
            raise ValueError(f"FieldRanges.noise_rel must be 0 < min <= max <= 1 (the design noise is the "
                             f"brightest sortie's), got {self.noise_rel!r}")


@dataclass(frozen=True)
class SystemParams:
    """All parameters of one configuration. Use :func:`profile` to build one."""

    name: str = "physical"
    optics: OpticsParams = field(default_factory=OpticsParams)
    led: LedParams = field(default_factory=LedParams)
    comm: CommParams = field(default_factory=CommParams)
    rotor: RotorParams = field(default_factory=RotorParams)
    flight: FlightParams = field(default_factory=FlightParams)
    task: TaskParams = field(default_factory=TaskParams)
    field_ranges: FieldRanges | None = None  # the field profile's hidden per-task conditions (vlc/field.py)

    def with_(self, **groups: dict[str, Any]) -> SystemParams:
        """Copy with fields of sub-groups replaced: ``p.with_(led={"n_leds": 20})``."""
        out = self
        for group, changes in groups.items():
            if group not in ("optics", "led", "comm", "rotor", "flight", "task", "field_ranges"):
                raise ValueError(f"unknown parameter group {group!r}")
            sub = getattr(out, group)
            if sub is None:
                raise ValueError(f"profile {out.name!r} has no {group!r} group")
            valid = {f.name for f in fields(sub)}
            for k in changes:
                if k not in valid:
                    raise ValueError(f"unknown parameter {group}.{k}")
            out = replace(out, **{group: replace(sub, **changes)})
        return out

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name}
        for g in ("optics", "led", "comm", "rotor", "flight", "task"):
            sub = getattr(self, g)
            out[g] = {f.name: getattr(sub, f.name) for f in fields(sub)}
        if self.field_ranges is not None:  # absent otherwise: the other profiles' dicts are unchanged
            out["field_ranges"] = {f.name: getattr(self.field_ranges, f.name) for f in fields(self.field_ranges)}
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SystemParams:
        groups = {"optics": OpticsParams, "led": LedParams, "comm": CommParams,
                  "rotor": RotorParams, "flight": FlightParams, "task": TaskParams}
        kwargs: dict[str, Any] = {"name": str(d.get("name", "custom"))}
        for g, typ in groups.items():
            sub = dict(d.get(g, {}))
            valid = {f.name for f in fields(typ)}
            for k, v in sub.items():
                if k not in valid:
                    raise ValueError(f"unknown parameter {g}.{k}")
                if isinstance(v, list):
                    sub[k] = tuple(v)
            kwargs[g] = typ(**sub)
        if d.get("field_ranges") is not None:
            sub = dict(d["field_ranges"])
            valid = {f.name for f in fields(FieldRanges)}
            for k, v in sub.items():
                if k not in valid:
                    raise ValueError(f"unknown parameter field_ranges.{k}")
                if isinstance(v, list):
                    sub[k] = tuple(v)
            kwargs["field_ranges"] = FieldRanges(**sub)
        return cls(**kwargs)


def physical() -> SystemParams:
    """The default profile: physical units and noise (DESIGN 3.5)."""
    return SystemParams(name="physical")


def paper() -> SystemParams:
    """The paper's printed numbers with errata E1-E10 applied (DESIGN 3.5, 3.6)."""
    return SystemParams(
        name="paper",
        optics=OpticsParams(
            pd_area_m2=1e-4, fov_deg=60.0, refractive_index=1.5, half_power_angle_deg=60.0,
            responsivity_a_per_w=0.53, eo_efficiency_w_per_a=1.0, led_tilt_deg=30.0,
            csi_error_rel=0.05,
        ),
        led=LedParams(n_leds=10, i_low_a=0.0, i_dc0_a=5e-3, i_high_a=10e-3, v_led_v=3.5,
                      zeta_amp=1.2, phi_conv=1.0, dimming_eta=0.5),
        comm=CommParams(n_users=30, r_min_bit_s_hz=2.0, p_max_w=20.0, bandwidth_hz=20e6,
                        noise_var_a2=1e-36, rate_model="shannon"),  # robust feasibility study (docs/model.md)
        # Paper's propulsion set with E8: R_U = 0.5 m (A_U = 0.79 m^2), k = 0.1.
        rotor=RotorParams(profile_drag_coeff=0.012, air_density_kg_m3=1.225,
                          rotor_solidity=0.05, rotor_disc_area_m2=0.79,
                          blade_angular_velocity_rad_s=400.0, rotor_radius_m=0.5,
                          induced_power_correction=0.1, aircraft_weight_n=100.0,
                          fuselage_drag_ratio=0.3),
        flight=FlightParams(slot_s=1.0, n_slots=60, v_max_m_s=10.0, a_max_m_s2=6.0,
                            box_min_m=(-75.0, -75.0, 5.0), box_max_m=(75.0, 75.0, 100.0),
                            box_margin_m=1.0, home_m=(0.0, 0.0, 30.0), actuation_delay_slots=0,
                            plan_speed_fraction=1.0, plan_accel_fraction=1.0),  # the paper's MDP
        task=TaskParams(hotspot_radius_m=25.0, hotspot_center_max_m=40.0, user_speed_max_m_s=1.0),
    )


def field_profile() -> SystemParams:
    """The physical profile flown in field conditions (docs/field.md): each task also draws
    hidden conditions (payload, drag area, wind and gusts, the autopilot's wind-estimate
    error, the CSI-error level) from :class:`FieldRanges`; ``optics.csi_error_rel`` is the
    design bound the baselines' robust margins assume (the upper end of the range)."""
    ranges = FieldRanges()
    return SystemParams(name="field", optics=OpticsParams(csi_error_rel=ranges.csi_error_rel[1]),
                        field_ranges=ranges)


def field_ambient_profile() -> SystemParams:
    """The field profile with the receivers' ambient light drawn per sortie as well
    (docs/field.md, "ambient light"): the noise variance is ``noise_rel`` x the design
    ``comm.noise_var_a2`` (the brightest sortie), log-uniform over 20 dB; the baselines'
    robust split still assumes the design noise."""
    ranges = FieldRanges(noise_rel=(0.01, 1.0))
    return SystemParams(name="field-ambient", optics=OpticsParams(csi_error_rel=ranges.csi_error_rel[1]),
                        field_ranges=ranges)


def profile(name: str = "physical") -> SystemParams:
    """Return the named profile; a bad name is a one-line ``ValueError``."""
    if name == "physical":
        return physical()
    if name == "paper":
        return paper()
    if name == "field":
        return field_profile()
    if name == "field-ambient":
        return field_ambient_profile()
    raise ValueError(f"unknown profile {name!r}; choose one of {', '.join(PROFILES)}")
