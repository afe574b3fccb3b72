import numpy as np

from companion.frames import enu_to_ned, ned_to_enu


def test_enu_ned_axes():
    # east 1 m, north 2 m, up 3 m  ->  north 2, east 1, down -3
    np.testing.assert_array_equal(enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(ned_to_enu([2.0, 1.0, -3.0]), [1.0, 2.0, 3.0])


def test_round_trip_batched(rng):
    v = rng.normal(size=(7, 3))
    np.testing.assert_allclose(ned_to_enu(enu_to_ned(v)), v)
