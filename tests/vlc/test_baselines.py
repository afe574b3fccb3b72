"""Greedy and random baselines: constraints, the closed-form power split, robustness."""


import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vlc.alloc.baselines import GreedyAllocator, RandomAllocator, hover_point
from vlc.alloc.types import Allocator, Observation
from vlc.channel import estimate, led_directions, los_gain
from vlc.dimming import hybrid_dimming, peak_swing_a
from vlc.noma import rates
from vlc.params import profile
from vlc.system import evaluate_slot


def _scene(p, rng, k=None, offset_m=0.0):
    """Users in the hotspot disc around a random centre; UAV at the greedy hover point."""
    k = k or p.comm.n_users
    c = rng.uniform(-20.0, 20.0, 2)
    rad = p.task.hotspot_radius_m * np.sqrt(rng.uniform(size=k))
    ang = rng.uniform(0.0, 2.0 * np.pi, k)
    users = np.zeros((k, 3))
    users[:, 0] = c[0] + rad * np.cos(ang)
    users[:, 1] = c[1] + rad * np.sin(ang)
    uav = hover_point(users, p) + rng.normal(0.0, offset_m, 3)
    h = los_gain(uav, users, led_directions(p.led.n_leds, p.optics.led_tilt_deg), p.optics)
    return users, uav, h


def test_greedy_meets_r_min_exactly_with_perfect_csi():
    # With delta_csi = 0 the closed-form split gives every served user exactly R_min
    # (the recursion p_k^2 = gamma (sum_after p_i^2 + sigma^2 / (c g_k)^2) is tight).
    # A compact hotspot (3 m) keeps every user strong enough to be served at N = 10.
    p = profile("physical").with_(optics={"csi_error_rel": 0.0}, task={"hotspot_radius_m": 3.0})
    rng = np.random.default_rng(3)
    users, uav, h = _scene(p, rng)
    alloc = GreedyAllocator(p).decide(Observation(h, uav, np.zeros(3), 30, users))
    r = rates(h, alloc.precoder_a, alloc.led_mask, p.comm, p.optics, order=alloc.sic_order)
    served = np.abs(alloc.precoder_a).sum(axis=0) > 0
    assert served.all()
    np.testing.assert_allclose(r[served], p.comm.r_min_bit_s_hz, rtol=1e-9)


@pytest.mark.parametrize("n_leds", [1, 10, 20])
@pytest.mark.parametrize("prof", ["physical", "paper"])
def test_greedy_respects_hard_limits(prof, n_leds):
    p = profile(prof).with_(led={"n_leds": n_leds})
    n_active, i_dc = hybrid_dimming(p.led.dimming_eta, n_leds, p.led)
    swing = peak_swing_a(i_dc, p.led)
    greedy = GreedyAllocator(p)
    rng = np.random.default_rng(n_leds)
    for _ in range(20):
        users, uav, h = _scene(p, rng, offset_m=3.0)
        h_hat = estimate(h, rng, p.optics)
        v0 = rng.uniform(-5, 5, 3)
        a = greedy.decide(Observation(h_hat, uav, v0, 40, users))
        assert a.precoder_a.shape == (n_leds, p.comm.n_users) and a.led_mask.shape == (n_leds,)
        assert a.n_active == n_active and a.i_dc_a == i_dc  # C8 via vlc.dimming
        assert np.all(np.abs(a.precoder_a).sum(axis=1) <= swing * (1 + 1e-12))  # C3
        assert np.all(a.precoder_a[~a.led_mask] == 0)
        m = evaluate_slot(h, h_hat, a.precoder_a, a.led_mask, a.i_dc_a, p, order=a.sic_order)
        assert float(m.p_tx_w) <= p.comm.p_max_w * (1 + 1e-12) or np.all(a.precoder_a == 0)  # C2
        assert np.linalg.norm(a.velocity_wish_m_s) <= p.flight.v_max_m_s + 1e-9  # C7
        assert np.linalg.norm(a.velocity_wish_m_s - v0) <= p.flight.a_max_m_s2 * p.flight.slot_s + 1e-9  # C6
        assert sorted(a.sic_order.tolist()) == list(range(p.comm.n_users))


@pytest.mark.parametrize("radius_m", [3.0, 20.0])
def test_greedy_served_users_meet_r_min_on_the_true_channel(radius_m):
    # Decisions are made on h_hat = h (1 + delta u), |u| <= 1; the (1 + delta)^2 noise margin
    # makes every served user's true rate >= R_min whatever the error draw. Greedy keeps C2,
    # C3 and C8 by construction (test above), so a slot is feasible exactly when every user
    # is served: evaluate_slot's verdict must agree with that, slot by slot. With a compact
    # 3 m hotspot every user is served (as with perfect CSI in the first test), so every
    # slot is feasible; a 20 m hotspot is wider than the FOV footprint of one hover point
    # (radius h tan(FOV) = 1.7 h, about 10-17 m at the hover heights), so some users fall
    # outside it on some tasks: both outcomes.
    p = profile("physical").with_(task={"hotspot_radius_m": radius_m})
    greedy = GreedyAllocator(p)
    rng = np.random.default_rng(11)
    outcomes = set()
    for _ in range(100):
        users, uav, h = _scene(p, rng)
        h_hat = estimate(h, rng, p.optics)
        a = greedy.decide(Observation(h_hat, uav, np.zeros(3), 30, users))
        r = rates(h, a.precoder_a, a.led_mask, p.comm, p.optics, order=a.sic_order)
        served = np.abs(a.precoder_a).sum(axis=0) > 0
        assert np.all(r[served] >= p.comm.r_min_bit_s_hz - 1e-9)
        m = evaluate_slot(h, h_hat, a.precoder_a, a.led_mask, a.i_dc_a, p, order=a.sic_order)
        assert bool(m.feasible) == bool(served.all())
        outcomes.add(bool(m.feasible))
    assert outcomes == ({True} if radius_m == 3.0 else {True, False})


def test_greedy_flies_to_the_hover_point_and_home():
    p = profile("physical")
    greedy = GreedyAllocator(p)
    rng = np.random.default_rng(5)
    users, _, _ = _scene(p, rng)
    target = hover_point(users, p)
    pos, vel = np.asarray(p.flight.home_m, float), np.zeros(3)
    dirs = led_directions(p.led.n_leds, p.optics.led_tilt_deg)
    n = p.flight.n_slots
    for slot in range(n):
        h = los_gain(pos, users, dirs, p.optics)
        a = greedy.decide(Observation(h, pos, vel, n - slot, users))
        vel = a.velocity_wish_m_s
        pos = pos + vel * p.flight.slot_s
        if slot == n // 2:
            assert np.linalg.norm(pos - target) < 0.5  # hovering over the users mid-mission
    assert np.linalg.norm(pos - np.asarray(p.flight.home_m)) < 0.5  # and back home at the end


@settings(max_examples=60, deadline=None)
@given(n_leds=st.integers(1, 20), n_users=st.integers(1, 30), seed=st.integers(0, 2**16),
       slots_left=st.integers(0, 100), scale=st.sampled_from([0.0, 1e-12, 1e-6, 1.0]),
       with_users=st.booleans())
def test_greedy_never_raises_on_a_valid_observation(n_leds, n_users, seed, slots_left, scale, with_users):
    p = profile("paper")
    rng = np.random.default_rng(seed)
    obs = Observation(
        csi_hat=rng.uniform(-0.1, 1.0, (n_users, n_leds)) * scale,
        uav_pos_m=rng.uniform(-200, 200, 3), uav_vel_m_s=rng.uniform(-30, 30, 3),
        slots_left=slots_left, user_pos_m=rng.uniform(-100, 100, (n_users, 3)) if with_users else None,
    )
    a = GreedyAllocator(p).decide(obs)
    assert a.precoder_a.shape == (n_leds, n_users)
    assert np.all(np.isfinite(a.precoder_a)) and np.all(np.isfinite(a.velocity_wish_m_s))
    assert a.source == "greedy"


def test_random_allocator_is_within_c3_and_v_max_and_seeded():
    p = profile("physical").with_(led={"n_leds": 20})
    n_active, i_dc = hybrid_dimming(p.led.dimming_eta, 20, p.led)
    swing = peak_swing_a(i_dc, p.led)
    rng = np.random.default_rng(0)
    users, uav, h = _scene(p, rng)
    obs = Observation(h, uav, np.zeros(3), 10, users)
    ra, rb = RandomAllocator(p, seed=4), RandomAllocator(p, seed=4)
    sets = set()
    for _ in range(50):
        a, b = ra.decide(obs), rb.decide(obs)
        np.testing.assert_array_equal(a.precoder_a, b.precoder_a)  # same seed, same draws
        assert a.n_active == n_active and a.i_dc_a == i_dc
        assert np.all(np.abs(a.precoder_a).sum(axis=1) <= swing + 1e-15)
        assert np.all(a.precoder_a[~a.led_mask] == 0)
        assert np.linalg.norm(a.velocity_wish_m_s) <= p.flight.v_max_m_s
        sets.add(tuple(np.flatnonzero(a.led_mask)))
    assert len(sets) > 40  # C(20, 10) = 184756 sets: 50 draws almost surely all differ
    c = RandomAllocator(p, seed=5).decide(obs)
    assert not np.array_equal(c.precoder_a, RandomAllocator(p, seed=4).decide(obs).precoder_a)


def test_allocators_satisfy_the_protocol_and_reject_bad_params():
    p = profile("physical")
    assert isinstance(GreedyAllocator(p), Allocator)
    assert isinstance(RandomAllocator(p, 0), Allocator)
    with pytest.raises(ValueError, match="SystemParams"):
        GreedyAllocator({"n_leds": 10})  # type: ignore[arg-type]


def test_orbit_circles_the_users_at_its_radius_and_speed():
    """The orbit demonstrator in the MDP (one-slot actuation delay, the planner's limits):
    mid-mission it flies its circle, so the propulsion power is that of its speed.

    Expected values by hand: the chord of a 10 m circle flown at 5 m/s in 1 s slots is
    2 r sin(v tau / 2r) = 4.95 m/s, so the slot-mean speed lies in [4.5, 5] m/s and Zeng's
    P(V) (tests/vlc/test_power.py) between P(5) = 143.6 W and P(4.5) = 147.0 W; the
    altitude is greedy's hover altitude plus the 6 m climb.
    """
    import torch

    from vlc.alloc.baselines import OrbitAllocator
    from vlc.env import BatchedUavVlcEnv, sample_task
    from vlc.power import propulsion_power_w

    p = profile("physical").with_(task={"user_speed_max_m_s": 0.0})
    orbit = OrbitAllocator(p)
    task = sample_task(np.random.default_rng(11), p)
    env = BatchedUavVlcEnv(p, 1, dtype=torch.float64, seed=0)
    env.reset([task], seed=0)
    radii, speeds, alts, p_prop = [], [], [], []
    for slot in range(p.flight.n_slots):
        obs = env.observation(0)
        a = orbit.decide(obs)
        centre = hover_point(obs.user_pos_m, p)
        _, _, _, info = env.step_decoded(torch.as_tensor(a.precoder_a[None], dtype=torch.float64),
                                         torch.as_tensor(a.led_mask[None], dtype=torch.float64),
                                         torch.as_tensor(a.velocity_wish_m_s[None], dtype=torch.float64),
                                         i_dc_a=float(a.i_dc_a))
        if 20 <= slot < 40:
            radii.append(float(np.linalg.norm(obs.uav_pos_m[:2] - centre[:2])))
            speeds.append(float(np.linalg.norm(obs.uav_vel_m_s[:2])))
            alts.append(float(obs.uav_pos_m[2] - centre[2]))
            p_prop.append(float(info["metrics"].p_prop_w[0]))
    assert np.all(np.abs(np.array(radii) - 10.0) < 1.5), radii
    assert np.all(np.abs(np.array(speeds) - 5.0) < 0.6), speeds
    assert np.all(np.abs(np.array(alts) - 6.0) < 0.5), alts
    lo, hi = float(propulsion_power_w(5.0, p.rotor)), float(propulsion_power_w(4.5, p.rotor))
    assert lo - 0.5 <= np.mean(p_prop) <= hi + 0.5, (np.mean(p_prop), lo, hi)
