"""Scatter ops and unique_coords against torch's own scatter_reduce / unique, table-driven."""

import pytest
import torch

import sgn.sparse as sp
from tests.helpers import generator

SCATTER_TABLE = [
    # name, src rows, index, dim_size
    ("basic", [[1.0, 2.0], [3.0, -1.0], [5.0, 0.0]], [0, 1, 0], 2),
    ("empty slots", [[1.0, 2.0], [3.0, 4.0]], [3, 0], 5),
    ("ties (first row wins)", [[2.0, 1.0], [2.0, 1.0], [1.0, 1.0]], [1, 1, 1], 2),
    ("negative values", [[-3.0], [-1.0], [-2.0]], [0, 0, 0], 1),
    ("zero rows", [], [], 3),
    ("zero slots and rows", [], [], 0),
]


@pytest.mark.parametrize("name,rows,index,m", SCATTER_TABLE, ids=[t[0] for t in SCATTER_TABLE])
def test_scatter_table(backend, name, rows, index, m):
    c = len(rows[0]) if rows else 2
    src = torch.tensor(rows, dtype=torch.float64).reshape(len(rows), c)
    idx = torch.tensor(index, dtype=torch.long)
    ref_sum = torch.zeros(m, c, dtype=torch.float64).index_add_(0, idx, src)
    count = torch.bincount(idx, minlength=m).clamp(min=1).unsqueeze(1)
    assert torch.equal(sp.scatter_sum(src, idx, m), ref_sum)
    torch.testing.assert_close(sp.scatter_mean(src, idx, m), ref_sum / count)
    vals, arg = sp.scatter_max(src, idx, m)
    for slot in range(m):
        members = [i for i, s in enumerate(index) if s == slot]
        for ch in range(c):
            if not members:
                assert vals[slot, ch] == 0 and arg[slot, ch] == len(rows)
            else:
                best = max(rows[i][ch] for i in members)
                first = next(i for i in members if rows[i][ch] == best)
                assert vals[slot, ch] == best and arg[slot, ch] == first


def test_scatter_matches_torch_scatter_reduce_random(backend):
    g = generator(0)
    src = torch.randn(500, 7, generator=g, dtype=torch.float64)
    idx = torch.randint(0, 60, (500,), generator=g)
    e = idx.unsqueeze(1).expand(-1, 7)
    ref_max = torch.zeros(80, 7, dtype=torch.float64).scatter_reduce(0, e, src, "amax", include_self=False)
    ref_mean = torch.zeros(80, 7, dtype=torch.float64).scatter_reduce(0, e, src, "mean", include_self=False)
    torch.testing.assert_close(sp.scatter_max(src, idx, 80)[0], ref_max)
    torch.testing.assert_close(sp.scatter_mean(src, idx, 80), ref_mean)
    torch.testing.assert_close(sp.scatter_sum(src, idx, 80),
                               torch.zeros(80, 7, dtype=torch.float64).index_add_(0, idx, src))


@pytest.mark.parametrize("op", ["sum", "mean", "max"])
def test_scatter_gradcheck_float64(backend, op):
    g = generator(1)
    src = torch.randn(30, 3, generator=g, dtype=torch.float64, requires_grad=True)
    idx = torch.randint(0, 8, (30,), generator=g)
    fn = {"sum": lambda s: sp.scatter_sum(s, idx, 10), "mean": lambda s: sp.scatter_mean(s, idx, 10),
          "max": lambda s: sp.scatter_max(s, idx, 10)[0]}[op]
    assert torch.autograd.gradcheck(fn, (src,))


def test_scatter_rejects_out_of_range_index(backend):
    with pytest.raises(ValueError, match="index values"):
        sp.scatter_sum(torch.zeros(2, 1), torch.tensor([0, 5]), 3)
    with pytest.raises(ValueError, match="index must be int64"):
        sp.scatter_mean(torch.zeros(2, 1), torch.tensor([0, 1], dtype=torch.int32), 3)


def test_unique_coords_matches_torch_unique(backend):
    g = generator(2)
    coords = torch.stack([torch.randint(0, 3, (2000,), generator=g), torch.randint(0, 20, (2000,), generator=g),
                          torch.randint(0, 30, (2000,), generator=g), torch.randint(0, 5, (2000,), generator=g)], 1).int()
    u, inv, cnt = sp.unique_coords(coords)
    ru, rinv, rcnt = torch.unique(coords, dim=0, return_inverse=True, return_counts=True)
    assert torch.equal(u, ru) and torch.equal(inv, rinv) and torch.equal(cnt, rcnt)
    assert torch.equal(u[inv], coords)


def test_unique_coords_empty_and_errors(backend):
    u, inv, cnt = sp.unique_coords(torch.zeros(0, 4, dtype=torch.int32))
    assert u.shape == (0, 4) and inv.numel() == 0 and cnt.numel() == 0
    with pytest.raises(ValueError, match="non-negative"):
        sp.unique_coords(torch.tensor([[0, -1, 0, 0]], dtype=torch.int32))
    with pytest.raises(ValueError, match="int32"):
        sp.unique_coords(torch.zeros(3, 4, dtype=torch.int64))
