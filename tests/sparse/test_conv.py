"""Sparse convolutions against dense ``torch.nn.functional.conv3d`` on the densified input."""

import random

import pytest
import torch
import torch.nn.functional as F

import sgn.sparse as sp
from tests.helpers import at_sites, random_sparse


def dense_weight(conv):  # [out, kx, ky, kz, in] -> conv3d's [out, in, kx, ky, kz]
    return conv.weight.permute(0, 4, 1, 2, 3)


def active_output_mask(mask, kernel, stride, padding, dilation):
    ones = torch.ones((1, 1) + tuple(kernel), dtype=torch.float64)
    hit = F.conv3d(mask.unsqueeze(1).double(), ones, stride=stride, padding=padding, dilation=dilation)
    return hit[:, 0] > 0


SUBM_CASES = [
    # batch, shape, cin, cout, kernel, dilation, density
    (1, (7, 6, 5), 3, 4, 3, 1, 0.3),
    (2, (9, 8, 7), 5, 2, 5, 1, 0.1),
    (3, (6, 7, 8), 2, 3, (1, 1, 3), 1, 0.5),
    (2, (8, 5, 6), 4, 4, (3, 1, 1), 2, 0.2),
    (2, (8, 8, 4), 3, 5, (1, 3, 3), 3, 0.15),
    (1, (5, 5, 5), 1, 1, 1, 1, 0.01),
    (2, (10, 9, 6), 16, 16, 3, 1, 0.25),   # the fused small-channel path
    (1, (8, 8, 8), 40, 64, 3, 2, 0.05),    # the GEMM path
    (2, (6, 6, 6), 8, 8, 7, 1, 0.3),
    (2, (9, 7, 6), 40, 48, 1, 1, 0.4),     # 1x1x1 on the GEMM path: one GEMM per row block
]


@pytest.mark.parametrize("case", SUBM_CASES)
def test_subm_conv_matches_dense_conv3d(backend, case):
    b, shape, cin, cout, kernel, dil, density = case
    dense, mask, x = random_sparse(b, shape, cin, density, seed=hash(case) % 1000)
    conv = sp.SubMConv3d(cin, cout, kernel, dilation=dil).double()
    y = conv(x)
    k = sp.geometry.triple(kernel, "k")
    d = sp.geometry.triple(dil, "d")
    ref = F.conv3d(dense, dense_weight(conv), conv.bias, padding=[kk // 2 * dd for kk, dd in zip(k, d)], dilation=d)
    assert torch.equal(y.coords, x.coords)
    torch.testing.assert_close(y.features, at_sites(ref, x.coords), rtol=1e-10, atol=1e-10)


STRIDED_CASES = [
    # batch, shape, cin, cout, kernel, stride, padding, dilation, density
    (1, (8, 7, 6), 3, 4, 3, 2, 1, 1, 0.2),
    (2, (9, 9, 5), 2, 3, 3, 2, 0, 1, 0.3),
    (3, (7, 8, 9), 4, 2, 2, 2, 0, 1, 0.4),
    (2, (10, 6, 8), 3, 3, (1, 1, 3), 1, 0, 1, 0.1),
    (2, (8, 8, 8), 2, 2, (3, 1, 1), (2, 1, 1), (1, 0, 0), 2, 0.25),
    (1, (6, 6, 6), 3, 5, 5, 1, 1, 1, 0.05),
    (2, (11, 7, 6), 16, 16, 3, 2, 1, 1, 0.3),
    (1, (9, 9, 9), 33, 40, 3, 2, 1, 1, 0.1),
    (2, (7, 7, 7), 2, 3, 3, 1, 1, 3, 0.5),
]


@pytest.mark.parametrize("case", STRIDED_CASES)
def test_strided_conv_matches_dense_conv3d(backend, case):
    b, shape, cin, cout, kernel, stride, padding, dil, density = case
    dense, mask, x = random_sparse(b, shape, cin, density, seed=hash(case) % 1000)
    conv = sp.SparseConv3d(cin, cout, kernel, stride=stride, padding=padding, dilation=dil).double()
    y = conv(x)
    k, s = sp.geometry.triple(kernel, "k"), sp.geometry.triple(stride, "s")
    p, d = sp.geometry.triple(padding, "p"), sp.geometry.triple(dil, "d")
    ref = F.conv3d(dense, dense_weight(conv), conv.bias, stride=s, padding=p, dilation=d)
    assert y.spatial_shape == tuple(ref.shape[2:])
    expect = active_output_mask(mask, k, s, p, d)
    assert y.dense().shape[2:] == expect.shape[1:] == ref.shape[2:]
    got = torch.zeros_like(expect)
    c = y.coords.long()
    got[c[:, 0], c[:, 1], c[:, 2], c[:, 3]] = True
    assert torch.equal(got, expect), "active output sites differ from the dense receptive-field rule"
    keys = ((c[:, 0] * 10**3 + c[:, 1]) * 10**3 + c[:, 2]) * 10**3 + c[:, 3]
    assert torch.all(keys[1:] > keys[:-1]), "output coords must be sorted by (b, x, y, z)"
    torch.testing.assert_close(y.features, at_sites(ref, y.coords), rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("kernel,stride,padding", [(3, 2, 1), (2, 2, 0), ((1, 3, 3), (1, 2, 2), (0, 1, 1))])
def test_inverse_conv_restores_coords_and_matches_conv_transpose3d(backend, kernel, stride, padding):
    dense, mask, x = random_sparse(2, (8, 9, 6), 3, 0.2, seed=3)
    down = sp.SparseConv3d(3, 4, kernel, stride=stride, padding=padding, indice_key="d1").double()
    up = sp.SparseInverseConv3d(4, 2, kernel, indice_key="d1").double()
    y = down(x)
    z = up(y)
    assert torch.equal(z.coords, x.coords) and z.spatial_shape == x.spatial_shape
    k, s, p = (sp.geometry.triple(v, "v") for v in (kernel, stride, padding))
    # inverse conv == conv_transpose3d with the same geometry, weight [in, out, k...] = ours [out, k..., in]
    wt = up.weight.permute(4, 0, 1, 2, 3)
    out_pad = [xs - ((ys - 1) * ss - 2 * pp + kk) for xs, ys, ss, pp, kk in zip(x.spatial_shape, y.spatial_shape, s, p, k)]
    ref = F.conv_transpose3d(y.dense(), wt, up.bias, stride=s, padding=p, output_padding=out_pad)
    torch.testing.assert_close(z.features, at_sites(ref, x.coords), rtol=1e-10, atol=1e-10)


def test_conv_gradients_match_dense_conv3d(backend):
    dense, mask, x = random_sparse(2, (7, 6, 8), 4, 0.3, seed=11)
    for conv, kw in [(sp.SubMConv3d(4, 3, 3).double(), dict(padding=1)),
                     (sp.SparseConv3d(4, 3, 3, stride=2, padding=1).double(), dict(stride=2, padding=1))]:
        feats = x.features.clone().requires_grad_(True)
        y = conv(x.replace_features(feats))
        g = torch.randn_like(y.features)
        (y.features * g).sum().backward()
        d_in = dense.clone().requires_grad_(True)
        w = dense_weight(conv).detach().clone().requires_grad_(True)
        b = conv.bias.detach().clone().requires_grad_(True)
        ref = F.conv3d(d_in, w, b, **kw)
        gd = torch.zeros_like(ref)
        c = y.coords.long()
        gd.permute(0, 2, 3, 4, 1)[c[:, 0], c[:, 1], c[:, 2], c[:, 3]] = g
        (ref * gd).sum().backward()
        torch.testing.assert_close(feats.grad, at_sites(d_in.grad, x.coords), rtol=1e-9, atol=1e-10)
        torch.testing.assert_close(conv.weight.grad.permute(0, 4, 1, 2, 3), w.grad, rtol=1e-9, atol=1e-10)
        torch.testing.assert_close(conv.bias.grad, b.grad, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("subm", [True, False])
@pytest.mark.parametrize("cin,cout", [(3, 2), (33, 3)], ids=["fused", "gemm"])
def test_conv_gradcheck_float64(backend, subm, cin, cout):
    """Both conv paths (fused: <= 32 channels; gather + GEMM: wider); the wide case in
    gradcheck's fast mode (random projections), its full Jacobian has thousands of columns."""
    dense, mask, x = random_sparse(2, (5, 4, 5), cin, 0.4, seed=5)
    conv = (sp.SubMConv3d(cin, cout, (3, 1, 3)) if subm else
            sp.SparseConv3d(cin, cout, 3, stride=2, padding=1)).double()
    feats = x.features.clone().requires_grad_(True)
    w = conv.weight.detach().clone().requires_grad_(True)
    b = conv.bias.detach().clone().requires_grad_(True)

    def f(feats, w, b):
        return sp.functional.sparse_conv(x.replace_features(feats), w, b, conv.kernel_size,
                                         getattr(conv, "stride", 1), getattr(conv, "padding", 0),
                                         conv.dilation, subm=subm).features

    assert torch.autograd.gradcheck(f, (feats, w, b), fast_mode=cin > 32)


@pytest.mark.parametrize("algo", [1, 2])
def test_cpp_gemm_and_fused_paths_match_reference(algo):
    pytest.importorskip("sgn._C")
    from sgn.sparse import reference
    dense, mask, x = random_sparse(2, (9, 8, 7), 12, 0.3, seed=2, dtype=torch.float32)
    nbr = torch.ops.sgn.subm_map(x.coords, list(x.spatial_shape), 2, [3, 3, 3], [1, 1, 1])
    w = torch.randn(27, 12, 20)
    b = torch.randn(20)
    out = torch.ops.sgn.conv_forward(x.features, w, b, nbr, 13, algo)
    torch.testing.assert_close(out, reference.conv_forward(x.features, w, b, nbr, 13), rtol=1e-5, atol=1e-5)
    g = torch.randn(out.shape)
    gw = torch.ops.sgn.conv_weight_grad(x.features, g, nbr, 13, algo)
    torch.testing.assert_close(gw, reference.conv_weight_grad(x.features, g, nbr, 13), rtol=1e-4, atol=1e-4)


def test_random_conv_configs_match_dense(backend):
    """A sweep of random geometry: densities 1-50 %, batch 1-3, channels 1-64."""
    rng = random.Random(0)
    for trial in range(12):
        b = rng.randint(1, 3)
        shape = tuple(rng.randint(3, 9) for _ in range(3))
        cin, cout = rng.choice([1, 3, 16, 64]), rng.choice([1, 5, 16, 33])
        kernel = rng.choice([1, 3, 5, (1, 1, 3), (3, 1, 1), (1, 3, 3)])
        dil = rng.randint(1, 3)
        density = rng.choice([0.01, 0.1, 0.3, 0.5])
        dense, mask, x = random_sparse(b, shape, cin, density, seed=trial)
        stride, pad = rng.randint(1, 2), rng.randint(0, 1)
        k = sp.geometry.triple(kernel, "k")
        if any(s + 2 * pad - dil * (kk - 1) - 1 < 0 for s, kk in zip(shape, k)):
            continue
        conv = sp.SparseConv3d(cin, cout, kernel, stride=stride, padding=pad, dilation=dil).double()
        y = conv(x)
        ref = F.conv3d(dense, dense_weight(conv), conv.bias, stride=stride, padding=pad, dilation=dil)
        expect = active_output_mask(mask, k, (stride,) * 3, (pad,) * 3, (dil,) * 3)
        assert y.num_sites == int(expect.sum())
        torch.testing.assert_close(y.features, at_sites(ref, y.coords), rtol=1e-9, atol=1e-9)


def test_kernel_maps_are_cached_and_shared_between_layers(backend):
    dense, mask, x = random_sparse(1, (6, 6, 6), 4, 0.3, seed=1)
    c1, c2 = sp.SubMConv3d(4, 4, 3).double(), sp.SubMConv3d(4, 4, 3).double()
    y = c2(c1(x))
    assert y.kernel_maps is x.kernel_maps
    maps = [v for v in y.kernel_maps.maps() if isinstance(v, sp.KernelMap)]
    assert len(maps) == 1
    c3 = sp.SubMConv3d(4, 4, (1, 1, 3)).double()
    c3(y)
    assert len([v for v in y.kernel_maps.maps() if isinstance(v, sp.KernelMap)]) == 2


def test_empty_input_gives_empty_output(backend):
    x = sp.SparseTensor(torch.zeros(0, 3), torch.zeros(0, 4, dtype=torch.int32), (4, 4, 4), 2)
    for conv in [sp.SubMConv3d(3, 5, 3), sp.SparseConv3d(3, 5, 3, stride=2, padding=1, indice_key="e")]:
        y = conv(x)
        assert y.features.shape == (0, 5)
        y.features.sum().backward()
    z = sp.SparseInverseConv3d(5, 3, 3, indice_key="e")(sp.SparseConv3d(3, 5, 3, stride=2, padding=1,
                                                                           indice_key="e")(x))
    assert z.features.shape == (0, 3)


def test_repeated_runs_and_thread_counts_are_bit_identical():
    pytest.importorskip("sgn._C")
    dense, mask, x = random_sparse(2, (24, 24, 12), 32, 0.2, seed=9, dtype=torch.float32)
    results = []
    prev = torch.get_num_threads()
    try:
        for threads in (1, 2, 2, 1):
            torch.set_num_threads(threads)
            for cin, cout in [(32, 32), (32, 48)]:
                torch.manual_seed(0)
                conv = sp.SubMConv3d(32, cout, 3)
                down = sp.SparseConv3d(cout, 16, 3, stride=2, padding=1)
                xx = sp.SparseTensor(x.features.clone().requires_grad_(True), x.coords, x.spatial_shape, 2)
                y = down(conv(xx))
                y.features.square().sum().backward()
                results.append([y.features.detach(), xx.features.grad, conv.weight.grad, down.weight.grad])
    finally:
        torch.set_num_threads(prev)
    for i, r in enumerate(results):  # same config every 2 entries; threads 1, 2, 2, 1
        for a, b in zip(results[i % 2], r):
            assert torch.equal(a, b)


@pytest.mark.parametrize("cin,cout", [(16, 16), (8, 8), (8, 16), (16, 32), (5, 24), (12, 8), (32, 32)])
@pytest.mark.parametrize("reverse", [False, True])
def test_cpp_vector_kernels_match_reference_float32(cin, cout, reverse):
    """The AVX-512 / AVX2 fused kernels (float32, Cout a multiple of 8) against the torch backend."""
    pytest.importorskip("sgn._C")
    from sgn.sparse import reference
    dense, mask, x = random_sparse(2, (9, 8, 7), cin, 0.35, seed=cin + cout, dtype=torch.float32)
    nbr = torch.ops.sgn.subm_map(x.coords, list(x.spatial_shape), 2, [3, 3, 3], [1, 1, 1])
    w, b = torch.randn(27, cin, cout), torch.randn(cout)
    out = torch.ops.sgn.conv_forward(x.features, w, b, nbr, 13, 2, reverse)
    torch.testing.assert_close(out, reference.conv_forward(x.features, w, b, nbr, 13, 0, reverse), rtol=1e-4, atol=1e-4)
    g = torch.randn(out.shape)
    gw = torch.ops.sgn.conv_weight_grad(x.features, g, nbr, 13, 2)
    torch.testing.assert_close(gw, reference.conv_weight_grad(x.features, g, nbr, 13), rtol=1e-4, atol=1e-3)
