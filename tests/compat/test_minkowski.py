"""``sgn.compat.MinkowskiEngine`` against MinkowskiEngine 0.5.4 itself (outputs, coordinates and
gradients recorded from the real package, tests/compat/make_minkowski_fixtures.py, for every layer
and ME's example networks, whose recorded state_dicts load with ``strict=True``), against dense
torch (``conv{1,2,3}d`` / ``conv_transpose`` / pooling / per-batch reductions, a brute-force dense
conv in 4D), ``gradcheck`` in float64, and ME's coordinate-manager rules one by one."""

from __future__ import annotations

import itertools
import sys
import textwrap

import pytest
import torch
import torch.nn.functional as F

import sgn.compat.MinkowskiEngine as ME
from tests.compat import make_minkowski_fixtures as fixtures
from tests.helpers import run_python



@pytest.fixture(scope="module")
def real() -> dict:
    """What MinkowskiEngine computed (the committed fixture file)."""
    return torch.load(fixtures.OUT, weights_only=False)


# ME averages a TensorField's points with float32 weights ``1 / count`` even in float64
FLOAT32_WEIGHTS = {"tensor_field", "MinkowskiFCNN"}


def assert_close(got: torch.Tensor, ref: torch.Tensor, rel: float, what: str) -> None:
    """``max |got - ref| <= rel * max |ref|`` (float noise relative to the tensor's scale)."""
    assert got.shape == ref.shape, what
    err = float((got.to(ref.dtype) - ref).abs().max()) if ref.numel() else 0.0
    scale = float(ref.abs().max()) if ref.numel() else 0.0
    assert err <= rel * max(scale, 1e-30), f"{what}: max |ours - ME| = {err:.3g}, {err / max(scale, 1e-30):.3g} " \
                                           f"of max |ME| = {scale:.3g} (allowed {rel:.0e})"


def assert_records_equal(got: dict, ref: dict, rel: float, rel_grad: float | None = None) -> None:
    """Outputs (coordinates exactly, features) to ``rel`` of each tensor's scale, input and parameter
    gradients to ``rel_grad`` (default ``rel``)."""
    rel_grad = rel if rel_grad is None else rel_grad
    assert len(got["outputs"]) == len(ref["outputs"])
    for i, (g, r) in enumerate(zip(got["outputs"], ref["outputs"])):
        assert g.keys() == r.keys()
        if "tensor" in r:
            assert_close(g["tensor"], r["tensor"], rel, f"output {i}")
            continue
        assert torch.equal(g["C"], r["C"]), f"output {i}: coordinates"
        if "F" in r:
            assert g["tensor_stride"] == r["tensor_stride"]
            assert_close(g["F"], r["F"], rel, f"output {i}")
    if ref["grad_features"] is None:
        assert got["grad_features"] is None
    else:
        assert_close(got["grad_features"], ref["grad_features"], rel_grad, "input gradient")
    assert got["grad_params"].keys() == ref["grad_params"].keys()
    for name, g in ref["grad_params"].items():
        assert_close(got["grad_params"][name], g, rel_grad, name)


# ---------------------------------------------------------------- against MinkowskiEngine's outputs

@pytest.mark.parametrize("name", list(fixtures.LAYER_CASES))
def test_layers_equal_minkowskiengines_outputs_and_gradients(name, real):
    real = real["layers"][name]
    got = fixtures.run_case(ME, fixtures.LAYER_CASES[name][-1], real["input"])
    if name in fixtures.ME_CPU_WRONG:
        return  # (test_where_mes_cpu_build_is_wrong_ours_equals_brute_force)
    f32 = real["input"]["features"].dtype == torch.float32 or name in FLOAT32_WEIGHTS
    assert_records_equal(got, real["result"], 1e-6 if f32 else 1e-12)


@pytest.mark.parametrize("name", list(fixtures.NET_CASES))
def test_example_networks_load_me_state_dicts_and_equal_its_outputs(name, real):
    real = real["nets"][name]
    got, _ = fixtures.run_net(ME, name, state_dict=real["state_dict"])  # load_state_dict(strict=True)
    if fixtures.net_dtype(name) == torch.float32:
        # float32 noise, grown in the gradients by batch norms of a few voxels at the coarse strides
        assert_records_equal(got, real["result"], 1e-5, rel_grad=1e-3)
    elif name in FLOAT32_WEIGHTS:
        assert_records_equal(got, real["result"], 1e-6)
    else:  # (parameter gradients are stored in float32)
        assert_records_equal(got, real["result"], 1e-9, rel_grad=1e-6)
    if "logits" in real["result"]:  # ours in batch order; ME's in its origin map's (hash) order
        assert torch.equal(got["logits"], got["outputs"][0]["F"])
        assert_close(torch.sort(got["logits"], 0).values, torch.sort(real["result"]["logits"], 0).values, 1e-9,
                     "logits")


def _me_cpu_labels(cells: torch.Tensor, labels: torch.Tensor, ignore: int) -> list[int]:
    """ME's CPU label quantization, slip included: a voxel whose points disagree has ignore_label
    written at ``inverse_mapping[u]`` (the voxel of input row ``u``) instead of at ``u``."""
    seen, inverse, colabels, state = {}, [], [], []
    for c, lab in zip(map(tuple, cells.tolist()), labels.tolist()):
        if c not in seen:
            seen[c] = len(colabels)
            state.append(lab)
            colabels.append(lab)
        else:
            u = seen[c]
            if state[u] != lab and state[u] != ignore:
                state[u] = ignore
                colabels[inverse[u]] = ignore
        inverse.append(seen[c])
    return colabels


def test_where_mes_cpu_build_is_wrong_ours_equals_brute_force(real):
    """ME 0.5.4's CPU build: MAX_POOL quantization starts each max at 0; a strided tensor sliced at a
    TensorField (``inverse_mapping`` of a strided map) takes other voxels' features (its stride map
    lists pairs in hash order and is indexed as if in row order); sparse_quantize's labels mark
    the wrong voxel. Ours equal brute force there, ME's recorded outputs differ as described."""
    rec = real["layers"]["tensor_field_me_cpu_defects"]
    inp, me = rec["input"], rec["result"]["outputs"]
    got = fixtures.run_case(ME, fixtures.LAYER_CASES["tensor_field_me_cpu_defects"][-1], inp)["outputs"]
    pts, feats = fixtures.field_points(inp["coordinates"], 3, 4)
    feats = feats.detach()
    cells = torch.floor(pts).long()
    uniq, inv = torch.unique(cells, dim=0, return_inverse=True)
    true_max = feats.new_full((len(uniq), 3), float("-inf")).scatter_reduce(0, inv[:, None].expand(-1, 3), feats,
                                                                            "amax")
    assert torch.equal(got[0]["C"], uniq.int()) and torch.equal(got[0]["F"], true_max)
    assert torch.equal(me[0]["C"], uniq.int()) and torch.equal(me[0]["F"], true_max.clamp(min=0))
    assert bool((true_max < 0).any())
    assert torch.equal(got[1]["C"], me[1]["C"])
    assert_close(got[1]["F"], me[1]["F"], 1e-6, "pooled")
    cells2 = cells.clone()
    cells2[:, 1:] = cells2[:, 1:] // 2 * 2
    truth = me[1]["F"][ME.coordinate_map.find_rows(me[1]["C"], cells2.int())]
    assert_close(got[2]["tensor"], truth, 1e-6, "strided slice")
    assert_close(got[3]["tensor"], torch.cat([truth, feats], 1), 1e-6, "strided cat_slice")
    assert float((me[2]["tensor"] - truth).abs().max()) > 0.5
    qpts, qlabels = fixtures.quantize_points(inp)
    qcells = torch.floor(qpts / 1.5).int()
    ours = got[4]["tensor"].long()
    first = ME.utils.quantize(qcells)[0]
    for i, row in enumerate(first.tolist()):
        mine = qlabels[(qcells == qcells[row]).all(1)]
        assert int(ours[i]) == (int(mine[0]) if bool((mine == mine[0]).all()) else -100)
    assert me[4]["tensor"].long().tolist() == _me_cpu_labels(qcells, qlabels, -100) != ours.tolist()


def test_fixture_file_is_the_scripts_and_mes(real):
    assert real["version"] == "0.5.4" and real["commit"] == "02fc608"
    assert list(real["layers"]) == list(fixtures.LAYER_CASES) and list(real["nets"]) == list(fixtures.NET_CASES)


# ---------------------------------------------------------------- against dense torch

def draw(shape, batch=2, channels=3, density=0.3, seed=0, tensor_stride=1, dtype=torch.float64):
    """Unique random coordinates (random order) and float64 features (fixtures.draw)."""
    return fixtures.draw(shape, batch, channels, density, seed, tensor_stride, dtype)


def densify(coords, feats, shape, tensor_stride=1):
    """``[B, C, *shape]`` with the rows at ``coords / tensor_stride``."""
    b = int(coords[:, 0].max()) + 1
    out = feats.new_zeros((b, feats.shape[1]) + tuple(shape))
    c = coords.long()
    c[:, 1:] //= tensor_stride
    out.movedim(1, -1)[tuple(c.t())] = feats
    return out


def at(dense, coords, tensor_stride):
    """Rows of a dense ``[B, C, *S]`` at ``coords / tensor_stride``."""
    c = coords.long()
    c[:, 1:] //= tensor_stride
    return dense.movedim(1, -1)[tuple(c.t())]


def torch_weight(kernel, kernel_size):
    """ME's ``kernel [K, Cin, Cout]`` (first axis fastest) as torch's ``[Cout, Cin, *kernel_size]``."""
    D = len(kernel_size)
    w = kernel.reshape(*reversed(kernel_size), kernel.shape[1], kernel.shape[2])
    return w.permute(D + 1, D, *range(D - 1, -1, -1))


CONV = {1: (F.conv1d, F.conv_transpose1d), 2: (F.conv2d, F.conv_transpose2d), 3: (F.conv3d, F.conv_transpose3d)}


def padding(kernel_size, dilation):
    return [(k // 2) * d if k % 2 else 0 for k, d in zip(kernel_size, dilation)]


def dense_conv(dense, weight, bias, kernel_size, stride, dilation):
    """torch's conv with ME's offsets: ``out[o] = sum_a W[a] x[o s + a d - p]``, ``p = k // 2 * d``
    (odd) or 0 (even), the input padded enough on the high side for every site's window."""
    D = len(kernel_size)
    p = padding(kernel_size, dilation)
    hi = [(k - 1) * d - q + s for k, d, q, s in zip(kernel_size, dilation, p, stride)]
    x = F.pad(dense, [v for j in reversed(range(D)) for v in (p[j], hi[j])])
    return CONV[D][0](x, weight, bias, stride, 0, dilation)


CONV_CASES = [  # D, shape, kernel, stride, dilation, tensor stride
    (3, (7, 6, 5), (3, 3, 3), 1, 1, 1), (3, (7, 6, 5), (3, 3, 3), 1, 2, 1), (3, (7, 6, 5), (3, 1, 5), 1, 1, 1),
    (3, (6, 6, 6), (2, 2, 2), 1, 1, 1), (3, (8, 6, 6), (2, 2, 2), 2, 1, 1), (3, (8, 6, 6), (3, 3, 3), 2, 1, 1),
    (3, (9, 7, 6), (3, 3, 3), 3, 1, 1), (3, (6, 6, 4), (3, 3, 3), 2, 1, 2), (3, (8, 6, 6), (1, 1, 1), 2, 1, 1),
    (3, (8, 8, 6), (2, 3, 1), (2, 1, 2), 1, 1), (2, (9, 8), (3, 3), 2, 1, 1), (1, (16,), (5,), 2, 1, 1),
    (2, (8, 8), (4, 2), 2, 1, 2),
]


@pytest.mark.parametrize("D,shape,ks,stride,dil,ts", CONV_CASES)
def test_conv_matches_dense_conv_at_mes_output_sites(D, shape, ks, stride, dil, ts):
    """A conv's outputs land on ``floor(c / (ts s)) * ts s`` and equal the dense conv with padding
    ``k // 2 * d`` (odd) or 0 (even) there, forward and backward."""
    coords, feats = draw(shape, seed=sum(ks) + D, tensor_stride=ts)
    leaf = feats.clone().requires_grad_()
    x = ME.SparseTensor(leaf, coordinates=coords, tensor_stride=ts)
    conv = ME.MinkowskiConvolution(3, 4, kernel_size=ks, stride=stride, dilation=dil, bias=True, dimension=D).double()
    y = conv(x)
    s = ME.convert_to_int_list(stride, D)
    out_ts = [ts * v for v in s]
    assert y.tensor_stride == out_ts
    cells = coords.long()
    cells[:, 1:] = torch.div(cells[:, 1:], torch.tensor(out_ts), rounding_mode="floor") * torch.tensor(out_ts)
    assert torch.equal(torch.unique(y.C.long(), dim=0), torch.unique(cells, dim=0))
    dense = densify(coords, feats, shape, ts).requires_grad_()
    w = conv.kernel.reshape(1, 3, 4) if conv.use_mm else conv.kernel
    ref = dense_conv(dense, torch_weight(w, ME.convert_to_int_list(ks, D)), conv.bias.view(-1),
                     ME.convert_to_int_list(ks, D), s, ME.convert_to_int_list(dil, D))
    c = y.C.long()
    c[:, 1:] //= torch.tensor(out_ts)
    want = ref.movedim(1, -1)[tuple(c.t())]
    torch.testing.assert_close(y.F, want)
    g = torch.randn(y.F.shape, dtype=y.F.dtype, generator=torch.Generator().manual_seed(1))
    (y.F * g).sum().backward()
    (want * g).sum().backward()
    torch.testing.assert_close(leaf.grad, at(dense.grad, coords, ts))


def dense_conv_nd(dense, kernel, kernel_size, stride, tensor_stride=1):
    """A brute-force dense conv of any dimension: ``out[o] = sum_k x[o * s + off_k] @ W[k]`` with ME's
    offsets (centred odd sizes), on the grid of ``dense [B, C, *S]``; output grid ``ceil(S / s)``."""
    D = len(kernel_size)
    offs = ME.kernel_generator.region_offsets(ME.RegionType.HYPER_CUBE, kernel_size, [1] * D, [1] * D)
    pad = [max(0, -int(offs[:, j].min())) for j in range(D)]
    hi = [max(0, int(offs[:, j].max())) + stride for j in range(D)]
    x = F.pad(dense, [v for j in reversed(range(D)) for v in (pad[j], hi[j])])
    out_shape = [-(-s // stride) for s in dense.shape[2:]]
    out = dense.new_zeros((dense.shape[0], kernel.shape[2], *out_shape))
    for k, off in enumerate(offs.tolist()):
        sl = [slice(None), slice(None)] + [slice(pad[j] + off[j], pad[j] + off[j] + stride * out_shape[j], stride)
                                           for j in range(D)]
        out = out + torch.einsum("bc...,cd->bd...", x[tuple(sl)], kernel[k])
    return out


def test_dense_brute_force_conv_is_conv3d():
    """(the 4D oracle below is checked against torch's conv3d first)"""
    coords, feats = draw((7, 6, 5), seed=3)
    dense = densify(coords, feats, (7, 6, 5))
    kernel = torch.randn(27, 3, 2, dtype=torch.float64)
    ref = F.conv3d(dense, torch_weight(kernel, [3, 3, 3]), None, 2, 1)
    torch.testing.assert_close(dense_conv_nd(dense, kernel, [3, 3, 3], 2)[:, :, : ref.shape[2], : ref.shape[3],
                                                                        : ref.shape[4]], ref)


@pytest.mark.parametrize("stride", [1, 2])
def test_4d_conv_and_transposed_conv_match_a_dense_4d_conv(stride):
    shape = (5, 4, 4, 3)
    coords, feats = draw(shape, channels=2, density=0.2, seed=7)
    x = ME.SparseTensor(feats.clone().requires_grad_(), coordinates=coords)
    conv = ME.MinkowskiConvolution(2, 3, kernel_size=3, stride=stride, dimension=4).double()
    y = conv(x)
    ref = dense_conv_nd(densify(coords, feats, shape), conv.kernel.detach(), [3] * 4, stride)
    torch.testing.assert_close(y.F, at(ref, y.C, stride))
    up = ME.MinkowskiConvolutionTranspose(3, 2, kernel_size=3, stride=stride, dimension=4).double()
    z = up(y)
    assert z.coordinate_map_key == x.coordinate_map_key  # back on the input's map
    # the transposed conv is the adjoint of the strided conv it inverts: its input gradient for an
    # output gradient g is the dense conv of g with the kernel's Cin / Cout swapped
    g = torch.randn(z.F.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    adj = dense_conv_nd(densify(x.C, g, shape), up.kernel.detach().transpose(1, 2), [3] * 4, stride)
    yy = y.F.detach().requires_grad_()
    zz = up(ME.SparseTensor(yy, coordinate_map_key=y.coordinate_map_key, coordinate_manager=y.coordinate_manager))
    (gy,) = torch.autograd.grad((zz.F * g).sum(), yy)
    torch.testing.assert_close(gy, at(adj, y.C, stride))


TRANSPOSE_CASES = [(3, (8, 6, 6), (2, 2, 2), 2), (3, (8, 6, 6), (3, 3, 3), 2), (3, (7, 6, 5), (3, 3, 3), 1),
                   (2, (9, 8), (3, 2), 2), (1, (15,), (4,), 2)]


@pytest.mark.parametrize("D,shape,ks,stride", TRANSPOSE_CASES)
def test_transposed_conv_matches_dense_conv_transpose_on_the_finer_map(D, shape, ks, stride):
    coords, feats = draw(shape, seed=11 + D)
    x = ME.SparseTensor(feats, coordinates=coords)
    down = ME.MinkowskiConvolution(3, 4, kernel_size=ks, stride=stride, dimension=D).double()
    y = down(x)
    yf = y.F.detach().clone().requires_grad_()
    y = ME.SparseTensor(yf, coordinate_map_key=y.coordinate_map_key, coordinate_manager=y.coordinate_manager)
    up = ME.MinkowskiConvolutionTranspose(4, 2, kernel_size=ks, stride=stride, bias=True, dimension=D).double()
    z = up(y)
    assert z.coordinate_map_key == x.coordinate_map_key and torch.equal(z.C, x.C)
    ks = list(ks)
    dense = densify(y.C, yf.detach(), [-(-s // stride) for s in shape], stride).requires_grad_()
    w = torch_weight(up.kernel, ks).transpose(0, 1)  # [Cin, Cout, *k]
    p = padding(ks, [1] * D)
    ref = CONV[D][1](dense, w, up.bias.view(-1), stride, p, output_padding=[stride - 1] * D)
    want = at(ref, z.C, 1)
    torch.testing.assert_close(z.F, want)
    g = torch.randn(z.F.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    (z.F * g).sum().backward()
    (want * g).sum().backward()
    torch.testing.assert_close(yf.grad, at(dense.grad, y.C, stride))


@pytest.mark.parametrize("ks,stride", [(2, 2), (3, 2), (4, 2)])
def test_generative_transposed_conv_makes_every_reachable_site(ks, stride):
    """Its output sites are exactly the support of the dense conv_transpose of the input's
    occupancy, and its values the dense conv_transpose there."""
    coords, feats = draw((4, 4, 3), density=0.25, seed=5, tensor_stride=4)
    x = ME.SparseTensor(feats, coordinates=coords, tensor_stride=4)
    gen = ME.MinkowskiGenerativeConvolutionTranspose(3, 2, kernel_size=ks, stride=stride, dimension=3).double()
    z = gen(x)
    assert z.tensor_stride == [2, 2, 2] and z.coordinate_map_key != x.coordinate_map_key
    p = padding([ks] * 3, [1] * 3)
    occ = densify(coords, torch.ones(len(coords), 1, dtype=torch.float64), (4, 4, 3), 4)
    # output grid index n = 2 i + a - p; shift by p so that every reached site has index >= 0
    reach = F.conv_transpose3d(occ, torch.ones(1, 1, ks, ks, ks, dtype=torch.float64), stride=stride)
    want_sites = reach[:, 0].nonzero()
    want_sites[:, 1:] = (want_sites[:, 1:] - p[0]) * 2
    assert torch.equal(torch.unique(z.C.long(), dim=0), torch.unique(want_sites, dim=0))
    dense = densify(coords, feats, (4, 4, 3), 4)
    ref = F.conv_transpose3d(dense, torch_weight(gen.kernel.detach(), [ks] * 3).transpose(0, 1), stride=stride)
    c = z.C.long()
    c[:, 1:] = c[:, 1:] // 2 + p[0]
    torch.testing.assert_close(z.F, ref.movedim(1, -1)[tuple(c.t())])


def test_hypercross_conv_matches_a_dense_conv_with_a_cross_kernel():
    coords, feats = draw((7, 6, 5), seed=21)
    x = ME.SparseTensor(feats, coordinates=coords)
    kg = ME.KernelGenerator(kernel_size=(3, 5, 3), region_type=ME.RegionType.HYPER_CROSS, dimension=3)
    conv = ME.MinkowskiConvolution(3, 2, kernel_generator=kg, dimension=3).double()
    assert conv.kernel.shape == (1 + 2 + 4 + 2, 3, 2)
    y = conv(x)
    w = torch.zeros(2, 3, 3, 5, 3, dtype=torch.float64)
    offs = kg.offsets([1, 1, 1])
    for k, (a, b, c) in enumerate(offs.tolist()):
        w[:, :, a + 1, b + 2, c + 1] = conv.kernel[k].detach().t()
    ref = F.conv3d(densify(coords, feats, (7, 6, 5)), w, padding=(1, 2, 1))
    torch.testing.assert_close(y.F, at(ref, y.C, 1))


@pytest.mark.parametrize("stride", [1, 2])
def test_channelwise_conv_matches_a_dense_depthwise_conv(stride):
    coords, feats = draw((8, 6, 6), seed=23)
    x = ME.SparseTensor(feats, coordinates=coords)
    conv = ME.MinkowskiChannelwiseConvolution(3, kernel_size=3, stride=stride, bias=True, dimension=3).double()
    y = conv(x)
    w = torch_weight(torch.diag_embed(conv.kernel.detach()), [3, 3, 3])  # [C, C, 3, 3, 3] diagonal
    ref = dense_conv(densify(coords, feats, (8, 6, 6)), w, conv.bias.detach().view(-1), [3] * 3, [stride] * 3,
                     [1] * 3)
    torch.testing.assert_close(y.F, at(ref, y.C, stride))


@pytest.mark.parametrize("kind,ks,stride", [("Max", 2, 2), ("Avg", 2, 2), ("Sum", 2, 2), ("Max", 3, 2),
                                            ("Avg", 3, 2), ("Sum", 3, 1), ("Max", 3, 3)])
def test_pooling_matches_dense_pooling_over_the_present_inputs(kind, ks, stride):
    coords, feats = draw((9, 6, 6), seed=ks * 7 + stride)
    leaf = feats.clone().requires_grad_()
    x = ME.SparseTensor(leaf, coordinates=coords)
    y = getattr(ME, f"Minkowski{kind}Pooling")(kernel_size=ks, stride=stride, dimension=3)(x)
    dense = densify(coords, feats, (9, 6, 6)).requires_grad_()
    occ = densify(coords, torch.ones(len(coords), 1, dtype=torch.float64), (9, 6, 6))
    # kernel == stride: the cell [o, o + s); else the window centred (odd sizes) on o
    p = 0 if ks == stride else ks // 2
    if kind == "Max":
        big = torch.where(occ.bool().expand_as(dense), dense, torch.full_like(dense, -1e9))
        ref = F.max_pool3d(F.pad(big, [p, p] * 3, value=-1e9), ks, stride, ceil_mode=True)
    else:
        total = F.avg_pool3d(F.pad(dense, [p, p] * 3), ks, stride, ceil_mode=True, divisor_override=1)
        ref = total if kind == "Sum" else total / F.avg_pool3d(F.pad(occ, [p, p] * 3), ks, stride, ceil_mode=True,
                                                             divisor_override=1).clamp(min=1)
    want = at(ref, y.C, stride)
    torch.testing.assert_close(y.F, want)
    g = torch.randn(y.F.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(4))
    (y.F * g).sum().backward()
    (want * g).sum().backward()
    torch.testing.assert_close(leaf.grad, at(dense.grad, coords, 1))


def test_pooling_transpose_copies_each_cells_row_or_sums_the_rows_that_reach_it():
    coords, feats = draw((8, 6, 6), seed=31)
    x = ME.SparseTensor(feats, coordinates=coords)
    y = ME.MinkowskiSumPooling(kernel_size=2, stride=2, dimension=3)(x)
    z = ME.MinkowskiPoolingTranspose(kernel_size=2, stride=2, dimension=3)(y)
    assert z.coordinate_map_key == x.coordinate_map_key
    cells = x.C.clone()
    cells[:, 1:] = cells[:, 1:] // 2 * 2
    idx = ME.coordinate_map.find_rows(y.C, cells)
    torch.testing.assert_close(z.F, y.F[idx])
    w = ME.MinkowskiPoolingTranspose(kernel_size=3, stride=2, dimension=3)(y)
    dense = densify(y.C, y.F, (4, 3, 3), 2)
    ref = F.conv_transpose3d(dense, torch.eye(3, dtype=torch.float64).view(3, 3, 1, 1, 1).expand(3, 3, 3, 3, 3),
                             stride=2, padding=1, output_padding=1)
    torch.testing.assert_close(w.F, at(ref, w.C, 1))


def per_batch(x, fn):
    return torch.stack([fn(x.F[x.C[:, 0] == b]) for b in range(int(x.C[:, 0].max()) + 1)])


def test_global_pooling_broadcast_and_instance_norm_match_per_batch_torch():
    coords, feats = draw((6, 5, 5), batch=3, seed=41)
    x = ME.SparseTensor(feats, coordinates=coords)
    for cls, fn in ((ME.MinkowskiGlobalSumPooling, lambda f: f.sum(0)), (ME.MinkowskiGlobalAvgPooling,
                                                                          lambda f: f.mean(0)),
                    (ME.MinkowskiGlobalMaxPooling, lambda f: f.max(0).values)):
        g = cls()(x)
        assert g.tensor_stride == [0, 0, 0] and torch.equal(g.C[:, 0], torch.arange(3, dtype=torch.int32))
        torch.testing.assert_close(g.F, per_batch(x, fn))
    glob = ME.MinkowskiGlobalAvgPooling()(x)
    rows = glob.F[x.C[:, 0].long()]
    torch.testing.assert_close(ME.MinkowskiBroadcastAddition()(x, glob).F, x.F + rows)
    torch.testing.assert_close(ME.MinkowskiBroadcastMultiplication()(x, glob).F, x.F * rows)
    torch.testing.assert_close(ME.MinkowskiBroadcastConcatenation()(x, glob).F, torch.cat([x.F, rows], 1))
    inorm = ME.MinkowskiInstanceNorm(3).double()
    with torch.no_grad():
        inorm.weight.normal_()
        inorm.bias.normal_()
    y = inorm(x)
    for b in range(3):
        f = x.F[x.C[:, 0] == b]
        ref = F.instance_norm(f.t().unsqueeze(0), eps=1e-8)[0].t() * inorm.weight + inorm.bias
        torch.testing.assert_close(y.F[x.C[:, 0] == b], ref)
    bn = ME.MinkowskiBatchNorm(3).double()
    torch.testing.assert_close(bn(x).F, bn.bn(x.F))


def test_union_arithmetic_and_pruning_match_dense_sums():
    coords, feats = draw((6, 6, 5), seed=43)
    x = ME.SparseTensor(feats, coordinates=coords)
    c2 = coords.clone()
    c2[:, 1] += 1
    y = ME.SparseTensor(2 * feats, coordinates=c2, coordinate_manager=x.coordinate_manager)
    shape = (7, 6, 5)
    dx, dy = densify(coords, feats, shape), densify(c2, 2 * feats, shape)
    u = ME.MinkowskiUnion()(x, y)
    occ = densify(torch.cat([coords, c2]), torch.ones(2 * len(coords), 1, dtype=torch.float64), shape)
    assert len(u) == int((occ[:, 0] > 0).sum())
    torch.testing.assert_close(u.F, at(dx + dy, u.C, 1))
    torch.testing.assert_close((x + y).F, at(dx + dy, u.C, 1))
    torch.testing.assert_close((x - y).F, at(dx - dy, u.C, 1))
    torch.testing.assert_close((x * torch.tensor(3.0, dtype=torch.float64)).F, 3 * x.F)
    keep = x.F[:, 1] > 0
    p = ME.MinkowskiPruning()(x, keep)
    assert torch.equal(p.C, x.C[keep]) and torch.equal(p.F, x.F[keep])
    assert p.coordinate_map_key.get_key()[1].startswith("pruned")


def test_features_at_coordinates_interpolates_linearly():
    coords, feats = draw((6, 6, 5), density=0.5, seed=47)
    x = ME.SparseTensor(feats, coordinates=coords)
    q = fixtures.query_points(coords, 9)
    got = x.features_at_coordinates(q)
    dense = densify(coords, feats, (8, 8, 7))
    want = torch.zeros_like(got)
    for corner in itertools.product((0, 1), repeat=3):
        c = torch.floor(q[:, 1:]) + torch.tensor(corner, dtype=torch.float64)
        w = (1 - (q[:, 1:] - c).abs()).prod(1, keepdim=True)
        idx = torch.cat([q[:, :1], c], 1).long()
        want += w * dense.movedim(1, -1)[tuple(idx.t())]
    torch.testing.assert_close(got, want)
    torch.testing.assert_close(got[: min(40, len(coords))], x.F[: min(40, len(coords))])


def test_tensor_field_quantizes_like_scatter_and_slices_back():
    coords, _ = draw((6, 6, 5), seed=53)
    pts, feats = fixtures.field_points(coords, 3, 1)
    for mode, red in (("UNWEIGHTED_AVERAGE", "mean"), ("UNWEIGHTED_SUM", "sum"), ("MAX_POOL", "amax")):
        tf = ME.TensorField(feats, coordinates=pts, quantization_mode=getattr(ME.SparseTensorQuantizationMode, mode))
        s = tf.sparse()
        cells = torch.floor(pts).long()
        idx = ME.coordinate_map.find_rows(s.C, cells)
        assert bool((idx >= 0).all()) and len(s) == len(torch.unique(cells, dim=0))
        want = feats.new_zeros(len(s), 3).scatter_reduce(0, idx[:, None].expand(-1, 3), feats, red,
                                                        include_self=False)
        torch.testing.assert_close(s.F, want)
        if mode == "UNWEIGHTED_AVERAGE":  # (ME slices only fields of this mode or RANDOM_SUBSAMPLE)
            torch.testing.assert_close(s.slice(tf).F, s.F[idx])
    tf = ME.TensorField(feats, coordinates=pts, quantization_mode=ME.SparseTensorQuantizationMode.RANDOM_SUBSAMPLE)
    s = tf.sparse()
    first = torch.unique(torch.floor(pts).long(), dim=0, return_inverse=True)[1]
    kept = torch.tensor([int((first == i).nonzero()[0]) for i in range(len(s))])
    assert torch.equal(torch.sort(s.F[:, 0]).values, torch.sort(feats[kept, 0].detach()).values)  # the first of each
    pooled = ME.MinkowskiMaxPooling(kernel_size=2, stride=2, dimension=3)(s)
    cells2 = torch.floor(pts).long()
    cells2[:, 1:] = cells2[:, 1:] // 2 * 2
    torch.testing.assert_close(pooled.slice(tf).F, pooled.F[ME.coordinate_map.find_rows(pooled.C, cells2)])


def test_sparse_tensor_quantization_keeps_first_rows_in_input_order():
    coords = torch.tensor([[0, 1, 1], [0, 0, 0], [0, 1, 1], [1, 0, 0], [0, 0, 0]], dtype=torch.int32)
    feats = torch.arange(10, dtype=torch.float64).view(5, 2)
    x = ME.SparseTensor(feats, coordinates=coords)
    assert torch.equal(x.C, coords[[0, 1, 3]]) and torch.equal(x.F, feats[[0, 1, 3]])
    assert torch.equal(x.unique_index, torch.tensor([0, 1, 3])) and torch.equal(x.inverse_mapping,
                                                                               torch.tensor([0, 1, 0, 2, 1]))
    avg = ME.SparseTensor(feats, coordinates=coords, quantization_mode=ME.SparseTensorQuantizationMode.UNWEIGHTED_AVERAGE)
    torch.testing.assert_close(avg.F, torch.stack([feats[[0, 2]].mean(0), feats[[1, 4]].mean(0), feats[3]]))
    sliced = avg.slice(avg)
    assert isinstance(sliced, ME.TensorField) and torch.equal(sliced.F, avg.F[avg.inverse_mapping])
    with pytest.raises(ValueError, match="NO_QUANTIZATION"):
        ME.SparseTensor(feats, coordinates=coords, quantization_mode=ME.SparseTensorQuantizationMode.NO_QUANTIZATION)


def test_sparse_quantize_and_collation():
    g = torch.Generator().manual_seed(2)
    pts = torch.rand(50, 3, generator=g, dtype=torch.float64) * 4
    labels = torch.randint(0, 3, (50,), generator=g).int()
    q, f, lab, idx, inv = ME.utils.sparse_quantize(pts, pts, labels, quantization_size=1.0, ignore_label=-1,
                                                   return_index=True, return_inverse=True)
    cells = torch.floor(pts).int()
    assert torch.equal(q, cells[idx]) and torch.equal(q[inv], cells) and torch.equal(f, pts[idx])
    for i in range(len(q)):
        mine = labels[inv == i]
        assert int(lab[i]) == (int(mine[0]) if bool((mine == mine[0]).all()) else -1)
    assert torch.equal(torch.sort(idx).values, idx)  # first occurrences, in input order
    qn = ME.utils.sparse_quantize(pts.numpy(), quantization_size=[1.0, 2.0, 0.5])
    assert isinstance(qn, torch.Tensor) and qn.dtype == torch.int32
    bc = ME.utils.batched_coordinates([pts[:10], pts[10:25].numpy()])
    assert bc.shape == (25, 4) and torch.equal(bc[:, 0], torch.tensor([0] * 10 + [1] * 15, dtype=torch.int32))
    c, fe, la = ME.utils.sparse_collate([cells[:10], cells[10:]], [pts[:10], pts[10:]], [labels[:10], labels[10:]])
    assert c.shape == (50, 4) and fe.shape == (50, 3) and la.shape == (50,)
    c2, _, _ = ME.utils.batch_sparse_collate([(cells[:10], pts[:10], labels[:10]), (cells[10:], pts[10:], labels[10:])])
    assert torch.equal(c, c2)
    c3, _, _ = ME.utils.SparseCollation(limit_numpoints=20)([(cells[:10], pts[:10], labels[:10]),
                                                             (cells[10:], pts[10:], labels[10:])])
    assert c3.shape == (10, 4)


def test_dense_and_to_sparse_round_trip():
    coords, feats = draw((6, 6, 5), seed=59)
    x = ME.SparseTensor(feats, coordinates=coords)
    d, mn, ts = x.dense()
    want = densify(coords, feats, (int(coords[:, 1].max()) + 1, int(coords[:, 2].max()) + 1,
                                   int(coords[:, 3].max()) + 1))
    assert torch.equal(d, want) and ts.tolist() == [1, 1, 1]
    y = ME.MinkowskiConvolution(3, 2, kernel_size=2, stride=2, dimension=3).double()(x)
    dy = y.dense(min_coordinate=torch.IntTensor([0, 0, 0]))[0]
    assert torch.equal(dy, densify(y.C, y.F.detach(), dy.shape[2:], 2))
    back = ME.to_sparse(dy)
    assert len(back) == int((dy.abs().sum(1) != 0).sum())
    full = ME.MinkowskiToSparseTensor()(torch.ones(2, 3, 2, 2, 2))
    assert len(full) == 16 and torch.equal(ME.MinkowskiToDenseTensor(torch.Size([2, 3, 2, 2, 2]))(full),
                                           torch.ones(2, 3, 2, 2, 2))
    st, mc, _ = x.sparse()
    assert torch.equal(st.to_dense(), d.movedim(1, -1)[:, mc[0, 0]:, mc[0, 1]:, mc[0, 2]:])


def test_gradcheck_of_the_layers_in_float64():
    coords, feats = draw((5, 4, 4), channels=2, density=0.35, seed=61)
    cm_feats = feats.clone().requires_grad_()

    def through(*layers):
        def fn(f):
            y = ME.SparseTensor(f, coordinates=coords)
            for m in layers:
                y = m(y)
            return y.F
        return fn

    layers = [
        (ME.MinkowskiConvolution(2, 2, kernel_size=3, stride=2, bias=True, dimension=3),),
        (ME.MinkowskiConvolution(2, 2, kernel_size=2, stride=2, dimension=3),
         ME.MinkowskiConvolutionTranspose(2, 2, kernel_size=2, stride=2, dimension=3)),
        (ME.MinkowskiGenerativeConvolutionTranspose(2, 2, kernel_size=3, stride=1, dimension=3),),
        (ME.MinkowskiChannelwiseConvolution(2, kernel_size=3, dimension=3),),
        (ME.MinkowskiMaxPooling(kernel_size=3, stride=2, dimension=3),),
        (ME.MinkowskiAvgPooling(kernel_size=2, stride=2, dimension=3), ME.MinkowskiPoolingTranspose(2, 2, dimension=3)),
        (ME.MinkowskiInstanceNorm(2),),
        (ME.MinkowskiGlobalAvgPooling(),),
    ]
    for group in layers:
        group = [m.double() for m in group]
        assert torch.autograd.gradcheck(through(*group), (cm_feats,), eps=1e-6, atol=1e-6), group
    x = ME.SparseTensor(feats, coordinates=coords)
    q = fixtures.query_points(coords, 2)
    fx = feats.clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda f: ME.SparseTensor(
        f, coordinate_map_key=x.coordinate_map_key, coordinate_manager=x.coordinate_manager).features_at_coordinates(q),
        (fx,))
    c2 = coords.clone()
    c2[:, 2] += 1

    def union(a, b):
        xa = ME.SparseTensor(a, coordinates=coords)
        xb = ME.SparseTensor(b, coordinates=c2, coordinate_manager=xa.coordinate_manager)
        return ME.MinkowskiUnion()(xa, xb).F + (xa * xb).F.sum()

    assert torch.autograd.gradcheck(union, (fx, feats.clone().requires_grad_()))


def test_the_remaining_wrappers_match_torch():
    coords, feats = draw((6, 6, 5), seed=81)
    x = ME.SparseTensor(feats, coordinates=coords)
    y = ME.MinkowskiConvolution(3, 3, kernel_size=3, dimension=3).double()(x)
    assert torch.equal(ME.sum(x, y, x).F, x.F + y.F + x.F) and torch.equal(ME.mean([x, y]).F, (x.F + y.F) / 2)
    torch.testing.assert_close(ME.var(x, y).F, ((x.F - (x.F + y.F) / 2) ** 2 + (y.F - (x.F + y.F) / 2) ** 2) / 2)
    stack = ME.MinkowskiStackCat(ME.MinkowskiReLU(), ME.MinkowskiSigmoid())
    assert torch.equal(stack(x).F, torch.cat([x.F.relu(), x.F.sigmoid()], 1))
    assert torch.equal(ME.MinkowskiStackSum(ME.MinkowskiReLU(), ME.MinkowskiTanh())(x).F, x.F.relu() + x.F.tanh())
    assert torch.equal(ME.MinkowskiToFeature()(x), x.F)
    lin = ME.MinkowskiLinear(3, 2).double()
    assert torch.equal(lin(x).F, lin.linear(x.F)) and lin(x).coordinate_map_key == x.coordinate_map_key
    assert torch.equal(ME.MinkowskiDropout(0.5).eval()(x).F, x.F)
    assert torch.equal(ME.cat(x, y).F, torch.cat([x.F, y.F], 1))
    assert torch.equal(ME.MinkowskiFunctional.leaky_relu(x, 0.2).F, F.leaky_relu(x.F, 0.2))
    labels = torch.arange(len(x)) % 3
    torch.testing.assert_close(ME.MinkowskiFunctional.cross_entropy(x, labels), F.cross_entropy(x.F, labels))
    q = fixtures.query_points(coords, 5)
    out, (in_map, out_map), w = ME.MinkowskiInterpolation(True, True)(x, q)
    torch.testing.assert_close(out, x.features_at_coordinates(q))
    assert in_map.shape == out_map.shape == w.shape
    rows, cols, vals = torch.tensor([0, 0, 2]), torch.tensor([1, 2, 0]), torch.tensor([1.0, 2.0, 3.0])
    mat = torch.randn(3, 2)
    dense_s = torch.zeros(3, 3).index_put((rows, cols), vals, accumulate=True)
    torch.testing.assert_close(ME.spmm(rows, cols, vals, torch.Size([3, 3]), mat), dense_s @ mat)
    torch.testing.assert_close(ME.MinkowskiSPMMAverageFunction().apply(rows, cols, torch.Size([3, 3]), mat),
                               torch.stack([mat[[1, 2]].mean(0), torch.zeros(2), mat[0]]))
    stable = ME.MinkowskiStableInstanceNorm(3).double()
    ref = torch.cat([F.instance_norm(x.F[x.C[:, 0] == b].t()[None], eps=1e-6)[0].t() for b in range(2)])
    order = torch.cat([(x.C[:, 0] == b).nonzero().squeeze(1) for b in range(2)])
    torch.testing.assert_close(stable(x).F[order], ref)
    net = torch.nn.Sequential(ME.MinkowskiConvolution(3, 4, kernel_size=3, dimension=3), ME.MinkowskiBatchNorm(4),
                              torch.nn.Sequential(ME.MinkowskiBatchNorm(4))).double()
    net(x)  # running statistics
    net.eval()
    before, weight, running_var = net(x).F, net[1].bn.weight, net[1].bn.running_var
    synced = ME.MinkowskiSyncBatchNorm.convert_sync_batchnorm(net)
    assert isinstance(synced[1], ME.MinkowskiSyncBatchNorm) and isinstance(synced[2][0], ME.MinkowskiSyncBatchNorm)
    assert synced is net and isinstance(synced[1].bn, torch.nn.SyncBatchNorm)  # (containers converted in place)
    assert synced[1].bn.weight is weight and synced[1].bn.running_var is running_var
    torch.testing.assert_close(synced(x).F, before)  # (eval: the running statistics, as BatchNorm1d did)
    moved = x.to(torch.float32)
    assert moved.dtype == torch.float32 and moved.coordinate_map_key == x.coordinate_map_key
    cpu = x.cpu()
    assert cpu.coordinate_manager is x.coordinate_manager and torch.equal(cpu.C, x.C)
    assert x.detach() is x and not x.requires_grad


# ---------------------------------------------------------------- ME's coordinate-manager rules

def test_strided_layers_land_on_shared_maps_and_transposed_ones_return():
    coords, feats = draw((8, 8, 6), seed=71)
    x = ME.SparseTensor(feats, coordinates=coords)
    assert x.tensor_stride == [1, 1, 1] and x.coordinate_map_key == ME.CoordinateMapKey([1, 1, 1], "")
    same = ME.MinkowskiConvolution(3, 3, kernel_size=3, dimension=3).double()(x)
    assert same.coordinate_map_key == x.coordinate_map_key and torch.equal(same.C, x.C)  # stride 1: the input's map
    a = ME.MinkowskiConvolution(3, 3, kernel_size=2, stride=2, dimension=3).double()(x)
    b = ME.MinkowskiConvolution(3, 3, kernel_size=3, stride=2, dimension=3).double()(x)
    p = ME.MinkowskiMaxPooling(kernel_size=2, stride=2, dimension=3)(x)
    assert a.coordinate_map_key == b.coordinate_map_key == p.coordinate_map_key  # one map per stride
    assert a.tensor_stride == [2, 2, 2] and bool((a.C[:, 1:] % 2 == 0).all())
    a += b  # in-place arithmetic on one map
    with pytest.raises(AssertionError, match="same coordinate_map_key"):
        x += a
    up = ME.MinkowskiConvolutionTranspose(3, 3, kernel_size=2, stride=2, dimension=3).double()(a)
    assert up.coordinate_map_key == x.coordinate_map_key and torch.equal(up.C, x.C)
    cat = ME.cat(up, x)
    assert cat.F.shape == (len(x), 6) and cat.coordinate_map_key == x.coordinate_map_key
    with pytest.raises(AssertionError, match="same coordinate_map_key"):
        ME.cat(a, x)
    cm = x.coordinate_manager
    assert cm.stride(x.coordinate_map_key, 2) == a.coordinate_map_key
    km = cm.kernel_map(x.coordinate_map_key, a.coordinate_map_key, stride=2, kernel_size=2)
    assert sorted(km) == list(range(8)) and all(v.shape[0] == 2 and v.dtype == torch.int32 for v in km.values())
    assert sum(v.shape[1] for v in km.values()) == len(x)  # k2 s2: each input row once
    ins, outs = cm.stride_map(x.coordinate_map_key, a.coordinate_map_key)
    assert torch.equal(a.C[outs][:, 1:], x.C[ins][:, 1:] // 2 * 2)
    assert cm.number_of_unique_batch_indices() == 2
    assert [len(r) for r in x.decomposition_permutations] == [int((coords[:, 0] == b).sum()) for b in range(2)]
    cs, fs = x.decomposed_coordinates_and_features
    assert torch.equal(cs[1], x.C[x.C[:, 0] == 1, 1:]) and torch.equal(fs[0], x.features_at(0))
    assert torch.equal(x.coordinates_at(1), cs[1])


def test_a_second_tensor_of_one_manager_gets_a_new_string_id_and_sparse_tensors_share_managers():
    coords, feats = draw((6, 6, 5), seed=73)
    x = ME.SparseTensor(feats, coordinates=coords)
    y = ME.SparseTensor(feats, coordinates=coords, coordinate_manager=x.coordinate_manager)
    assert y.coordinate_map_key != x.coordinate_map_key and y.tensor_stride == [1, 1, 1]
    z = ME.SparseTensor(feats * 2, coordinate_map_key=x.coordinate_map_key, coordinate_manager=x.coordinate_manager)
    assert torch.equal((x + z).F, 3 * feats) and torch.equal(z.C, x.C)
    ME.set_sparse_tensor_operation_mode(ME.SparseTensorOperationMode.SHARE_COORDINATE_MANAGER)
    try:
        a = ME.SparseTensor(feats, coordinates=coords)
        b = ME.SparseTensor(feats, coordinates=coords)
        assert a.coordinate_manager is b.coordinate_manager is ME.global_coordinate_manager()
    finally:
        ME.set_sparse_tensor_operation_mode(ME.SparseTensorOperationMode.SEPARATE_COORDINATE_MANAGER)
        ME.clear_global_coordinate_manager()
    assert ME.global_coordinate_manager() is None
    c = ME.SparseTensor(feats, coordinates=coords)
    assert c.coordinate_manager is not x.coordinate_manager


def test_kernel_offsets_follow_mes_order():
    """The first axis is the fastest; odd sizes centred, even ones [0, k); a hypercross's centre
    first, then each axis' +1 .. +r, -r .. -1."""
    cube = ME.kernel_generator.region_offsets(ME.RegionType.HYPER_CUBE, [3, 2], [1, 1], [2, 1])
    assert cube.tolist() == [[-2, 0], [0, 0], [2, 0], [-2, 1], [0, 1], [2, 1]]
    crossed = ME.kernel_generator.region_offsets(ME.RegionType.HYPER_CROSS, [5, 3], [1, 1], [1, 1])
    assert crossed.tolist() == [[0, 0], [1, 0], [2, 0], [-2, 0], [-1, 0], [0, 1], [0, -1]]
    assert ME.get_kernel_volume(ME.RegionType.HYPER_CROSS, [3, 3, 3], None, None, 3) == 7


def test_empty_inputs_run_through_convs_pools_and_global_pools():
    x = ME.SparseTensor(torch.zeros(0, 3, dtype=torch.float64), coordinates=torch.zeros(0, 4, dtype=torch.int32))
    for layer in (ME.MinkowskiConvolution(3, 2, kernel_size=3, dimension=3), ME.MinkowskiConvolution(
            3, 2, kernel_size=2, stride=2, dimension=3), ME.MinkowskiMaxPooling(2, 2, dimension=3),
                  ME.MinkowskiGenerativeConvolutionTranspose(3, 2, kernel_size=2, stride=1, dimension=3)):
        y = layer.double()(x)
        assert y.F.shape[0] == 0
    assert x.dense(shape=torch.Size([2, 3, 4, 4, 4]))[0].shape == (2, 3, 4, 4, 4)
    coords, feats = draw((6, 6, 5), seed=75)
    t = ME.SparseTensor(feats, coordinates=coords)
    pruned = ME.MinkowskiPruning()(t, torch.zeros(len(t), dtype=torch.bool))
    assert len(ME.MinkowskiConvolution(3, 2, kernel_size=3, dimension=3).double()(pruned)) == 0


def test_one_voxel_per_batch_item_pools_globally():
    """(ME asserts here: its origin map needs more rows than batch items)"""
    x = ME.SparseTensor(torch.tensor([[1.0, 2.0], [3.0, 4.0]]), coordinates=torch.tensor([[0, 1, 1], [1, 2, 2]]).int())
    assert torch.equal(ME.MinkowskiGlobalAvgPooling()(x).F, x.F)


def test_bad_input_gets_one_error_naming_it():
    coords, feats = draw((6, 6, 5), seed=77)
    with pytest.raises(ValueError, match=r"number of rows in features \(3\) and coordinates"):
        ME.SparseTensor(feats[:3], coordinates=coords)
    with pytest.raises(ValueError, match="coordinates must be .* int32|Either coordinates"):
        ME.SparseTensor(feats)
    with pytest.warns(UserWarning, match="implicitly converted"):
        ME.SparseTensor(feats, coordinates=coords.double())
    x = ME.SparseTensor(feats, coordinates=coords)
    with pytest.raises(ValueError, match="the input has 3 channels, the layer expects 4"):
        ME.MinkowskiConvolution(4, 2, kernel_size=3, dimension=3).double()(x)
    with pytest.raises(ValueError, match="is 2D but the input is 3D"):
        ME.MinkowskiConvolution(3, 2, kernel_size=3, dimension=2).double()(x)
    with pytest.raises(ValueError, match="Invalid dimension"):
        ME.MinkowskiConvolution(3, 2, kernel_size=3)
    with pytest.raises(ValueError, match="kernel_size must be positive"):
        ME.MinkowskiConvolution(3, 2, dimension=3)
    with pytest.raises(ValueError, match="Invalid up stride"):
        ME.MinkowskiConvolutionTranspose(3, 2, kernel_size=2, stride=2, dimension=3).double()(x)
    with pytest.raises(ValueError, match="mask has 2 entries"):
        ME.MinkowskiPruning()(x, torch.ones(2, dtype=torch.bool))
    other = ME.SparseTensor(feats, coordinates=coords)
    with pytest.raises(AssertionError, match="same coordinate manager"):
        x + other
    with pytest.raises(ValueError, match="kernel_size must be odd for region_type HYPER_CROSS"):
        ME.KernelGenerator(2, region_type=ME.RegionType.HYPER_CROSS, dimension=3)
    with pytest.raises(ValueError, match="too large a box"):
        big = torch.tensor([[0, 0, 0, 0], [0, 2**30, 2**30, 2**30]], dtype=torch.int32)
        ME.SparseTensor(torch.zeros(2, 1), coordinates=big)


def test_what_is_left_out_is_refused_by_name():
    for make, what in [(lambda: ME.KernelGenerator(3, region_type=ME.RegionType.CUSTOM, dimension=3), "CUSTOM"),
                       (lambda: ME.KernelGenerator(3, axis_types=[0, 0, 1], dimension=3), "axis_types"),
                       (lambda: ME.utils.summary(None), "summary"), (lambda: ME.print_diagnostics(), "diagnostics")]:
        with pytest.raises(NotImplementedError, match=what):
            make()
    with pytest.raises(DeprecationWarning, match="CoordinateManager"):
        ME.CoordsManager(D=3)


INSTALL = """
import sys
{before}
import sgn.compat
try:
    sgn.compat.install()
except RuntimeError as e:
    print("REFUSED", e)
    sys.exit(0)
import MinkowskiEngine as ME
import MinkowskiEngine.MinkowskiFunctional as MEF
from MinkowskiEngine.modules.resnet_block import BasicBlock
from MinkowskiEngine.utils import sparse_quantize
import MinkowskiEngineBackend._C as MEB
import torch
try:
    MEB.ConvolutionForwardCPU
    raise SystemExit("not refused")
except NotImplementedError as e:
    assert "MinkowskiEngineBackend._C.ConvolutionForwardCPU" in str(e)
x = ME.SparseTensor(torch.ones(2, 3), coordinates=torch.tensor([[0, 0, 0], [0, 1, 1]]).int())
print("OK", ME.__version__, ME.SparseTensor.__module__, BasicBlock.__module__, MEF.relu(x).F.shape[1],
      sparse_quantize.__module__, MEB.RegionType.HYPER_CROSS)
"""


def _run(before: str) -> str:
    return run_python(textwrap.dedent(INSTALL.format(before=before)))


def test_install_makes_minkowskiengine_imports_resolve_here():
    out = _run("")
    assert out.startswith("OK 0.5.4 sgn.compat.MinkowskiEngine.sparse_tensor "
                          "sgn.compat.MinkowskiEngine.modules.resnet_block 3 "
                          "sgn.compat.MinkowskiEngine.utils.quantization RegionType.HYPER_CROSS"), out
    assert "MinkowskiEngine" not in sys.modules  # import sgn never installs


def test_install_refuses_when_the_real_minkowskiengine_is_imported():
    out = _run("import types; sys.modules['MinkowskiEngine'] = types.ModuleType('MinkowskiEngine'); "
               "sys.modules['MinkowskiEngine'].__file__ = '/site-packages/MinkowskiEngine/__init__.py'")
    assert out.startswith("REFUSED") and "the real MinkowskiEngine is already imported" in out
