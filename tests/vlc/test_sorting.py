"""vlc._backend.stable_sort: the batched environment's sort of short rows must give exactly
torch's stable sort (values and indices), ties in index order, -0.0 equal to 0.0 and NaN the
largest value, as ``torch.sort(stable=True)`` does."""

from __future__ import annotations

import pytest
import torch

from vlc._backend import stable_argsort, stable_sort


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("k", [1, 2, 4, 20, 30])
@pytest.mark.parametrize("descending", [False, True])
def test_stable_sort_equals_torchs(dtype, k, descending):
    g = torch.Generator().manual_seed(k)
    ties = torch.randint(-3, 4, (400, k), generator=g).to(dtype) * 0.5  # many equal values
    zero = ties == 0
    ties[zero] = torch.where(torch.rand(int(zero.sum()), generator=g) < 0.5, -0.0, 0.0).to(dtype)
    ties[1] = float("inf")
    ties[2] = -float("inf")
    if k > 1:
        ties[0, 0] = float("nan")
        ties[3, k // 2] = float("nan")
    x = torch.cat([ties, torch.rand(400, k, generator=g, dtype=dtype) - 0.5]).reshape(2, 400, k)
    v, i = stable_sort(x, descending)
    v_ref, i_ref = torch.sort(x, dim=-1, stable=True, descending=descending)
    assert torch.equal(i, i_ref)
    assert torch.equal(v.nan_to_num(7.0), v_ref.nan_to_num(7.0))
    assert torch.equal(stable_argsort(x, descending), i_ref)
