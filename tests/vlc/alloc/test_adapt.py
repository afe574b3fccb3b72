"""Adaptation between sorties (vlc/alloc/adapt.py, vlc/alloc/orbit_fit.py, evaluate --adapt):
records -> transitions with the MDP's reward of the measured power, a deterministic adapted
policy file that flies without torch, clear errors on bad records, and the weight/drag fit
recovering known values."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.vlc.alloc.context_policy import save_context_policy
from vlc.alloc.adapt import AdaptError, adapt_policy, reward_np, save_adapted, transitions
from vlc.alloc.orbit_fit import fit_airframe
from vlc.alloc.policy import load_policy
from vlc.env import BatchedUavVlcEnv, EnvConstants, reward_from_metrics, sample_task
from vlc.experiments.evaluate import evaluate_allocators
from vlc.field import propulsion_power_field_w
from vlc.params import profile
from vlc.system import SlotMetrics


@pytest.fixture(scope="module")
def params():
    return profile("field")


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory, params):
    """A small context policy (untrained weights: these tests are about the plumbing)."""
    return save_context_policy(tmp_path_factory.mktemp("pol") / "ctx.pt", params)


@pytest.fixture(scope="module")
def sortie(params, policy_file):
    pol = load_policy(policy_file, params)
    recs = [[]]
    evaluate_allocators([pol], params, [sample_task(77, params)], seed=4, records=recs)
    return recs[0]


def test_reward_np_is_the_mdps(params):
    c = EnvConstants.from_params(params)
    g = np.random.default_rng(0)
    p_tot = g.uniform(100.0, 500.0, 50)
    viol = np.where(g.uniform(size=(50, 9)) < 0.2, g.uniform(0, 1, (50, 9)), 0.0)
    feas = viol.sum(-1) == 0
    z = torch.zeros(50)
    m = SlotMetrics(rates_bit_s_hz=z, sum_rate_bit_s_hz=z, p_led_w=z, p_cir_w=z, p_prop_w=z,
                    p_tot_w=torch.as_tensor(p_tot), ee_bit_j_hz=z, violation=torch.as_tensor(viol),
                    feasible=torch.as_tensor(feas), n_active=z)
    np.testing.assert_allclose(reward_np(p_tot, viol, feas, c), reward_from_metrics(m, c).numpy(), rtol=1e-12)


def test_records_give_transitions_and_bad_ones_a_clear_error(params, policy_file, sortie):
    pol = load_policy(policy_file, params)
    n_obs = pol.net.n_obs - len(pol.context)
    obs, _act, rew, nxt, done = transitions([sortie], pol.c, n_obs, pol.net.n_act)
    assert obs.shape == (params.flight.n_slots, n_obs) and done[-1] == 1.0 and done[:-1].sum() == 0
    np.testing.assert_array_equal(nxt[:-1], obs[1:])
    r0 = sortie[0]
    p_tot = r0["p_prop_measured_w"] + r0["p_led_w"] + r0["p_cir_w"]
    assert rew[0] == pytest.approx(reward_np(np.array([p_tot]), np.array([r0["violation"]]),
                                             np.array([r0["feasible"]]), pol.c)[0])
    bad = [dict(r) for r in sortie]
    del bad[3]["p_prop_measured_w"]
    with pytest.raises(AdaptError, match="lacks 'p_prop_measured_w'"):
        transitions([bad], pol.c, n_obs, pol.net.n_act)
    bad = [dict(r) for r in sortie]
    bad[2]["p_led_w"] = float("nan")
    with pytest.raises(AdaptError, match="non-finite"):
        transitions([bad], pol.c, n_obs, pol.net.n_act)
    bad = [dict(r) for r in sortie]
    bad[2]["violation"] = ["x"] * 9  # a forged journal: a one-line AdaptError naming the slot
    with pytest.raises(AdaptError, match="slot 2: non-finite or malformed"):
        transitions([bad], pol.c, n_obs, pol.net.n_act)
    with pytest.raises(AdaptError, match="nothing to adapt on"):
        transitions([[{**r, "policy_input": None} for r in sortie]], pol.c, n_obs, pol.net.n_act)


def test_transitions_pair_by_slot_across_fallbacks_lost_and_unmeasured_slots(params, policy_file, sortie):
    """Slot l's next observation is slot l + 1's input (the MDP's), never a later slot's: a
    transition into a fallback-decided slot (no policy input) or a lost record is dropped, and a
    slot whose battery power was not measured (null) has no reward, so it is dropped too."""
    pol = load_policy(policy_file, params)
    n_obs = pol.net.n_obs - len(pol.context)
    recs = [dict(r) for r in sortie]
    recs[5]["policy_input"] = recs[5]["action_raw"] = None  # a fallback decided slot 5
    recs[10]["p_prop_measured_w"] = None  # the battery did not measure slot 10
    del recs[8]  # slot 8's record was lost
    obs, _act, _rew, nxt, done = transitions([recs], pol.c, n_obs, pol.net.n_act)
    dropped = {4, 5, 7, 8, 10}  # 4 -> 5 and 7 -> 8 have no next input; 5, 8 no own; 10 no reward
    kept = [s for s in range(params.flight.n_slots) if s not in dropped]
    full = {r["slot"]: r for r in sortie}
    np.testing.assert_array_equal(obs, [full[s]["policy_input"] for s in kept])
    np.testing.assert_array_equal(nxt[:-1], [full[s + 1]["policy_input"] for s in kept[:-1]])
    assert done[-1] == 1.0 and done[:-1].sum() == 0


def test_adapted_context_is_deterministic_and_flies_from_the_npz(tmp_path, params, policy_file, sortie):
    a = adapt_policy(policy_file, [sortie], steps=3, seed=5, params=params)
    b = adapt_policy(policy_file, [sortie], steps=3, seed=5, params=params)
    np.testing.assert_array_equal(a.context, b.context)
    assert np.linalg.norm(a.context) > 0.0
    assert not np.any(adapt_policy(policy_file, [sortie], steps=0, params=params).context)  # k = 0: phi = 0
    out = save_adapted(a, tmp_path / "adapted.pt")
    flown = load_policy(out.with_suffix(".npz"), params)
    np.testing.assert_allclose(flown.context, a.context)
    assert flown.meta["adapted"]["steps"] == 3
    env = BatchedUavVlcEnv(params, 1, action_mode="orbit-residual", seed=1)
    env.reset([sample_task(77, params)])
    obs = env.observation(0)
    np.testing.assert_allclose(flown.decide(obs).velocity_wish_m_s, a.decide(obs).velocity_wish_m_s, rtol=1e-6)


def test_weight_and_drag_fit_recovers_known_values(params):
    base = params.rotor
    g = np.random.default_rng(3)
    vel = g.uniform(-6, 6, (60, 3))
    wind = np.tile([4.0, -2.0], (60, 1))
    air = np.linalg.norm(vel[:, :2] - wind, axis=1)
    p = propulsion_power_field_w(air, 26.0, 0.07, base)
    recs = [{"vel_m_s": list(v), "wind_estimate_m_s": list(w), "p_prop_measured_w": float(x)}
            for v, w, x in zip(vel, wind, p, strict=True)]
    wn, s, rms = fit_airframe(recs, base)
    assert wn == pytest.approx(26.0, rel=0.01) and s == pytest.approx(0.07, rel=0.03) and rms < 0.5
