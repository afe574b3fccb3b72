"""The orbit-residual action (vlc/env/orbit.py): a zero residual decodes exactly to the orbit
demonstrator (numpy, the flight path, and the batched torch decoder), the torch decoder
equals the numpy one for any residual, and the residual reaches hover."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vlc.alloc.baselines import OrbitAllocator
from vlc.alloc.policy import _np_decode
from vlc.alloc.warmstart import raw_action
from vlc.env import BatchedUavVlcEnv, EnvConstants, decode_action
from vlc.env.orbit import ORBIT_DIMS, RADIUS_MIN_M, orbit_parameters
from vlc.env.spaces import decision_state_of
from vlc.params import profile


def _states(name: str, n_envs: int = 4, slots: int = 24, seed: int = 3):
    """Observations of missions flown by random orbit residuals (every branch: far from the
    circle, on it, the way home)."""
    p = profile(name)
    env = BatchedUavVlcEnv(p, n_envs, action_mode="orbit-residual", dtype=torch.float64, seed=seed)
    env.reset()
    gen = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(slots):
        out += [env.observation(i) for i in range(n_envs)]
        env.step(torch.rand(n_envs, env.act_dim, dtype=torch.float64, generator=gen) * 2 - 1)
    return p, out


@pytest.mark.parametrize("name", ["physical", "field"])
def test_zero_residual_is_the_orbit_demonstrator(name):
    p, states = _states(name)
    c = EnvConstants.from_params(p)
    orbit = OrbitAllocator(p)
    for obs in states:
        a = orbit.decide(obs)
        raw = raw_action(a, c, "orbit-residual")
        assert raw.shape == (c.n_leds + ORBIT_DIMS + c.n_users,) and not raw.any()
        w, mask, v, order = _np_decode(raw.astype(np.float64), np.asarray(obs.csi_hat), c, "orbit-residual", obs)
        np.testing.assert_array_equal(mask, a.led_mask)
        np.testing.assert_array_equal(v, a.velocity_wish_m_s)  # the same code path: bit for bit
        np.testing.assert_allclose(w, a.precoder_a, rtol=1e-12, atol=0.0)
        np.testing.assert_array_equal(order, a.sic_order)
        wt, mt, vt, ot = decode_action(torch.zeros(1, len(raw), dtype=torch.float64),
                                       torch.as_tensor(np.asarray(obs.csi_hat))[None], c, "orbit-residual",
                                       decision_state_of(obs, c))
        np.testing.assert_array_equal(mt[0].numpy() > 0.5, a.led_mask)
        np.testing.assert_allclose(vt[0].numpy(), a.velocity_wish_m_s, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(wt[0].numpy(), a.precoder_a, rtol=1e-9, atol=0.0)
        np.testing.assert_array_equal(ot[0].numpy(), a.sic_order)


@pytest.mark.parametrize("name", ["physical", "field"])
def test_torch_decoder_equals_numpy(name):
    p, states = _states(name, slots=12, seed=5)
    c = EnvConstants.from_params(p)
    gen = np.random.default_rng(0)
    for obs in states:
        raw = gen.uniform(-1.0, 1.0, c.n_leds + ORBIT_DIMS + c.n_users)
        w, mask, v, order = _np_decode(raw, np.asarray(obs.csi_hat), c, "orbit-residual", obs)
        wt, mt, vt, ot = decode_action(torch.as_tensor(raw)[None], torch.as_tensor(np.asarray(obs.csi_hat))[None],
                                       c, "orbit-residual", decision_state_of(obs, c))
        np.testing.assert_array_equal(mt[0].numpy() > 0.5, mask)
        np.testing.assert_allclose(vt[0].numpy(), v, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(wt[0].numpy(), w, rtol=1e-9, atol=0.0)
        np.testing.assert_array_equal(ot[0].numpy(), order)


def test_residual_bounds_and_hover():
    p = profile("field")
    c = EnvConstants.from_params(p)
    lo = orbit_parameters(-np.ones(ORBIT_DIMS), c.orbit, p)
    hi = orbit_parameters(np.ones(ORBIT_DIMS), c.orbit, p)
    zero = orbit_parameters(np.zeros(ORBIT_DIMS), c.orbit, p)
    assert (lo[0], lo[1]) == (RADIUS_MIN_M, 0.0)  # speed 0: hover is reachable
    assert hi[1] == pytest.approx(p.flight.v_max_m_s * p.flight.plan_speed_fraction)  # the planner's speed
    assert (zero[0], zero[1], zero[2]) == (c.orbit.radius_m, c.orbit.speed_m_s, c.orbit.climb_m)
    # flying "speed -1, radius -1" holds position over the users (the hover the wind favours):
    # it follows greedy's hover point, which moves with the users' centroid (at most the
    # users' walking speed), within the 1 m circle plus the radial loop's lag (gain 1/s: about
    # the centroid's speed times 1 s)
    from vlc.alloc.baselines import hover_point

    env = BatchedUavVlcEnv(p, 2, action_mode="orbit-residual", dtype=torch.float64, seed=1)
    env.reset()
    act = torch.zeros(2, env.act_dim, dtype=torch.float64)
    act[:, c.n_leds:c.n_leds + 2] = -1.0
    for _ in range(30):
        _o, _r, _d, info = env.step(act)
    walk = p.task.user_speed_max_m_s
    assert float(torch.linalg.vector_norm(info["vel_m_s"][:, :2], dim=-1).max()) <= walk + 0.1
    for i in range(2):
        hp = hover_point(info["users_m"][i].numpy(), p)
        assert np.linalg.norm(info["pos_m"][i, :2].numpy() - hp[:2]) <= RADIUS_MIN_M + walk * 1.0 + 0.5
