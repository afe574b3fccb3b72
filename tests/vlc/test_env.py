"""The MDP (vlc.env): physics equals vlc.system, reward ordering (E2), projection, API."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from vlc.channel import led_directions, los_gain
from vlc.env import (
    ENV_ID,
    INFEASIBLE_GAP,
    REACH_TOL_M,
    BatchedUavVlcEnv,
    EnvConstants,
    UavVlcEnv,
    encode_observation,
    observation_vector,
    project_velocity,
    sample_task,
    sample_tasks,
)
from vlc.params import profile
from vlc.system import evaluate_slot


@pytest.fixture(scope="module")
def params():
    return profile("physical")


def test_gym_env_numbers_equal_evaluate_slot(params):
    """Every slot's info equals an independent numpy evaluation of the same slot."""
    env = UavVlcEnv(params, action_mode="full")
    _obs, _ = env.reset(seed=3)
    task = env.task
    dirs = led_directions(params.led.n_leds, params.optics.led_tilt_deg)
    rng = np.random.default_rng(0)
    prev_mean = np.zeros(3)
    pos = np.asarray(params.flight.home_m, float)
    for slot in range(12):
        a = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        _, r, term, trunc, info = env.step(a)
        users = task.user_positions_at(slot)
        h = los_gain(pos, users, dirs, params.optics)  # numpy path of the physics
        np.testing.assert_allclose(info["h_true"], h, rtol=1e-12, atol=0)
        v = info["vel_m_s"]
        m = evaluate_slot(h, info["h_hat"], info["precoder_a"], info["led_mask"], env.c.i_dc_a, params,
                          speed_m_s=np.linalg.norm(v[:2]), pos_m=pos, vel_m_s=v, prev_vel_m_s=prev_mean,
                          next_pos_m=pos + v * params.flight.slot_s)
        for name in ("rates_bit_s_hz", "p_led_w", "p_cir_w", "p_prop_w", "p_tot_w", "ee_bit_j_hz", "violation"):
            np.testing.assert_allclose(info[name], getattr(m, name), rtol=1e-9, atol=1e-12, err_msg=name)
        assert info["feasible"] == bool(m.feasible)
        expected_r = (-(m.p_tot_w - env.c.p_lo_w) / (env.c.p_ref_w - env.c.p_lo_w) if m.feasible else -(1 + INFEASIBLE_GAP) - np.log1p(m.violation.sum()))
        assert r == pytest.approx(float(expected_r), rel=1e-12)
        assert not term and not trunc
        prev_mean, pos = v, pos + v * params.flight.slot_s


def test_batched_env_equals_gym_env_without_csi_noise(params):
    """With exact CSI (no random draw) B missions in one batched call equal B gym missions."""
    p = params.with_(optics={"csi_error_rel": 0.0})
    tasks = sample_tasks(np.random.default_rng(5), p, 3)
    benv = BatchedUavVlcEnv(p, 3, action_mode="structured", dtype=torch.float64)
    bobs = benv.reset(tasks)
    genvs = [UavVlcEnv(p, action_mode="structured") for _ in tasks]
    gobs = [e.reset(seed=0, options={"task": t})[0] for e, t in zip(genvs, tasks, strict=True)]
    np.testing.assert_allclose(bobs.numpy(), np.stack(gobs), rtol=1e-6, atol=1e-6)
    rng = np.random.default_rng(1)
    for _ in range(params.flight.n_slots):
        a = rng.uniform(-1, 1, (3, benv.act_dim))
        bobs, br, bdone, binfo = benv.step(torch.as_tensor(a))
        for i, e in enumerate(genvs):
            _o, r, term, _, info = e.step(a[i].astype(np.float32))
            # float32 actions in the gym env: compare to float32 precision
            assert r == pytest.approx(float(br[i]), rel=1e-4, abs=1e-6)
            np.testing.assert_allclose(info["pos_m"], binfo["pos_m"][i].numpy(), atol=1e-4)
            assert term == bool(bdone[i])
    assert all(e._env.slot == params.flight.n_slots for e in genvs)


def test_feasible_reward_exceeds_every_infeasible_one(params):
    """E2: min over feasible slots > max over infeasible slots, from many random decisions
    on a profile relaxed so that both kinds occur (R_min small)."""
    p = params.with_(comm={"r_min_bit_s_hz": 0.05})
    env = BatchedUavVlcEnv(p, 256, action_mode="structured", seed=2)
    env.reset()
    feas_r, infeas_r = [], []
    g = torch.Generator().manual_seed(0)
    for _ in range(30):
        a = torch.rand(256, env.act_dim, generator=g) * 2 - 1
        _, r, _, info = env.step(a)
        f = info["metrics"].feasible
        feas_r.append(r[f])
        infeas_r.append(r[~f])
    fr, ir = torch.cat(feas_r), torch.cat(infeas_r)
    assert len(fr) > 100 and len(ir) > 100
    assert float(fr.min()) > float(ir.max())
    # the bounds the reward is built on: feasible in [-1, 0], infeasible <= -(1 + gap)
    assert float(fr.min()) >= -1.0 and float(fr.max()) <= 0.0
    assert float(ir.max()) <= -(1.0 + INFEASIBLE_GAP)


def test_reward_is_graded_by_violation(params):
    """Between two infeasible slots the one with the larger violation has the lower reward."""
    p = params.with_(comm={"r_min_bit_s_hz": 5.0})  # nothing is feasible
    env = BatchedUavVlcEnv(p, 2, action_mode="structured", seed=0)
    env.reset([sample_task(1, p)] * 2)
    a = torch.zeros(2, env.act_dim)
    a[0, env.c.n_leds + 3:] = 1.0  # full margin: more power, smaller rate shortfall
    a[1, env.c.n_leds + 3:] = -1.0
    _, r, _, info = env.step(a)
    v = info["metrics"].violation.sum(-1)
    assert not bool(info["metrics"].feasible.any())
    assert (float(v[0]) - float(v[1])) * (float(r[0]) - float(r[1])) < 0


def test_projection_keeps_trajectory_constraints_and_returns_home(params):
    """Extreme random wishes: C4-C7 never violated, every mission ends at home at rest."""
    env = BatchedUavVlcEnv(params, 300, action_mode="structured", dtype=torch.float64, seed=4)
    env.reset()
    g = torch.Generator().manual_seed(1)
    worst = 0.0
    for _ in range(params.flight.n_slots):
        a = torch.rand(300, env.act_dim, generator=g, dtype=torch.float64) * 2 - 1
        n = env.c.n_leds
        a[:150, n:n + 3] = torch.sign(a[:150, n:n + 3])  # corners of the velocity cube
        _, _, done, info = env.step(a)
        worst = max(worst, float(info["metrics"].violation[:, 3:7].max()))
        pos = info["pos_m"]
        lo = torch.tensor(params.flight.box_min_m, dtype=torch.float64)
        hi = torch.tensor(params.flight.box_max_m, dtype=torch.float64)
        assert bool(((pos >= lo) & (pos <= hi)).all())
    assert bool(done.all())
    assert worst <= 1e-9
    home = torch.tensor(params.flight.home_m, dtype=torch.float64)
    assert float((env.pos - home).norm(dim=-1).max()) <= REACH_TOL_M * 1.01
    assert float(env.vel.norm(dim=-1).max()) <= 1e-9


def test_projection_passes_feasible_wishes_through(params):
    """A gentle wish far from every limit is executed unchanged (slot-mean velocity)."""
    c = EnvConstants.from_params(params)
    v0 = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    wish = torch.tensor([[2.0, 0.5, 0.0]], dtype=torch.float64)  # |2 w - v0 - v0| = 2.2 < a_max tau
    pos = torch.tensor([params.flight.home_m], dtype=torch.float64)
    w, v1 = project_velocity(wish, v0, pos, torch.tensor([50.0], dtype=torch.float64), c)
    torch.testing.assert_close(w, wish)
    torch.testing.assert_close(v1, 2 * wish - v0)


def test_sample_task_reproducible_and_users_stay_in_hotspot(params):
    t1, t2 = sample_task(123, params), sample_task(123, params)
    np.testing.assert_array_equal(t1.user_pos0_m, t2.user_pos0_m)
    assert t1.user_pos0_m.shape == (params.comm.n_users, 3)
    speeds = np.linalg.norm(t1.user_vel_m_s, axis=1)
    assert np.all(speeds <= params.task.user_speed_max_m_s)
    for slot in range(0, 400, 7):
        u = t1.user_positions_at(slot)
        assert np.all(np.abs(u[:, :2] - t1.hotspot_center_m[:2]) <= t1.hotspot_half_m + 1e-9)
        np.testing.assert_allclose(u[:, 2], params.optics.user_height_m)
    # one slot of walking moves each user by at most its speed times tau (reflection included)
    d = np.linalg.norm(t1.user_positions_at(11) - t1.user_positions_at(10), axis=1)
    assert np.all(d <= speeds * params.flight.slot_s + 1e-9)
    with pytest.raises(ValueError, match="rng"):
        sample_task("seed", params)  # type: ignore[arg-type]


def test_observation_vector_equals_batched_encoding(params):
    env = BatchedUavVlcEnv(params, 2, seed=0)
    obs = env.reset()
    for i in range(2):
        np.testing.assert_allclose(observation_vector(env.observation(i), params), obs[i].numpy(), rtol=1e-5, atol=1e-6)
    assert obs.shape == (2, params.comm.n_users * (params.led.n_leds + 3) + 8)
    c = EnvConstants.from_params(params)
    o = encode_observation(torch.zeros(1, c.n_users, c.n_leds), torch.zeros(1, 3), torch.zeros(1, 3),
                           torch.tensor([1.0]), c)
    assert float(o[0, 0]) == pytest.approx(-2.0)  # h = 0 maps to the floor log10(1e-10) / 5


def test_gymnasium_and_sb3_env_checkers(params):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(ENV_ID)
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(UavVlcEnv(params, action_mode="structured"))


def test_bad_inputs_are_one_line_errors(params):
    env = BatchedUavVlcEnv(params, 2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(torch.zeros(2, env.act_dim))
    env.reset()
    with pytest.raises(ValueError, match="action must have shape"):
        env.step(torch.zeros(2, env.act_dim + 1))
    with pytest.raises(ValueError, match="action_mode"):
        BatchedUavVlcEnv(params, 2, action_mode="bogus")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="tasks"):
        env.reset(sample_tasks(np.random.default_rng(0), params, 3))


def test_executed_steps_pass_the_planners_one_step_test(params):
    """planner.reach.step_ok is the planner's own (sufficient) one-step test of a slot-mean
    velocity. Executed steps pass it, apart from a small share of end-game states where the
    fixed-m braking rule admits no step at all (those trajectories still keep C4-C7 and end
    at home: see the test above)."""
    from planner import PlannerConfig
    from planner.reach import step_ok

    cfg = PlannerConfig.from_params(params)
    home = np.asarray(params.flight.home_m)
    env = BatchedUavVlcEnv(params, 40, action_mode="structured", dtype=torch.float64, seed=5)
    env.reset()
    g = torch.Generator().manual_seed(5)
    fails, late = 0, 0
    for _ in range(params.flight.n_slots):
        a = torch.rand(40, env.act_dim, generator=g, dtype=torch.float64) * 2 - 1
        q0, v0, left = env.pos.numpy().copy(), env.vel.numpy().copy(), params.flight.n_slots - env.slot
        _, _, _, info = env.step(a)
        w = info["vel_m_s"].numpy()
        for i in range(40):
            if not step_ok(q0[i], v0[i], w[i], home, left, cfg, tol=2 * REACH_TOL_M):
                fails += 1
                late += left <= 12
    total = 40 * params.flight.n_slots
    assert fails <= 0.05 * total, fails
    assert late >= 0.8 * fails  # the misses are end-game states


def test_actuation_delay_flies_each_wish_one_slot_later(params):
    """Physical profile (FlightParams.actuation_delay_slots = 1, as the companion flies it):
    slot 0 hovers, slot l flies slot l-1's wish, and the observation is the state at the next
    slot boundary. By hand, from rest at home with the gentle wish w = (1, 0, 0) m/s
    (|2 w - 0| = 2 m/s <= 0.4 a_max tau = 2.4 m/s: not limited): slot 0 flies 0, its
    boundary state is (home, 0); slot 1 flies w, ending with node velocity 2 w - 0 = (2, 0, 0)
    at home + tau w."""
    assert params.flight.actuation_delay_slots == 1
    env = BatchedUavVlcEnv(params, 1, action_mode="structured", dtype=torch.float64, seed=0)
    env.reset()
    home = np.asarray(params.flight.home_m)
    tau, L = params.flight.slot_s, params.flight.n_slots
    o = env.observation(0)
    np.testing.assert_allclose(o.uav_pos_m, home)
    assert o.slots_left == L - 1  # the wish acts from the next boundary: one slot fewer left
    mask = torch.zeros(1, env.c.n_leds, dtype=torch.float64)
    w0 = torch.zeros(1, env.c.n_leds, env.c.n_users, dtype=torch.float64)
    wish = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    _, _, _, info = env.step_decoded(w0, mask, wish)
    np.testing.assert_allclose(info["vel_m_s"][0].numpy(), 0.0, atol=1e-12)  # slot 0 hovers
    o = env.observation(0)
    np.testing.assert_allclose(o.uav_pos_m, home + tau * np.array([1.0, 0.0, 0.0]), atol=1e-12)
    np.testing.assert_allclose(o.uav_vel_m_s, [2.0, 0.0, 0.0], atol=1e-12)
    assert o.slots_left == L - 2
    _, _, _, info = env.step_decoded(w0, mask, torch.zeros(1, 3, dtype=torch.float64))
    np.testing.assert_allclose(info["vel_m_s"][0].numpy(), [1.0, 0.0, 0.0], atol=1e-12)  # slot 1 flies w
    np.testing.assert_allclose(env.pos[0].numpy(), home + tau * np.array([1.0, 0.0, 0.0]), atol=1e-12)


def test_wish_is_limited_to_the_companion_planners_acceleration(params):
    """The wish is first limited to what the companion's planner flies: from rest, the wish
    w = (3, 0, 0) m/s asks for the node velocity 2 w = 6 m/s, clipped to 0.4 a_max tau =
    2.4 m/s (FlightParams.plan_accel_fraction), so the slot-mean is 1.2 m/s. The paper's MDP
    (no delay, fractions 1) flies the same wish unchanged (6 m/s <= a_max tau)."""
    c = EnvConstants.from_params(params)
    fl = params.flight
    v0 = torch.zeros(1, 3, dtype=torch.float64)
    pos = torch.tensor([fl.home_m], dtype=torch.float64)
    wish = torch.tensor([[3.0, 0.0, 0.0]], dtype=torch.float64)
    lim = (fl.v_max_m_s * fl.plan_speed_fraction, fl.a_max_m_s2 * fl.plan_accel_fraction)
    w, v1 = project_velocity(wish, v0, pos, torch.tensor([50.0], dtype=torch.float64), c, lim)
    torch.testing.assert_close(w, torch.tensor([[1.2, 0.0, 0.0]], dtype=torch.float64))
    torch.testing.assert_close(v1, torch.tensor([[2.4, 0.0, 0.0]], dtype=torch.float64))
    paper = profile("paper")
    assert (paper.flight.actuation_delay_slots, paper.flight.plan_accel_fraction) == (0, 1.0)
    env = BatchedUavVlcEnv(paper, 1, action_mode="structured", dtype=torch.float64, seed=0)
    env.reset()
    w0 = torch.zeros(1, env.c.n_leds, env.c.n_users, dtype=torch.float64)
    _, _, _, info = env.step_decoded(w0, torch.zeros(1, env.c.n_leds, dtype=torch.float64), wish)
    np.testing.assert_allclose(info["vel_m_s"][0].numpy(), [3.0, 0.0, 0.0], atol=1e-12)


def test_grouped_bisection_takes_the_same_decisions_as_one_halving_at_a_time():
    """vlc/env/projection.py ``_bisect`` takes up to three halvings per call of the predicate;
    its points are dyadic fractions (exact in floating point), so every decision and the
    interval left must equal ``BISECTIONS`` halvings one at a time, also for a predicate that
    is not monotone along the segment (two separate true intervals, as a test of the walk)."""
    from vlc.env.projection import BISECTIONS, _bisect

    g = torch.Generator().manual_seed(0)
    for dt in (torch.float32, torch.float64):
        n = 4000
        a, b = torch.rand(n, generator=g, dtype=dt), torch.rand(n, generator=g, dtype=dt)

        def pred(t, rows, a=a, b=b):
            return ((t >= a[rows]) & (t <= a[rows] + b[rows] / 2)) | (t < b[rows] / 3)

        lo2, hi2 = _bisect(pred, n, dt)
        lo, hi, rows = torch.zeros(n, dtype=dt), torch.ones(n, dtype=dt), torch.arange(n)
        for _ in range(BISECTIONS):
            mid = 0.5 * (lo + hi)
            ok = pred(mid, rows)
            lo, hi = torch.where(ok, mid, lo), torch.where(ok, hi, mid)
        assert torch.equal(lo, lo2) and torch.equal(hi, hi2)
        assert torch.equal(hi - lo, torch.full((n,), 2.0 ** -BISECTIONS, dtype=dt))
