"""LoS channel against hand-derived values (DESIGN 3.1; Kahn & Barry 1997 Lambertian model)."""

import math

import numpy as np
import pytest
import torch

from vlc.channel import estimate, led_directions, los_gain
from vlc.params import OpticsParams


def test_led_directions_geometry():
    d = led_directions(7, 30.0)
    assert d.shape == (7, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(d[0], [0.0, 0.0, -1.0])
    # every tilted LED makes 30 deg with nadir: u . (0,0,-1) = cos 30
    np.testing.assert_allclose(-d[1:, 2], math.cos(math.radians(30.0)), rtol=1e-12)
    # LED 1 points east (azimuth 0), LED 4 (azimuth 180 deg with 6 tilted LEDs) west
    assert d[1, 0] == pytest.approx(0.5) and d[1, 1] == pytest.approx(0.0, abs=1e-15)
    assert d[4, 0] == pytest.approx(-0.5)
    assert led_directions(1, 30.0).shape == (1, 3)


def test_default_optics_constants():
    o = OpticsParams()
    # Phi_1/2 = 60 deg: m = -ln2/ln(0.5) = 1; n_R = 1.5, Psi_c = 60 deg: g = 2.25/0.75 = 3
    assert o.lambertian_order == pytest.approx(1.0)
    assert o.concentrator_gain == pytest.approx(3.0)


@pytest.mark.parametrize("dist", [1.0, 10.0, 25.0])
def test_on_axis_gain(dist):
    # on axis (phi = psi = 0), m = 1, g = 3, A = 1 cm^2:
    # h = (m+1) A / (2 pi d^2) g = 2 * 1e-4 * 3 / (2 pi d^2) = 9.549e-5 / d^2
    o = OpticsParams()
    h = los_gain(np.array([0.0, 0.0, dist]), np.array([[0.0, 0.0, 0.0]]), led_directions(1, 0.0), o)
    assert h.shape == (1, 1)
    assert h[0, 0] == pytest.approx(9.5493e-5 / dist**2, rel=1e-4)
    assert h[0, 0] == pytest.approx(3e-4 / (math.pi * dist**2), rel=1e-12)


def test_off_axis_and_tilted_by_hand():
    o = OpticsParams()
    uav = np.array([0.0, 0.0, 15.0])
    user = np.array([[5.0, 0.0, 0.0]])
    h = los_gain(uav, user, led_directions(2, 30.0), o)  # LED 1 tilted 30 deg towards east
    d2 = 5.0**2 + 15.0**2
    d = math.sqrt(d2)
    cos_psi = 15.0 / d
    base = 2 * 1e-4 / (2 * math.pi * d2) * 3.0 * cos_psi
    cos_phi0 = 15.0 / d  # nadir LED
    cos_phi1 = (math.sin(math.radians(30)) * 5.0 + math.cos(math.radians(30)) * 15.0) / d
    assert h[0, 0] == pytest.approx(base * cos_phi0, rel=1e-12)
    assert h[0, 1] == pytest.approx(base * cos_phi1, rel=1e-12)
    assert h[0, 1] > h[0, 0]  # the LED tilted towards the user sees it better


def test_zero_outside_fov():
    o = OpticsParams()  # FOV 60 deg: user sees the UAV within 60 deg of its zenith
    z = 10.0
    inside = z * math.tan(math.radians(59.0))
    outside = z * math.tan(math.radians(61.0))
    users = np.array([[inside, 0.0, 0.0], [outside, 0.0, 0.0]])
    h = los_gain(np.array([0.0, 0.0, z]), users, led_directions(3, 30.0), o)
    assert np.all(h[0] > 0)
    np.testing.assert_array_equal(h[1], 0.0)


def test_zero_below_photodiode():
    # a UAV below the photodiode plane is behind the (upward) receiver: psi > 90 deg
    o = OpticsParams(user_height_m=0.0)
    h = los_gain(np.array([0.0, 0.0, 5.0]), np.array([[0.0, 1.0, 6.0]]), led_directions(3, 30.0), o)
    np.testing.assert_array_equal(h, 0.0)


def test_zero_behind_led():
    # LED 1 tilted 60 deg towards east; a user 50 deg west of nadir is 110 deg off its axis
    o = OpticsParams()
    z = 10.0
    user = np.array([[-z * math.tan(math.radians(50.0)), 0.0, 0.0]])
    h = los_gain(np.array([0.0, 0.0, z]), user, led_directions(2, 60.0), o)
    assert h[0, 0] > 0
    assert h[0, 1] == 0.0


@pytest.mark.parametrize("dtype,rtol", [(torch.float64, 1e-12), (torch.float32, 1e-5)])
def test_numpy_torch_agree(rng, dtype, rtol):
    o = OpticsParams()
    dirs = led_directions(20, 30.0)
    uav = rng.uniform([-20, -20, 8], [20, 20, 30], size=(64, 3))
    users = rng.uniform([-30, -30, 0], [30, 30, 0], size=(64, 12, 3))
    h_np = los_gain(uav, users, dirs, o)
    h_t = los_gain(torch.tensor(uav, dtype=dtype), torch.tensor(users, dtype=dtype),
                   torch.tensor(dirs, dtype=dtype), o)
    assert h_t.dtype == dtype and h_t.shape == (64, 12, 20)
    # f32: cos(phi) near 0 (edge of an LED's half space) loses relative precision, so the
    # absolute tolerance is relative to the largest gain
    np.testing.assert_allclose(h_t.double().numpy(), h_np, rtol=rtol, atol=rtol * h_np.max())


def test_broadcast_one_uav_many_batches(rng):
    o = OpticsParams()
    users = rng.uniform(-5, 5, size=(3, 4, 3)) * [1, 1, 0]
    h = los_gain(np.array([0.0, 0.0, 10.0]), users, led_directions(5, 20.0), o)
    assert h.shape == (3, 4, 5)
    np.testing.assert_allclose(h[1], los_gain(np.array([0.0, 0.0, 10.0]), users[1], led_directions(5, 20.0), o))


def test_estimate_relative_bound(rng):
    o = OpticsParams(csi_error_rel=0.05)
    h = rng.uniform(1e-7, 1e-5, size=(200, 4, 10))
    hh = estimate(h, rng, o)
    err = np.abs(hh - h)
    assert np.all(err <= 0.05 * np.abs(h) * (1 + 1e-12))
    # uniform on [-delta|h|, delta|h|]: mean |e|/(delta|h|) = 1/2, both signs occur
    ratio = (hh - h) / (0.05 * h)
    assert abs(np.mean(np.abs(ratio)) - 0.5) < 0.02
    assert ratio.min() < -0.9 and ratio.max() > 0.9
    g = torch.Generator().manual_seed(3)
    ht = torch.tensor(h)
    hht = estimate(ht, g, o)
    assert torch.all((hht - ht).abs() <= 0.05 * ht.abs() * (1 + 1e-12))
    assert torch.equal(estimate(ht, torch.Generator().manual_seed(3), o), hht)  # seeded
    np.testing.assert_array_equal(estimate(np.zeros((2, 3)), rng, o), 0.0)  # zero stays zero


def test_bad_arguments():
    o = OpticsParams()
    dirs = led_directions(3, 30.0)
    with pytest.raises(ValueError, match="uav_pos_m"):
        los_gain(np.array([0.0, 10.0]), np.zeros((2, 3)), dirs, o)
    with pytest.raises(ValueError, match="user_pos_m"):
        los_gain(np.array([0.0, 0.0, 10.0]), np.zeros(3), dirs, o)
    with pytest.raises(ValueError, match="uav_pos_m has non-finite"):
        los_gain(np.array([np.nan, 0.0, 10.0]), np.zeros((2, 3)), dirs, o)
    with pytest.raises(ValueError, match="user_pos_m has non-finite"):
        los_gain(np.array([0.0, 0.0, 10.0]), np.array([[0.0, np.inf, 0.0]]), dirs, o)
    with pytest.raises(ValueError, match="led_dirs"):
        los_gain(np.array([0.0, 0.0, 10.0]), np.zeros((2, 3)), dirs * 2, o)
    with pytest.raises(ValueError, match="distance 0"):
        los_gain(np.zeros(3), np.zeros((1, 3)), dirs, o)
    with pytest.raises(ValueError, match="pd_area_m2"):
        OpticsParams(pd_area_m2=-1e-4)
    with pytest.raises(ValueError, match="n_leds"):
        led_directions(0, 30.0)
    with pytest.raises(ValueError, match="tilt_deg"):
        led_directions(3, 95.0)
    with pytest.raises(ValueError, match="rng"):
        estimate(np.ones((2, 3)), 7, o)
