"""The receivers' feedback in Meta-SAC's inner loop (vlc/alloc/cavia.py ``feedback``) and in the
noise fit of the simple adaptive heuristic (vlc/alloc/orbit_fit.py ``fit_noise``): the loss is
the formula it documents, records carry it, the policy file keeps it, and the fit recovers a
known noise ratio from rates built by hand."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.vlc.alloc.context_policy import save_context_policy
from vlc.alloc.adapt import AdaptError, adapt_policy, context_agent, transitions
from vlc.alloc.cavia import CaviaConfig, ContextAgent
from vlc.alloc.common import Batch
from vlc.alloc.orbit_fit import fit_noise
from vlc.alloc.policy import load_policy
from vlc.env import EnvConstants, sample_task
from vlc.env.spaces import receiver_feedback
from vlc.experiments.evaluate import evaluate_allocators
from vlc.params import profile


def _batch(t: int, b: int, n_obs: int, n_act: int, k: int, seed: int) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(torch.randn(t, b, n_obs, generator=g), torch.rand(t, b, n_act, generator=g) * 2 - 1,
                 torch.randn(t, b, generator=g), torch.randn(t, b, n_obs, generator=g), torch.zeros(t, b),
                 torch.rand(t, b, k, generator=g) * 3 - 1)


def test_the_reward_model_loss_adds_the_feedbacks_mean_squared_error():
    torch.manual_seed(0)
    agent = ContextAgent(5, 2, CaviaConfig(hidden=(16, 16), context_dim=3, model_hidden=(16,)), n_fb=4)
    b = _batch(2, 7, 5, 2, 4, 1)
    phi = torch.randn(2, 3)
    with torch.no_grad():
        out = agent.reward_model(torch.cat([agent.cat(b.obs, phi), b.act, b.next_obs], -1))
        want = ((out[..., 0] - b.rew) ** 2).mean(-1) + ((out[..., 1:] - b.fb) ** 2).mean(-1).mean(-1)
        torch.testing.assert_close(agent.reward_loss(b, phi), want)
    with pytest.raises(ValueError, match="predicts the receivers' feedback: the batch has none"):
        agent.reward_loss(b._replace(fb=None), phi)


def test_one_small_inner_step_descends_the_loss_and_the_feedback_moves_the_context():
    torch.manual_seed(1)
    cfg = CaviaConfig(hidden=(16, 16), context_dim=3, model_hidden=(16,), inner_lr=1e-3, learn_inner_lr=False)
    agent = ContextAgent(5, 2, cfg, n_fb=4)
    b = _batch(1, 40, 5, 2, 4, 2)
    phi1 = agent.inner(b, 1)
    with torch.no_grad():
        assert float(agent.reward_loss(b, phi1).sum()) < float(agent.reward_loss(b, torch.zeros(1, 3)).sum())
    other = agent.inner(b._replace(fb=b.fb + 1.0), 1)  # the same rewards, other SINRs
    assert float((other - phi1).abs().max()) > 0


@pytest.fixture(scope="module")
def ambient():
    return profile("field-ambient")


@pytest.fixture(scope="module")
def feedback_policy(tmp_path_factory, ambient):
    """A small context policy whose reward model predicts the feedback (untrained weights)."""
    return save_context_policy(tmp_path_factory.mktemp("pol") / "ctx_fb.pt", ambient, feedback=True)


def test_records_carry_the_feedback_and_the_policy_file_keeps_its_size(ambient, feedback_policy):
    pol = load_policy(feedback_policy, ambient)
    assert context_agent(pol).n_fb == ambient.comm.n_users
    recs: list[list[dict]] = [[]]
    evaluate_allocators([pol], ambient, [sample_task(9, ambient)], seed=4, records=recs)
    n_obs = pol.net.n_obs - len(pol.context)
    arrays = transitions(recs, pol.c, n_obs, pol.net.n_act, feedback=True)
    assert len(arrays) == 6
    np.testing.assert_allclose(arrays[5][0], receiver_feedback(np.asarray(recs[0][0]["rates_bit_s_hz"]), pol.c))
    bad = [dict(r) for r in recs[0]]
    bad[2]["rates_bit_s_hz"] = [1.0, float("nan"), 0.0, 0.0]
    with pytest.raises(AdaptError, match=r"slot 2: rates_bit_s_hz must be 4 finite numbers"):
        transitions([bad], pol.c, n_obs, pol.net.n_act, feedback=True)
    adapted = adapt_policy(pol, recs, steps=2, seed=0)  # the whole path: records -> context
    assert adapted.context is not None and adapted.context.shape == (4,)


def test_the_noise_fit_recovers_a_known_ratio_from_hand_built_rates(ambient):
    # the best user's SINR over its target is (1 + delta_d)^2 / ((1 + e)^2 kappa) (module
    # docstring of orbit_fit); hand-built with e = 0: rates log2(1 + gamma (1 + delta_d)^2 / kappa)
    # for it, lower ones for the others; margins 0 (raw entries 0), then none (a rule's records)
    c = EnvConstants.from_params(ambient)
    n, k = ambient.led.n_leds, ambient.comm.n_users
    rob = (1.0 + ambient.optics.csi_error_rel) ** 2
    act = [0.0] * (n + 5 + k)
    for kappa in (0.02, 0.1, 0.5):
        best = np.log2(1.0 + c.sinr_min * rob / kappa)
        recs = [{"rates_bit_s_hz": [best, 0.6 * best, 0.0, 0.3], "action_raw": act} for _ in range(10)]
        assert fit_noise(recs, ambient) == pytest.approx(kappa, rel=1e-9)
        assert fit_noise([{**r, "action_raw": None} for r in recs], ambient) == pytest.approx(kappa, rel=1e-9)
    # the estimate never exceeds the design noise: a best user exactly at its target says 1.3, read 1
    assert fit_noise([{"rates_bit_s_hz": [np.log2(1.0 + c.sinr_min)] + [0.0] * (k - 1), "action_raw": act}],
                     ambient) == 1.0
    # a margin of -10 dB (raw -0.5 on field-ambient): the split aimed at gamma / 10 under the
    # design noise, so a measured SINR of 2 gamma (1 + delta_d)^2 says kappa = 1 / (10 x 2) = 0.05
    low = act[: n + 5] + [-0.5] * k
    recs = [{"rates_bit_s_hz": [np.log2(1.0 + 2.0 * rob * c.sinr_min), 0.0, 0.0, 0.0], "action_raw": low}] * 5
    assert fit_noise(recs, ambient) == pytest.approx(0.05, rel=1e-9)
    assert fit_noise(recs, profile("field")) == 1.0  # no ambient light: the design noise
    assert fit_noise([{"rates_bit_s_hz": [0.0] * k, "action_raw": act}], ambient) == 1.0  # nobody served


def test_the_unadapted_trust_region_frees_the_adapted_policy_only():
    # trust_region="unadapted": the actor loss at the adapted context is SAC's alone; at
    # phi = 0 it keeps the term bc_weight * |mean - clone's mean|^2 (docs/field_ambient.md)
    import copy

    with pytest.raises(ValueError, match="trust_region must be 'every-context' or 'unadapted', got 'sometimes'"):
        CaviaConfig(trust_region="sometimes")
    torch.manual_seed(2)
    cfg = CaviaConfig(hidden=(16, 16), context_dim=3, bc_weight=5.0, trust_region="unadapted")
    agent = ContextAgent(5, 2, cfg)
    agent.sac.reference = copy.deepcopy(agent.sac.actor).requires_grad_(False)
    with torch.no_grad():  # move the actor off its clone so that the term is not 0
        for q in agent.sac.actor.parameters():
            q.add_(0.3 * torch.randn_like(q))
    obs, phi = torch.randn(1, 32, 5), torch.randn(1, 3)
    torch.manual_seed(3)
    free, _ = agent.actor_loss(obs, phi, trust=False)
    torch.manual_seed(3)
    held, _ = agent.actor_loss(obs, phi, trust=True)
    x = agent.cat(obs, phi)
    with torch.no_grad():
        _a, _l, mean = agent.sac.actor(x)
        ref = agent.sac.reference.act_mean(agent.cat(obs, torch.zeros_like(phi)))
    torch.testing.assert_close(held - free, cfg.bc_weight * ((mean - ref) ** 2).sum(-1).mean())
