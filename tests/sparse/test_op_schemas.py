"""Every C++ op against its schema, with ``torch.library.opcheck`` (torch's oracle, not ours):
no return aliases an input or another return, nothing the schema calls read-only is written,
and the fake kernels give the real outputs' shapes. On ordinary and on empty inputs, since an
empty early return is where a shared tensor slips in (``unique_coords`` once returned one empty
tensor twice, which torch.compile rejects at the first compiled call)."""

from __future__ import annotations

import pytest
import torch

from sgn.sparse.pool import POOL_MAX, POOL_SUM
from tests.helpers import random_sparse

pytest.importorskip("sgn._C")


def op_cases(n_sites: int, ops=None):
    """(name, op, args) of every sgn op on a volume with about ``n_sites`` active sites (0: none);
    ``ops`` is the namespace (torch.ops.sgn; tests/cuda_sim passes the simulated CUDA kernels')."""
    OPS = torch.ops.sgn if ops is None else ops
    if n_sites:
        _, _, x = random_sparse(2, (5, 6, 4), 3, n_sites / 240, seed=1, dtype=torch.float32)
        coords, feats = x.grid_coords.contiguous(), x.features.contiguous()
    else:
        coords, feats = torch.empty(0, 4, dtype=torch.int32), torch.empty(0, 3)
    shape, k3 = [5, 6, 4], [3, 3, 3]
    nbr = OPS.subm_map(coords, shape, 2, k3, [1, 1, 1])
    out_coords, down = OPS.conv_map(coords, shape, 2, [2, 2, 2], [2, 2, 2], [0, 0, 0], [1, 1, 1], [3, 3, 2])
    n, m = coords.shape[0], out_coords.shape[0]
    weight, bias = torch.randn(27, 3, 4), torch.randn(4)
    _, arg = OPS.pool_forward(feats, down, POOL_MAX)
    index = torch.arange(n) % 3
    keys = coords[:, 1].long() * 1000 + coords[:, 2].long()
    table_keys, table_vals = OPS.hash_build(keys.unique(), 0)
    x5 = torch.randn(2, 2, 3, 2, 5) if n_sites else torch.empty(2, 0, 3, 2, 5)
    return [
        ("hash_build", OPS.hash_build, (keys.unique(), 0)),
        ("hash_query", OPS.hash_query, (table_keys, table_vals, keys)),
        ("unique_coords", OPS.unique_coords, (coords,)),
        ("subm_map", OPS.subm_map, (coords, shape, 2, k3, [1, 1, 1])),
        ("conv_map", OPS.conv_map, (coords, shape, 2, [2, 2, 2], [2, 2, 2], [0, 0, 0], [1, 1, 1], [3, 3, 2])),
        ("conv_map transposed", OPS.conv_map,
         (coords, shape, 2, [2, 2, 2], [2, 2, 2], [0, 0, 0], [1, 1, 1], [10, 12, 8], True)),
        ("invert_map", OPS.invert_map, (down, n)),
        ("conv_forward", OPS.conv_forward, (feats, weight, bias, nbr, 13)),
        ("conv_forward reverse", OPS.conv_forward, (feats, weight, None, nbr, 13, 0, True)),
        ("conv_weight_grad", OPS.conv_weight_grad, (feats, torch.randn(n, 4), nbr, 13)),
        ("pool_forward sum", OPS.pool_forward, (feats, down, POOL_SUM)),
        ("pool_forward max", OPS.pool_forward, (feats, down, POOL_MAX)),
        ("pool_max_backward", OPS.pool_max_backward, (torch.randn(m, 3), arg, OPS.invert_map(down, n))),
        ("scatter_sum", OPS.scatter_sum, (feats, index, 3)),
        ("scatter_count", OPS.scatter_count, (index, 3)),
        ("scatter_max", OPS.scatter_max, (feats, index, 3)),
        ("voxelize", OPS.voxelize, (torch.rand(n, 4) * 3, [0.5, 0.4, 0.3], [0.0, 0.0, 0.0], [6, 6, 6], [2, 1, 0], 20, 3)),
        ("voxelize mean float64", OPS.voxelize,
         (torch.rand(n, 4, dtype=torch.float64) * 3, [0.5, 0.4, 0.3], [0.0, 0.0, 0.0], [6, 6, 6], [2, 1, 0], 20, 3,
          True, torch.float32)),
        ("upsample_head", OPS.upsample_head,
         (x5, torch.ones(5), torch.zeros(5), torch.randn(7, 5), torch.randn(7), 1e-5)),
    ] + ([] if ops is not None else [  # CPU-only ops (no simulated CUDA kernel)
        ("batch_norm_relu", OPS.batch_norm_relu,
         (feats, torch.ones(3), torch.zeros(3), torch.zeros(3), torch.ones(3), True, 0.1, 1e-3, True)),
        ("batch_norm_relu eval", OPS.batch_norm_relu,
         (feats, None, None, torch.zeros(3), torch.ones(3), False, 0.1, 1e-3, False)),
        ("batch_norm_relu_backward", OPS.batch_norm_relu_backward,
         (torch.randn(n, 3), feats, feats.relu(), torch.ones(3), torch.zeros(3), torch.ones(3), True, True, True,
          True)),
        ("point_mlp_voxelize", OPS.point_mlp_voxelize,
         (torch.rand(n, 3) * 3, torch.zeros(n, dtype=torch.long), torch.zeros(3), torch.full((3,), 3.0), [6, 6, 6],
          1, 0.5, 1e-4, torch.randn(4, 9), torch.randn(4), torch.ones(4), torch.zeros(4), 1e-5)),
    ])


CASES = [(n, name) for n in (60, 0) for name, _, _ in op_cases(60)]


@pytest.mark.parametrize("n_sites,name", CASES, ids=[f"{name}-{'empty' if n == 0 else n}" for n, name in CASES])
def test_op_obeys_its_schema(n_sites, name):
    _, op, args = next(c for c in op_cases(n_sites) if c[0] == name)
    torch.library.opcheck(op, args, test_utils=("test_schema", "test_faketensor"))


def check_no_aliasing_returns(cases) -> None:
    """No op of ``cases`` returns one of its inputs, or one tensor (or storage) twice."""
    for name, op, args in cases:
        out = op(*args)
        outs = list(out) if isinstance(out, (tuple, list)) else [out]
        ins = [a for a in args if isinstance(a, torch.Tensor)]
        for i, o in enumerate(outs):
            others = [p for j, p in enumerate(outs) if j != i]
            assert all(o is not t for t in ins), f"{name}: return {i} is an input"
            assert all(o is not p for p in others), f"{name}: return {i} is returned twice"
            assert not any(shares_storage(o, t) for t in ins), f"{name}: return {i} is a view of an input"
            assert not any(shares_storage(o, p) for p in others), f"{name}: return {i} shares another's storage"


def shares_storage(a: torch.Tensor, b: torch.Tensor) -> bool:
    return a.numel() > 0 and b.numel() > 0 and a.untyped_storage().data_ptr() == b.untyped_storage().data_ptr()


@pytest.mark.parametrize("n_sites", [60, 0], ids=["sites", "empty"])
def test_no_op_returns_a_tensor_twice_or_an_input(n_sites):
    check_no_aliasing_returns(op_cases(n_sites))
