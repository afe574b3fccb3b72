import os

import pytest

# Keep the two cores of the test machine for the test runner and the processes it starts.
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(12345)
