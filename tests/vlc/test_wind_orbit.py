"""The wind-aware orbit (vlc/alloc/orbit_search.py): its table is the one benchmarks/field_bound.py
chose on the training tasks (docs/field_bound.json), and it decodes like the fixed circles."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from vlc.alloc.orbit_search import WIND_TABLES, Circle, WindAwareOrbit
from vlc.env import BatchedUavVlcEnv, sample_task
from vlc.params import profile

DOC = Path(__file__).resolve().parents[2] / "docs" / "field_bound.json"


def _merged(rows):
    """Adjacent bins with the same circle merged (the code's table is written that way)."""
    out = []
    for upper, c in rows:
        if out and out[-1][1] == c:
            out[-1] = (upper, c)
        else:
            out.append((upper, c))
    return out


@pytest.mark.parametrize("n", [10, 20])
def test_table_is_the_benchmarks(n):
    res = next(r for r in json.loads(DOC.read_text())["results"] if r["n_leds"] == n)
    doc = [(math.inf if u is None else float(u), Circle(c["radius_m"], c["speed_m_s"], c["climb_m"], tuple(c["offset_m"])))
           for u, c in res["wind_aware_table"]]
    assert list(WIND_TABLES[("field", n)]) == _merged(doc)


def test_circle_follows_the_wind_estimate():
    p = profile("field")
    o = WindAwareOrbit(p)
    assert o.circle_index(None) == 0 and o.circle_index(np.array([1.0, 1.0])) == 0
    assert o.circle_index(np.array([3.0, 0.0])) == 1 and o.circle_index(np.array([0.0, -9.5])) == 2
    env = BatchedUavVlcEnv(p, 1, action_mode="orbit-residual", seed=0)
    env.reset([sample_task(5, p)])
    a = o.decide(env.observation(0))
    assert a.action_raw is not None and a.action_raw.shape == (env.act_dim,)
