"""What ``uav-vlc reproduce`` runs: the paper's printed numbers and the presets (sizes of one
reproduction, sweep values)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from vlc.params import SystemParams, profile

PROFILES = ("physical", "paper")  # the reproduction's profiles (the field profile is docs/field.md's)

# The paper's printed numbers (000_ecd6fc1863a3529d.txt): Table I (EE, "bps/Watts") at
# N = 1, 10, 20, and the comparisons stated in the abstract and Sec. IV.
PAPER_TABLE1: dict[str, tuple[float, float, float]] = {
    "meta-sac": (2.37, 3.41, 4.93),
    "sac": (1.85, 2.62, 3.82),
    "ppo": (1.34, 2.11, 2.94),
    "random": (0.46, 1.13, 1.91),
}
PAPER_HEADLINES: dict[str, tuple[float, str]] = {
    "rate_n10_vs_n1": (47.0, "sum rate, N = 10 vs N = 1 (abstract, Fig. 4)"),
    "ee_n10_vs_n1": (34.0, "EE, N = 10 vs N = 1 (abstract, Fig. 5)"),
    "power_n10_vs_n1": (8.0, "P_tot, N = 10 vs N = 1 (abstract)"),
    "power_meta_vs_sac": (-65.0, "P_tot, Meta-SAC vs SAC (Fig. 2)"),
    "power_n10_vs_n1_k10": (40.0, "P_tot, N = 10 vs N = 1 at K = 10 (Fig. 3)"),
    "power_n10_vs_n1_k30": (8.0, "P_tot, N = 10 vs N = 1 at K = 30: 'under 8 %' (Fig. 3)"),
}
TABLE_POLICIES = ("meta-sac", "sac", "ppo", "random", "greedy", "oracle")
LEARNED = ("meta-sac", "sac")


@dataclass(frozen=True)
class Preset:
    """Sizes of one reproduction. Sweep values are factors of the profile's nominal value
    (``*_factors``) unless an explicit list is given for the profile (``users``)."""

    name: str
    profiles: tuple[str, ...] = PROFILES
    leds: tuple[int, ...] = (1, 10, 20)
    tasks: int = 20  # held-out tasks per Table I run
    sweep_tasks: int = 10  # per run of Figs. 3-5
    oracle_tasks: int = 4  # per oracle run (Table I and sweeps), see oracle_tasks_by_profile
    oracle_tasks_by_profile: dict[str, int] = field(default_factory=lambda: {"paper": 2})
    oracle_sweep_tasks: int = 3  # per oracle run in Figs. 3-5
    reuse_committed_ppo: bool = True  # vlc/models/ppo_<profile>_n<N>_k<K>.zip when present
    n_slots: int | None = None  # None: the profile's L
    ppo_steps: int = 100_000
    seed: int = 2026
    table_policies: tuple[str, ...] = TABLE_POLICIES
    sweep_policies: tuple[str, ...] = ("greedy", "oracle", "meta-sac")
    oracle_in_sweeps: bool = True
    oracle_sweep_profiles: tuple[str, ...] = ("physical",)  # the oracle is too slow at K = 30
    # OracleAllocator options per profile (a cheaper hover search where a slot costs seconds)
    oracle_kwargs: dict[str, dict[str, Any]] = field(default_factory=lambda: {
        "physical": {"replan_m": 5.0, "hover_kwargs": {"grid_xy": 3, "grid_z": 2, "refine_iters": 3,
                                                       "led_swaps": False}},
        "paper": {"replan_m": 20.0, "hover_kwargs": {"grid_xy": 3, "grid_z": 2, "refine_iters": 2,
                                                     "led_swaps": False}}})
    # K values per profile; the physical set adds the paper's K = 10 and 30 (Fig. 3's claims)
    users: dict[str, tuple[int, ...]] = field(default_factory=lambda: {
        "paper": (5, 10, 15, 20, 25, 30), "physical": (1, 2, 4, 6, 8, 10, 30)})
    oracle_users_max: int = 10  # the oracle's hover search takes seconds per slot beyond this K
    user_factors: tuple[float, ...] = (0.25, 0.5, 1.0, 1.5, 2.0)
    p_max_factors: tuple[float, ...] = (0.5, 0.75, 1.0, 1.5, 2.0)
    r_min_factors: tuple[float, ...] = (0.25, 0.5, 1.0, 1.5, 2.0)
    # Pinned runs (profile, policy, N): each evaluated once more on its own ``pin_tasks``
    # held-out tasks (a learned policy: its first seed's model only), with the per-task values
    # in results.json, so a test can recompute them cheaply and compare
    # (tests/vlc/experiments/test_pinned_results.py). Separate runs: the environment draws
    # the CSI noise of a batch of tasks together, so the first tasks of a 20-task run are not
    # a 5-task run.
    pins: tuple[tuple[str, str, int], ...] = (("physical", "greedy", 10), ("physical", "meta-sac", 10))
    pin_tasks: int = 5  # MIN_N_BOOT: the fewest tasks with an interval


_CHEAP_ORACLE: dict[str, Any] = {"replan_m": 1e9, "hover_kwargs": {
    "grid_xy": 2, "grid_z": 1, "refine_iters": 0, "led_swaps": False}}
PRESETS: dict[str, Preset] = {
    "smoke": Preset(name="smoke", tasks=3, sweep_tasks=2, oracle_tasks=1, oracle_tasks_by_profile={},
                    oracle_sweep_tasks=1,
                    n_slots=4, ppo_steps=2048,
                    users={"paper": (10, 30)}, user_factors=(0.5, 1.0), p_max_factors=(0.5, 1.0),
                    r_min_factors=(0.5, 1.0), oracle_sweep_profiles=(),
                    oracle_kwargs={"physical": _CHEAP_ORACLE, "paper": _CHEAP_ORACLE}),
    "full": Preset(name="full"),  # PPO trained here only where no committed model exists
}


def preset_params(prof: str, preset: Preset, **overrides: Any) -> SystemParams:
    from vlc.experiments.evaluate import params_for

    return params_for(prof, n_slots=preset.n_slots, **overrides)


def sweep_values(prof: str, preset: Preset, which: str) -> list[float]:
    base = profile(prof)
    if which == "users":
        if prof in preset.users:
            return [float(k) for k in preset.users[prof]]
        k0 = base.comm.n_users
        return sorted({float(max(1, round(f * k0))) for f in preset.user_factors})
    if which == "p_max":
        return [round(f * base.comm.p_max_w, 6) for f in preset.p_max_factors]
    if which == "r_min":
        return [round(f * base.comm.r_min_bit_s_hz, 6) for f in preset.r_min_factors]
    raise ValueError(f"unknown sweep {which!r}")
