"""The C++ hash table and kernel maps against brute-force neighbour search."""

import itertools

import pytest
import torch

import sgn.sparse as sp
from sgn.sparse import reference
from tests.helpers import generator, random_sparse

cpp = pytest.importorskip("sgn._C")


@pytest.mark.parametrize("n,capacity", [(0, 16), (1, 2), (100, 128), (1000, 1024), (5000, 0)])
def test_hash_table_against_python_dict(n, capacity):
    """Including tables filled to capacity - 1 ... n of capacity (load factor near 1)."""
    g = generator(n)
    keys = torch.randperm(10 * n + 10, generator=g)[:n].long()
    tk, tv = torch.ops.sgn.hash_build(keys, capacity)
    truth = {int(k): i for i, k in enumerate(keys)}
    queries = torch.arange(-1, 10 * n + 12)
    got = torch.ops.sgn.hash_query(tk, tv, queries)
    expect = torch.tensor([truth.get(int(q), -1) for q in queries], dtype=torch.int32)
    assert torch.equal(got, expect)


def test_hash_table_reports_duplicates():
    with pytest.raises(RuntimeError, match="duplicate key 7 at row 2"):
        torch.ops.sgn.hash_build(torch.tensor([7, 3, 7, 3]), 0)


def brute_force_subm(coords, kernel, dilation, shape):
    index = {tuple(c): i for i, c in enumerate(coords.tolist())}
    offs = list(itertools.product(*[range(-(k // 2), k // 2 + 1) for k in kernel]))
    nbr = torch.full((len(coords), len(offs)), -1, dtype=torch.int32)
    for i, (b, x, y, z) in enumerate(coords.tolist()):
        for k, (dx, dy, dz) in enumerate(offs):
            q = (b, x + dx * dilation[0], y + dy * dilation[1], z + dz * dilation[2])
            nbr[i, k] = index.get(q, -1)
    return nbr


@pytest.mark.parametrize("kernel,dilation", [((3, 3, 3), (1, 1, 1)), ((1, 1, 3), (1, 1, 2)), ((5, 3, 1), (1, 2, 1))])
def test_subm_map_against_brute_force_with_grid_edges(kernel, dilation):
    # a full 4x3x5 block touches every face of the grid; batch 3
    shape = (4, 3, 5)
    dense, mask, x = random_sparse(3, shape, 1, 0.6, seed=4)
    full = torch.stack(torch.meshgrid(torch.arange(1), *[torch.arange(s) for s in shape], indexing="ij"), -1)
    for coords in (x.coords, full.reshape(-1, 4).int().contiguous()):
        expect = brute_force_subm(coords, kernel, dilation, shape)
        got = torch.ops.sgn.subm_map(coords, list(shape), 3, list(kernel), list(dilation))
        assert torch.equal(got, expect)
        assert torch.equal(reference.subm_map(coords, list(shape), 3, list(kernel), list(dilation)), expect)


def test_conv_map_and_invert_map_match_reference():
    dense, mask, x = random_sparse(2, (9, 7, 8), 1, 0.3, seed=8)
    args = (list(x.spatial_shape), 2, [3, 3, 3], [2, 2, 2], [1, 1, 1], [1, 1, 1], [5, 4, 4])
    oc, nbr = torch.ops.sgn.conv_map(x.coords, *args)
    roc, rnbr = reference.conv_map(x.coords, *args)
    assert torch.equal(oc, roc) and torch.equal(nbr, rnbr)
    assert torch.equal(torch.ops.sgn.invert_map(nbr, x.num_sites), reference.invert_map(rnbr, x.num_sites))


@pytest.mark.parametrize("shape,transposed", [((9, 7, 8), True), ((3000, 3000, 3000), False),
                                              ((3000, 3000, 3000), True)])
def test_conv_map_on_huge_grids_and_transposed_matches_reference(shape, transposed):
    """The CPU builder marks output sites in a bitmap over the output grid; a grid too large for
    one (here 1.4e10 sites) takes the sorted candidate keys: both equal the reference, rows in
    any order (shuffled)."""
    g = torch.Generator().manual_seed(3)
    n = 300
    coords = torch.stack([torch.randint(0, 2, (n,), generator=g)] +
                         [torch.randint(0, s, (n,), generator=g) for s in shape], 1).int()
    coords = torch.unique(coords, dim=0)
    coords = coords[torch.randperm(coords.shape[0], generator=g)].contiguous()
    k, s, p, d = [3, 2, 3], [2, 1, 2], [1, 0, 1], [1, 2, 1]
    if transposed:
        out_shape = [(e - 1) * st - 2 * pp + dd * (kk - 1) + 1 for e, st, pp, kk, dd in zip(shape, s, p, k, d)]
    else:
        out_shape = [(e + 2 * pp - dd * (kk - 1) - 1) // st + 1 for e, st, pp, kk, dd in zip(shape, s, p, k, d)]
    args = (list(shape), 2, k, s, p, d, out_shape, transposed)
    oc, nbr = torch.ops.sgn.conv_map(coords, *args)
    roc, rnbr = reference.conv_map(coords, *args)
    assert oc.shape[0] > coords.shape[0] // 2 and torch.equal(oc, roc) and torch.equal(nbr, rnbr)


def test_duplicate_coordinates_are_reported(backend):
    coords = torch.tensor([[0, 1, 1, 1], [0, 2, 2, 2], [0, 1, 1, 1]], dtype=torch.int32)
    x = sp.SparseTensor(torch.zeros(3, 2), coords, (4, 4, 4), 1)
    with pytest.raises(RuntimeError, match=r"duplicate coordinate .*\(0, 1, 1, 1\).*rows 0 and 2"):
        sp.SubMConv3d(2, 2, 3)(x)
