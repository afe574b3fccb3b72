"""NOMA with SIC (DESIGN 3.3) against a two-user case worked out by hand."""

import math

import numpy as np
import pytest
import torch

from vlc.noma import rates, sic_order, sinr
from vlc.params import CommParams, OpticsParams

# c = (R_pd eta_eo)^2 = 0.25, sigma^2 = 1e-14 A^2
OPT = OpticsParams(responsivity_a_per_w=0.5, eo_efficiency_w_per_a=1.0)
COMM = CommParams(n_users=2, noise_var_a2=1e-14)

# one LED, two users: h_0 = 1e-6, h_1 = 2e-6; w = [0.3 A to user 0, 0.1 A to user 1]
H = np.array([[1e-6], [2e-6]])  # [K=2, N=1]
W = np.array([[0.3, 0.1]])  # [N=1, K=2]
MASK = np.array([1.0])
# effective gains g_0 = (1e-6 * 0.3)^2 = 9e-14, g_1 = (2e-6 * 0.1)^2 = 4e-14
# -> ascending order: user 1 first (decoded against user 0's stream), user 0 last.
# SINR_1 = 0.25 * 4e-14 / (0.25 * (2e-6 * 0.3)^2 + 1e-14) = 1e-14 / (9e-14 + 1e-14) = 0.1
# SINR_0 = 0.25 * 9e-14 / 1e-14 = 2.25 (no interference left)
SINR_HAND = np.array([2.25, 0.1])
# decodability: user 0 must also decode stream 1 against stream 0 on its own channel:
# 0.25 * (1e-6 * 0.1)^2 / (0.25 * (1e-6 * 0.3)^2 + 1e-14) = 0.25e-14 / 3.25e-14 = 1/13
SINR_SIC_HAND = np.array([2.25, 1.0 / 13.0])


def test_order_two_users():
    np.testing.assert_array_equal(sic_order(H, W, MASK), [1, 0])


def test_two_user_shannon_by_hand():
    r = rates(H, W, MASK, COMM, OPT)
    np.testing.assert_allclose(r, [math.log2(3.25), math.log2(1.1)], rtol=1e-12)
    np.testing.assert_allclose(sinr(H, W, MASK, COMM, OPT), SINR_HAND, rtol=1e-12)


def test_two_user_imdd_by_hand():
    comm = CommParams(n_users=2, noise_var_a2=1e-14, rate_model="imdd")
    r = rates(H, W, MASK, comm, OPT)
    f = math.e / (2 * math.pi)
    np.testing.assert_allclose(r, [0.5 * math.log2(1 + f * 2.25), 0.5 * math.log2(1 + f * 0.1)], rtol=1e-12)


def test_two_user_sic_check_by_hand():
    comm = CommParams(n_users=2, noise_var_a2=1e-14, sic_check=True)
    np.testing.assert_allclose(sinr(H, W, MASK, comm, OPT), SINR_SIC_HAND, rtol=1e-12)


def test_explicit_order_and_estimate():
    # forcing the other order: user 0 first: SINR_0 = 0.25*9e-14 / (0.25*(1e-6*0.1)^2 + 1e-14)
    # = 2.25e-14 / 1.25e-14 = 1.8; user 1 last: 0.25 * 4e-14 / 1e-14 = 1.0
    np.testing.assert_allclose(sinr(H, W, MASK, COMM, OPT, order=np.array([0, 1])), [1.8, 1.0], rtol=1e-12)
    # an estimate that swaps the order changes which user is decoded first; the rate is
    # still computed on the true channel
    h_hat = np.array([[1e-6], [4e-6]])  # g_hat_1 = 1.6e-13 > g_hat_0 = 9e-14: order [0, 1]
    np.testing.assert_allclose(sinr(H, W, MASK, COMM, OPT, h_hat=h_hat), [1.8, 1.0], rtol=1e-12)


def test_masked_led_contributes_nothing():
    # a second LED with a large gain that is switched off changes nothing
    h2 = np.array([[1e-6, 5e-6], [2e-6, 5e-6]])
    w2 = np.array([[0.3, 0.1], [0.4, 0.4]])
    np.testing.assert_allclose(sinr(h2, w2, np.array([1.0, 0.0]), COMM, OPT), SINR_HAND, rtol=1e-12)
    np.testing.assert_allclose(sinr(h2, w2, np.array([True, False]), COMM, OPT), SINR_HAND, rtol=1e-12)


def _random_case(rng, b=32, k=6, n=8):
    h = rng.uniform(1e-7, 1e-6, size=(b, k, n))
    hh = h * (1 + rng.uniform(-0.05, 0.05, size=h.shape))
    w = rng.uniform(-0.1, 0.1, size=(b, n, k))
    mask = (rng.uniform(size=(b, n)) < 0.6).astype(float)
    return h, hh, w, mask


def _loop_reference(h, w, mask, order, c, noise):
    """Per-user loop straight from the formula (for the vectorised code)."""
    k = h.shape[0]
    aw = w * mask[:, None]
    out = np.zeros(k)
    for p, user in enumerate(order):
        sig = c * (h[user] @ aw[:, user]) ** 2
        interf = sum(c * (h[user] @ aw[:, other]) ** 2 for other in order[p + 1:])
        out[user] = sig / (interf + noise)
    return out


def test_vectorised_matches_loop(rng):
    h, hh, w, mask = _random_case(rng)
    comm = CommParams(noise_var_a2=2e-14)
    o = OpticsParams()
    c = (o.responsivity_a_per_w * o.eo_efficiency_w_per_a) ** 2
    q = sinr(h, w, mask, comm, o, h_hat=hh)
    orders = sic_order(hh, w, mask)
    for b in range(h.shape[0]):
        g = (np.einsum("kn,nk->k", hh[b], w[b] * mask[b][:, None])) ** 2
        assert np.all(np.diff(g[orders[b]]) >= 0)  # ascending effective gain on the estimate
        np.testing.assert_allclose(q[b], _loop_reference(h[b], w[b], mask[b], orders[b], c, 2e-14), rtol=1e-10)


@pytest.mark.parametrize("sic_check", [False, True])
@pytest.mark.parametrize("model", ["shannon", "imdd"])
@pytest.mark.parametrize("dtype,rtol", [(torch.float64, 1e-10), (torch.float32, 2e-4)])
def test_numpy_torch_agree(rng, sic_check, model, dtype, rtol):
    h, hh, w, mask = _random_case(rng)
    comm = CommParams(noise_var_a2=2e-14, rate_model=model, sic_check=sic_check)
    o = OpticsParams()
    r_np = rates(h, w, mask, comm, o, h_hat=hh)
    t = [torch.tensor(a, dtype=dtype) for a in (h, w, mask, hh)]
    r_t = rates(t[0], t[1], t[2] > 0.5, comm, o, h_hat=t[3])
    assert r_t.dtype == dtype
    np.testing.assert_allclose(r_t.double().numpy(), r_np, rtol=rtol, atol=rtol * 1e-3)


def test_bad_arguments():
    with pytest.raises(ValueError, match="precoder_a"):
        rates(H, W.T, MASK, COMM, OPT)
    with pytest.raises(ValueError, match="led_mask"):
        rates(H, W, np.ones(3), COMM, OPT)
    with pytest.raises(ValueError, match="h_true has non-finite"):
        rates(np.array([[np.nan], [1e-6]]), W, MASK, COMM, OPT)
    with pytest.raises(ValueError, match="permutation"):
        rates(H, W, MASK, COMM, OPT, order=np.array([0, 0]))
    with pytest.raises(ValueError, match="h_hat"):
        rates(H, W, MASK, COMM, OPT, h_hat=np.ones((3, 1)))


def test_float32_at_paper_noise(rng):
    # the paper profile's normalised noise (2e-27 A^2) with mA currents: amplitudes of
    # ~1e-10 A whose squares would be denormal in float32 without the noise normalisation
    from vlc.params import profile

    p = profile("paper")
    h = rng.uniform(0.0, 2e-7, size=(8, 30, 10))
    w = rng.uniform(-1, 1, size=(8, 10, 30)) * (5e-3 / 30)
    mask = np.zeros((8, 10))
    mask[:, :5] = 1
    r64 = rates(h, w, mask, p.comm, p.optics)
    r32 = rates(torch.tensor(h, dtype=torch.float32), torch.tensor(w, dtype=torch.float32),
                torch.tensor(mask, dtype=torch.float32), p.comm, p.optics)
    np.testing.assert_allclose(r32.double().numpy(), r64, rtol=1e-4, atol=1e-5)
