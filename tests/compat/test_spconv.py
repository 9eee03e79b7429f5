"""``sgn.compat.spconv`` against spconv 2.3.8 itself (outputs recorded from the real package,
tests/compat/make_spconv_fixtures.py, where its CPU build is right: each is checked against dense
torch too), against the same networks built from ``sgn.sparse`` (forward and backward equal),
against dense twins of the networks on small grids, and spconv's semantics one by one:
SparseConvTensor's fields, dense layouts, indice_key rules, the 1x1 weight reading, checkpoints,
pooling, tables, install() and what raises NotImplementedError."""

from __future__ import annotations

import sys
import copy
import textwrap
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

import sgn.compat.spconv as spconv
import sgn.sparse as sp
from tests.compat import make_spconv_fixtures as fixtures
from tests.compat.spconv_nets import SparseUNet, VoxelBackbone8x, fill_parameters
from tests.helpers import run_python

REAL = torch.load(fixtures.OUT, weights_only=True)


def sort_rows(indices: torch.Tensor, features: torch.Tensor):
    """Rows in (b, *spatial) order: spconv's output order is its hash table's."""
    key = torch.zeros(indices.shape[0], dtype=torch.long)
    for c in range(indices.shape[1]):
        key = key * 4096 + indices[:, c].long()
    order = key.argsort()
    return indices[order], features[order]


def sparse_input(feats, indices, shape, batch):
    return spconv.SparseConvTensor(feats.clone().requires_grad_(True), indices, list(shape), batch)


# ---------------------------------------------------------------- against spconv 2.3.8's outputs

# spconv 2.3.8's CPU build computes these wrong (checked against dense conv3d below): ours must
# equal dense torch there, and differ from spconv
SPCONV_CPU_WRONG = {"conv3d_8_16_k3_s2_p1"}


def dense_reference(layer, feats, indices, shape, batch, out_indices):
    """The dense conv / conv_transpose of a layer at its output sites (1x1 layers: spconv's
    ``features @ weight.view(in, out)``)."""
    nd = len(shape)
    if layer.conv1x1:  # the sites are the input's (at stride 1)
        rows = feats @ layer.weight.detach().reshape(layer.in_channels, layer.out_channels)
        return sort_rows(indices, rows + (0 if layer.bias is None else layer.bias.detach()))[1]
    dense = feats.new_zeros((batch, feats.shape[1]) + tuple(shape))
    dense.movedim(1, -1)[tuple(indices.long().t())] = feats
    w = layer.weight.detach().movedim(-1, 1)  # [out, in, *k]
    conv = {2: (F.conv2d, F.conv_transpose2d), 3: (F.conv3d, F.conv_transpose3d)}[nd]
    if layer.subm:
        out = conv[0](dense, w, layer.bias, padding=[k // 2 * d for k, d in zip(layer.kernel_size, layer.dilation)],
                      dilation=layer.dilation)
    elif layer.transposed:
        out = conv[1](dense, w.transpose(0, 1), layer.bias, layer.stride, layer.padding, dilation=layer.dilation)
    else:
        out = conv[0](dense, w, layer.bias, layer.stride, layer.padding, dilation=layer.dilation)
    return out.detach().movedim(1, -1)[tuple(out_indices.long().t())]


@pytest.mark.parametrize("i,name", list(enumerate(name for name, *_ in fixtures.LAYERS)))
def test_layers_give_spconvs_outputs_where_spconv_is_right(i, name):
    _, make, shape, batch, cin, density = fixtures.LAYERS[i]
    real = REAL["layers"][name]
    layer = make(spconv)
    fill_parameters(layer, 100 + i)
    y = layer(sparse_input(real["features"], real["indices"], shape, batch))
    ref = real["result"]
    assert y.spatial_shape == ref["spatial_shape"] and y.indices.dtype == torch.int32
    got_i, got_f = sort_rows(y.indices, y.features.detach())
    ref_i, ref_f = sort_rows(ref["indices"], ref["features"])
    assert torch.equal(got_i, ref_i)
    dense = dense_reference(layer, real["features"], real["indices"], shape, batch, got_i)
    torch.testing.assert_close(got_f, dense, rtol=1e-5, atol=1e-5)
    spconv_error = (ref_f - dense).abs().max().item()
    if name in SPCONV_CPU_WRONG:
        assert spconv_error > 1e-2, f"spconv's CPU build got {name} right (error {spconv_error})"
        return
    assert spconv_error < 1e-5
    torch.testing.assert_close(got_f, ref_f, rtol=1e-5, atol=1e-5)
    if "dense" in ref:
        torch.testing.assert_close(y.dense().detach(), ref["dense"], rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(y.dense(channels_first=False).detach(), ref["dense_last"], rtol=1e-5, atol=1e-5)
    if "grad_in" in ref:  # spconv's CPU build has a backward for its 1x1 layers only
        x = sparse_input(real["features"], real["indices"], shape, batch)
        layer.zero_grad()
        out = layer(x)
        (out.features * ref["grad_out"]).sum().backward()
        torch.testing.assert_close(x.features.grad, ref["grad_in"], rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(layer.weight.grad, ref["grad_weight"], rtol=1e-5, atol=1e-5)


# ---------------------------------------------------------------- against sgn.sparse and dense torch

def _draw(shape, batch, channels, density, seed, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand((batch,) + tuple(shape), generator=g) < density
    coords = mask.nonzero().int()
    return torch.randn(coords.shape[0], channels, generator=g, dtype=dtype), coords, mask


@pytest.mark.parametrize("cls,shape,cin", [(VoxelBackbone8x, (41, 16, 16), 4), (SparseUNet, (12, 16, 16), 3)])
def test_compat_networks_equal_the_native_ones_forward_and_backward(cls, shape, cin):
    feats, coords, _ = _draw(shape, 2, cin, 0.06, seed=5)
    nets = {}
    outs = {}
    for name, L in (("compat", spconv), ("native", sp)):
        torch.manual_seed(0)
        net = cls(L).double()
        fill_parameters(net, 2)
        f = feats.clone().requires_grad_(True)
        x = spconv.SparseConvTensor(f, coords, list(shape), 2) if L is spconv else sp.SparseTensor(f, coords, shape, 2)
        y = net(x)
        y = y if isinstance(y, torch.Tensor) else y.features
        y.square().sum().backward()
        nets[name], outs[name] = net, (y.detach(), f.grad)
    assert torch.equal(outs["compat"][0], outs["native"][0])
    assert torch.equal(outs["compat"][1], outs["native"][1])
    for (k, p), (_, q) in zip(nets["compat"].named_parameters(), nets["native"].named_parameters()):
        assert torch.equal(p.grad, q.grad), k


class DenseTwin:
    """The dense computation of a network of SubM / strided / inverse convs, BatchNorm (eval) and
    ReLU: conv3d / conv_transpose3d on the densified volume, masked to the sparse layer's sites."""

    def __init__(self):
        self.keys = {}

    def __call__(self, module, x, mask):
        if isinstance(module, spconv.SparseSequential):
            for m in module._modules.values():
                x, mask = self(m, x, mask)
            return x, mask
        if isinstance(module, torch.nn.BatchNorm1d):
            shape = (1, -1, 1, 1, 1)
            y = (x - module.running_mean.view(shape)) / torch.sqrt(module.running_var.view(shape) + module.eps)
            return (y * module.weight.view(shape) + module.bias.view(shape)) * mask.unsqueeze(1), mask
        if isinstance(module, torch.nn.ReLU):
            return F.relu(x), mask
        w = module.weight.movedim(-1, 1)  # [out, in, *k]
        k, d = module.kernel_size, module.dilation
        if module.subm:
            y = F.conv3d(x, w, module.bias, padding=[kk // 2 * dd for kk, dd in zip(k, d)], dilation=d)
            return y * mask.unsqueeze(1), mask
        if module.inverse:
            in_mask, stride, padding = self.keys[module.indice_key]
            size = in_mask.shape[1:]
            y = F.conv_transpose3d(x, w.transpose(0, 1), module.bias, stride, padding, dilation=d,
                                   output_padding=[s - ((o - 1) * st - 2 * p + dd * (kk - 1) + 1) for s, o, st, p, dd, kk
                                                   in zip(size, x.shape[2:], stride, padding, d, k)])
            return y * in_mask.unsqueeze(1), in_mask
        y = F.conv3d(x, w, module.bias, module.stride, module.padding, module.dilation)
        ones = torch.ones((1, 1) + tuple(k), dtype=x.dtype)
        out_mask = F.conv3d(mask.unsqueeze(1).to(x.dtype), ones, None, module.stride, module.padding, d)[:, 0] > 0
        if module.indice_key:
            self.keys[module.indice_key] = (mask, module.stride, module.padding)
        return y * out_mask.unsqueeze(1), out_mask


def test_backbone_and_unet_equal_their_dense_twins_forward_and_backward():
    feats, coords, mask = _draw((41, 16, 16), 2, 4, 0.06, seed=8)
    net = VoxelBackbone8x(spconv).double().eval()
    fill_parameters(net, 3)
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 1.5)
    f = feats.clone().requires_grad_(True)
    y = net(spconv.SparseConvTensor(f, coords, [41, 16, 16], 2))
    dense = torch.zeros(2, 4, 41, 16, 16, dtype=torch.float64)
    dense.movedim(1, -1)[tuple(coords.long().t())] = feats
    dense.requires_grad_(True)
    twin, m = DenseTwin(), mask
    x = dense
    for part in (net.conv_input, net.conv1, net.conv2, net.conv3, net.conv4, net.conv_out):
        x, m = twin(part, x, m)
    ref = x.reshape(2, -1, *x.shape[3:])
    torch.testing.assert_close(y, ref, rtol=1e-10, atol=1e-10)
    g = torch.randn(y.shape, dtype=torch.float64)
    (y * g).sum().backward()
    grads = [p.grad.clone() for p in net.parameters()]
    net.zero_grad()
    (ref * g).sum().backward()
    torch.testing.assert_close(f.grad, dense.grad.movedim(1, -1)[tuple(coords.long().t())], rtol=1e-10, atol=1e-10)
    for a, b in zip(grads, [p.grad for p in net.parameters()]):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-10)

    feats, coords, mask = _draw((12, 16, 16), 2, 3, 0.1, seed=9)
    unet = SparseUNet(spconv).double().eval()
    fill_parameters(unet, 4)
    f = feats.clone().requires_grad_(True)
    out = unet(spconv.SparseConvTensor(f, coords, [12, 16, 16], 2))
    dense = torch.zeros(2, 3, 12, 16, 16, dtype=torch.float64)
    dense.movedim(1, -1)[tuple(coords.long().t())] = feats
    twin = DenseTwin()
    s1, m1 = twin(unet.stem, dense, mask)
    s2, m2 = twin(unet.enc1, *twin(unet.down1, s1, m1))
    s3, m3 = twin(unet.enc2, *twin(unet.down2, s2, m2))
    u2, _ = twin(unet.up2, s3, m3)
    u2, _ = twin(unet.dec1, u2 + s2, m2)
    u1, _ = twin(unet.up1, u2, m2)
    ref, _ = twin(unet.head, u1 + s1, m1)
    torch.testing.assert_close(out.features, ref.movedim(1, -1)[tuple(coords.long().t())], rtol=1e-10, atol=1e-10)


def test_sgns_sparse_encoders_written_in_spconv_style_give_the_models_outputs():
    """The reference's SFE blocks (layers_in / layers, a 1x1 skip conv read as spconv reads it),
    built from sgn.compat.spconv and loaded with our model's weights in the reference layout
    (sgn.models.convert), equal SVPN's SFE (x, y, z) and SGB's conv block (z, y, x indices)."""
    from sgn.models.convert import to_reference
    from sgn.models.svpn import SFE

    class RefBlock(spconv.SparseModule):
        def __init__(self, cin, cout, key):
            super().__init__()
            self.layers_in = spconv.SparseSequential(spconv.SubMConv3d(cin, cout, 1, bias=False, indice_key=key + "1"),
                                                     torch.nn.BatchNorm1d(cout))
            self.layers = spconv.SparseSequential(
                spconv.SubMConv3d(cin, cout, 3, bias=False, indice_key=key), torch.nn.BatchNorm1d(cout),
                torch.nn.LeakyReLU(0.1), spconv.SubMConv3d(cout, cout, 3, bias=False, indice_key=key),
                torch.nn.BatchNorm1d(cout))

        def forward(self, x):
            identity = self.layers_in(x)
            out = self.layers(x)
            return out.replace_feature(F.leaky_relu(out.features + identity.features, 0.1))

    class RefSFE(torch.nn.Module):
        def __init__(self, cin, cout, n, key):
            super().__init__()
            chans = [cin] + [cout] * n
            self.spconv_layers = torch.nn.ModuleList(RefBlock(chans[i], chans[i + 1], key) for i in range(n))

        def forward(self, x):
            for block in self.spconv_layers:
                x = block(x)
            return x

    grid = (10, 12, 8)
    for prefix, zyx in (("svpn.sfe.", False), ("sgb.conv_block.", True)):
        torch.manual_seed(1)
        ours = SFE(6, 16, 2, "k").double().eval()
        fill_parameters(ours, 5)
        for m in ours.modules():
            if isinstance(m, torch.nn.BatchNorm1d):
                m.running_mean.uniform_(-0.3, 0.3)
                m.running_var.uniform_(0.5, 1.5)
        ref_state = to_reference({prefix + k: v for k, v in ours.state_dict().items()})
        strip = next(iter(ref_state)).split("spconv_layers")[0]
        ref = RefSFE(6, 16, 2, "ref").double().eval()
        assert ref.load_state_dict({k[len(strip):]: v for k, v in ref_state.items()}).missing_keys == []
        feats, coords, _ = _draw(grid, 2, 6, 0.2, seed=10)
        want = ours(sp.SparseTensor(feats, coords, grid, 2)).features
        if zyx:  # the reference runs SGB on (b, z, y, x) indices
            x = spconv.SparseConvTensor(feats, coords[:, [0, 3, 2, 1]].contiguous(), list(grid[::-1]), 2)
        else:
            x = spconv.SparseConvTensor(feats, coords, list(grid), 2)
        torch.testing.assert_close(ref(x).features, want, rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------- spconv's semantics, one by one

def test_sparse_conv_tensor_fields_and_copies():
    feats, coords, _ = _draw((5, 6), 2, 3, 0.4, seed=1, dtype=torch.float32)
    x = spconv.SparseConvTensor(feats, coords, [5, 6], 2)
    assert x.spatial_shape == [5, 6] and x.batch_size == 2 and x.indices is coords and x.spatial_size == 30
    assert repr(x) == f"SparseConvTensor[shape={feats.shape}]"
    with pytest.raises(ValueError, match="replace_feature"):
        x.features = feats
    y = x.replace_feature(feats * 2)
    assert y.indice_dict is x.indice_dict and y.indices is x.indices
    assert torch.equal((x + y).features, feats * 3) and torch.equal((x + feats).features, feats * 2)
    assert x.dense().shape == (2, 3, 5, 6) and x.dense(channels_first=False).shape == (2, 5, 6, 3)
    channels_last = torch.zeros(2, 4, 5, 3)
    channels_last[0, 1, 2] = torch.tensor([1.0, 0.0, 2.0])
    channels_last[1, 3, 0, 1] = -1.0
    z = spconv.SparseConvTensor.from_dense(channels_last)
    assert z.indices.tolist() == [[0, 1, 2], [1, 3, 0]] and z.spatial_shape == [4, 5]
    assert torch.equal(z.dense(channels_first=False), channels_last)
    sel = x.select_by_index(torch.tensor([0, 2]))
    assert sel.features.shape[0] == 2 and sel.indice_dict == {}
    with pytest.raises(AssertionError, match="spatial shape must equal to ndim"):
        spconv.SparseConvTensor(feats, coords, [5, 6, 7], 2)
    with pytest.raises(ValueError, match="only support int32"):
        spconv.SparseConvTensor(feats, coords.long(), [5, 6], 2)


def test_indice_key_rules_are_spconvs():
    feats, coords, _ = _draw((9, 8, 7), 2, 3, 0.3, seed=2, dtype=torch.float32)
    x = spconv.SparseConvTensor(feats, coords, [9, 8, 7], 2)
    a = spconv.SubMConv3d(3, 4, 3, indice_key="s1")(x)
    assert list(a.indice_dict) == ["s1"] and x.indice_dict == {}  # keys flow downstream only
    b = spconv.SubMConv3d(4, 4, 3, indice_key="s1")(a)  # reuse: same map
    assert b.indice_dict["s1"] is a.indice_dict["s1"]
    with pytest.raises(ValueError, match="subm with same indice_key must have same kernel size"):
        spconv.SubMConv3d(4, 4, 5, indice_key="s1")(a)
    with pytest.raises(ValueError, match="must have same dilation"):
        spconv.SubMConv3d(4, 4, 3, dilation=2, indice_key="s1")(a)
    down = spconv.SparseConv3d(4, 5, 3, stride=2, padding=1, indice_key="d1")(b)
    with pytest.raises(AssertionError, match="only support reuse subm indices"):
        spconv.SparseConv3d(5, 5, 3, stride=2, padding=1, indice_key="d1")(down)
    with pytest.raises(AssertionError, match="only support reuse subm indices"):
        spconv.SubMConv3d(5, 5, 3, indice_key="d1")(down)
    with pytest.raises(ValueError, match="must have same spatial structure"):
        spconv.SubMConv3d(5, 4, 3, indice_key="s1")(down)
    fewer = spconv.SparseConvTensor(feats[:10], coords[:10], [9, 8, 7], 2, indice_dict=a.indice_dict)
    with pytest.raises(ValueError, match="must have same num of indices"):
        spconv.SubMConv3d(3, 4, 3, indice_key="s1")(fewer)
    with pytest.raises(AssertionError, match="only support reuse subm indices"):
        spconv.SparseConv3d(4, 5, 3, stride=2, indice_key="s1")(a)
    up = spconv.SparseInverseConv3d(5, 4, 3, indice_key="d1")(down)
    assert torch.equal(up.indices, b.indices) and up.spatial_shape == [9, 8, 7]
    with pytest.raises(ValueError, match="Inverse with same indice_key must have same kernel size"):
        spconv.SparseInverseConv3d(5, 4, 2, indice_key="d1")(down)
    with pytest.raises(AssertionError, match="inverse conv can only be used with standard conv and pool ops"):
        spconv.SparseInverseConv3d(4, 4, 3, indice_key="s1")(a)
    with pytest.raises(AssertionError, match="no conv with indice_key 'nope'"):
        spconv.SparseInverseConv3d(4, 4, 3, indice_key="nope")(a)
    pooled = spconv.SparseMaxPool3d(2, indice_key="p1")(b)
    back = spconv.SparseInverseConv3d(4, 2, 2, indice_key="p1")(pooled)
    assert torch.equal(back.indices, b.indices)
    with pytest.raises(ValueError, match="indice key p1 exists"):
        spconv.SparseMaxPool3d(2, indice_key="p1")(pooled)


def test_one_tap_layers_read_the_weight_as_spconv_2_does():
    """spconv 2.x runs a 1x1 layer as ``features @ weight.view(in, out)``: a spconv checkpoint gives
    spconv's outputs here too (and a 1x1 layer never enters indice_dict)."""
    feats, coords, _ = _draw((6, 6, 6), 2, 3, 0.3, seed=3, dtype=torch.float32)
    x = spconv.SparseConvTensor(feats, coords, [6, 6, 6], 2)
    for layer in (spconv.SubMConv3d(3, 5, 1, bias=False, indice_key="k"), spconv.SparseConv3d(3, 5, 1, bias=False)):
        y = layer(x)
        torch.testing.assert_close(y.features, feats @ layer.weight.reshape(3, 5))
        assert y.indice_dict == {} and torch.equal(y.indices, coords)


def test_spconv_checkpoints_load_unchanged():
    net = VoxelBackbone8x(spconv)
    keys = set(net.state_dict())
    assert "conv_input.0.weight" in keys and "conv2.0.0.weight" in keys
    assert net.conv2[0][0].weight.shape == (16, 3, 3, 3, 8)  # KRSC: [out, *kernel_size, in]
    rec = spconv.SparseConv3d(4, 8, 3, stride=2, record_voxel_count=True)
    assert "max_num_voxels_during_training" in rec.state_dict()
    other = VoxelBackbone8x(spconv)
    other.load_state_dict(net.state_dict())
    for a, b in zip(net.state_dict().values(), other.state_dict().values()):
        assert torch.equal(a, b)


def test_layer_signatures_and_defaults_are_spconvs():
    conv = spconv.SparseConv3d(3, 4, 3, 2, 1, 1, 1, True, "k", spconv.ConvAlgo.MaskImplicitGemm)
    assert (conv.stride, conv.padding, conv.dilation, conv.indice_key) == ([2] * 3, [1] * 3, [1] * 3, "k")
    assert spconv.SparseMaxPool3d(3).stride == [3, 3, 3]  # a pool's stride defaults to its kernel
    t = spconv.SparseConvTranspose2d(2, 2, 3, 2, 1)
    assert t.transposed and t.output_padding == [0, 0]
    inv = spconv.SparseInverseConv3d(4, 2, 3, "k", False)
    assert inv.inverse and inv.bias is None
    assert spconv.ops.get_deconv_output_size([5], [3], [2], [1], [2], [0]) == [9]  # no dilation (torch: 11)
    assert spconv.ops.get_conv_output_size([9], [3], [2], [1], [1]) == [5]


def test_what_spconv_has_and_sgn_does_not_raises_not_implemented():
    for make, what in [(lambda: spconv.SparseConv4d(2, 2, 3), "4D"),
                       (lambda: spconv.SparseConvTensor(torch.zeros(1, 2, dtype=torch.int8),
                                                        torch.zeros(1, 4, dtype=torch.int32), [2, 2, 2], 1), "int8"),
                       (lambda: spconv.SparseConvTensor(torch.zeros(1, 2), torch.zeros(1, 5, dtype=torch.int32),
                                                        [2, 2, 2, 2], 1), "4D"),
                       (lambda: spconv.functional.indice_conv(), "indice_conv")]:
        with pytest.raises(NotImplementedError, match=what):
            make()
    with pytest.raises(AssertionError, match="don't support groups for now") as err:  # spconv's assert
        spconv.SubMConv3d(4, 4, 3, groups=2)
    assert "(spconv does)" not in str(err.value)
    data = spconv.SubMConv3d(2, 2, 3, indice_key="s")(
        spconv.SparseConvTensor(torch.randn(3, 2), torch.tensor([[0, 0, 0, 0], [0, 1, 0, 0], [0, 3, 3, 3]]).int(),
                                [4, 4, 4], 1)).indice_dict["s"]
    with pytest.raises(NotImplementedError, match="indice_pairs"):
        data.indice_pairs


def test_pools_sequential_and_tables():
    feats, coords, _ = _draw((8, 8, 8), 2, 3, 0.2, seed=4, dtype=torch.float32)
    x = spconv.SparseConvTensor(feats, coords, [8, 8, 8], 2)
    native = sp.SparseTensor(feats, coords, (8, 8, 8), 2)
    assert torch.equal(spconv.SparseMaxPool3d(2)(x).features, sp.SparseMaxPool3d(2)(native).features)
    assert torch.equal(spconv.SparseAvgPool3d(3, 2, 1)(x).features, sp.SparseAvgPool3d(3, 2, 1)(native).features)
    assert spconv.SparseGlobalMaxPool()(x).shape == (2, 3) and spconv.SparseGlobalAvgPool()(x).shape == (2, 3)
    seq = spconv.SparseSequential(spconv.SubMConv3d(3, 4, 3), torch.nn.BatchNorm1d(4), spconv.SparseReLU(),
                                  spconv.ToDense())
    assert seq(x).shape == (2, 4, 8, 8, 8)
    empty = spconv.SparseConvTensor(torch.zeros(0, 3), torch.zeros(0, 4, dtype=torch.int32), [8, 8, 8], 2)
    skip = spconv.SparseSequential(torch.nn.BatchNorm1d(3))  # spconv skips feature modules on no sites
    assert skip(empty).features.shape == (0, 3)
    a = spconv.SubMConv3d(3, 4, 3)(x)
    assert spconv.JoinTable()([a, a]).features.shape[1] == 8
    torch.testing.assert_close(spconv.AddTable()([a, a]).features, 2 * a.features)
    outs = spconv.ConcatTable().add(spconv.Identity()).add(spconv.SubMConv3d(3, 2, 3))(x)
    assert len(outs) == 2
    b = spconv.SparseConv3d(3, 4, 3, padding=1)(x)
    s = spconv.functional.sparse_add(a, b)
    assert torch.equal(s.indices, b.indices.flip(0).flip(0))  # b covers a: the union is b's sites
    torch.testing.assert_close(s.dense(), a.dense() + b.dense())
    m = spconv.AddTableMisaligned()([a, b])
    torch.testing.assert_close(m.features, s.features)


INSTALL = """
import sys
{before}
import sgn.compat
try:
    sgn.compat.install()
except RuntimeError as e:
    print("REFUSED", e)
    sys.exit(0)
import spconv
import spconv.pytorch as sps
from spconv.core import ConvAlgo
from spconv.constants import ALL_WEIGHT_IS_KRSC, FILTER_HWIO
from spconv.pytorch import functional as Fsp
from spconv.pytorch.conv import SubMConv3d
import torch_scatter
from torch_scatter import scatter_max
print("OK", spconv.__version__, sps.SparseConvTensor.__module__, ConvAlgo.Native.name, ALL_WEIGHT_IS_KRSC,
      FILTER_HWIO, SubMConv3d.__module__, torch_scatter.scatter_max is scatter_max, Fsp.sparse_add.__name__)
"""


def _run(before: str) -> str:
    return run_python(textwrap.dedent(INSTALL.format(before=before)))


def test_install_makes_spconv_and_torch_scatter_imports_resolve_here():
    out = _run("")
    assert out.startswith("OK 2.3.8 sgn.compat.spconv.pytorch.core Native True False sgn.compat.spconv.pytorch.conv"
                          " True sparse_add"), out
    assert "spconv" not in sys.modules and "torch_scatter" not in sys.modules  # import sgn never installs


def test_install_refuses_when_the_real_package_is_already_imported():
    out = _run("import types; sys.modules['spconv'] = types.ModuleType('spconv'); "
               "sys.modules['spconv'].__file__ = '/site-packages/spconv/__init__.py'")
    assert out.startswith("REFUSED") and "the real spconv is already imported" in out and "site-packages" in out
    out = _run("import types; sys.modules['torch_scatter'] = types.ModuleType('torch_scatter')")
    assert out.startswith("REFUSED") and "torch_scatter" in out


def test_fixture_script_matches_the_recorded_file():
    """The recorded outputs come from the script in this repository, for these layers."""
    assert REAL["version"] == "2.3.8"
    assert list(REAL["layers"]) == [name for name, *_ in fixtures.LAYERS]


def test_indice_keys_flow_along_the_lineage_as_in_spconv():
    """Each layer's output carries the keys spconv 2.3.8 gives it (recorded layer by layer in six
    networks and a set of single layers; where spconv's CPU build stops, up to there)."""
    import json

    from tests.compat.spconv_key_cases import NETWORKS, layer_keys, network_keys

    recorded = json.loads((Path(__file__).resolve().parent / "data" / "spconv_2.3.8_indice_keys.json").read_text())
    assert layer_keys(spconv) == recorded["layers"]
    for name in NETWORKS:
        theirs = recorded["networks"][name]
        ours = network_keys(spconv, name)
        if theirs and theirs[-1][0] == "ERROR":  # spconv's CPU build stopped there (no bias on its CPU)
            theirs = theirs[:-1]
            ours = ours[: len(theirs)]
        assert ours == theirs, name


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16], ids=str)
def test_half_precision_on_the_cpu_runs_under_autocast_and_cast_networks(dtype):
    """spconv users call autocast: under CPU autocast the convs run in its dtype; a network cast to
    float16 / bfloat16 runs in that dtype (float16 computed in float32, rounded once); features and
    weights of different dtypes outside autocast are refused, naming both and the cast to make."""
    from tests.compat.spconv_nets import VoxelBackbone8x, fill_parameters

    net = VoxelBackbone8x(spconv, 4, 8).eval()
    fill_parameters(net, 0)
    g = torch.Generator().manual_seed(0)
    flat = torch.randperm(2 * 41 * 24 * 24, generator=g)[:900]
    coords = torch.stack([flat // (41 * 576), flat // 576 % 41, flat // 24 % 24, flat % 24], 1).int()
    feats = torch.randn(900, 4, generator=g)
    with torch.no_grad():
        ref = net(spconv.SparseConvTensor(feats, coords, [41, 24, 24], 2))
        with torch.autocast("cpu", dtype=dtype):
            amp = net(spconv.SparseConvTensor(feats, coords, [41, 24, 24], 2))
        cast = copy.deepcopy(net).to(dtype)(spconv.SparseConvTensor(feats.to(dtype), coords, [41, 24, 24], 2))
    tol = 0.05 * ref.abs().max().item()
    for got in (amp, cast):
        assert got.dtype == dtype
        assert (got.float() - ref).abs().max().item() < tol
    with pytest.raises(ValueError, match=f"features are {dtype} but the weight is torch.float32: cast the features"):
        net(spconv.SparseConvTensor(feats.to(dtype), coords, [41, 24, 24], 2))


def test_float16_cpu_ops_are_float32_rounded_once():
    nbr = sp.ops.subm_map(torch.tensor([[0, 0, 0, 0], [0, 0, 0, 1], [0, 1, 1, 1]], dtype=torch.int32), [2, 2, 2], 1,
                          [3, 3, 3], [1, 1, 1])
    x, w = torch.randn(3, 5), torch.randn(27, 5, 6)
    got = sp.ops.conv_forward(x.half(), w.half(), None, nbr, 13)
    want = sp.ops.conv_forward(x.half().float(), w.half().float(), None, nbr, 13).half()
    assert got.dtype == torch.float16 and torch.equal(got, want)


def test_sequential_runs_batchnorm_relu_as_one_op_with_torchs_values(monkeypatch):
    """A BatchNorm1d (and the ReLU after it) in a SparseSequential runs sgn's fused op
    (sgn.sparse.batch_norm); outputs, gradients, running buffers and num_batches_tracked are what
    torch's modules give (they run where the fused op is off). A ReLU with a hook runs itself; a
    BatchNorm with no ReLU after it runs fused alone."""
    from torch import nn

    from sgn.sparse import batch_norm

    calls = []
    fused = batch_norm.batch_norm_module
    monkeypatch.setattr(batch_norm, "batch_norm_module", lambda bn, x, relu: calls.append(relu) or fused(bn, x, relu))
    g = torch.Generator().manual_seed(0)
    coords = torch.unique(torch.randint(0, 6, (200, 3), generator=g), dim=0)
    coords = torch.cat([torch.zeros(coords.shape[0], 1, dtype=torch.long), coords], 1).int()
    feats = torch.randn(coords.shape[0], 3, generator=g, dtype=torch.float64)

    def net():
        torch.manual_seed(1)
        hooked = nn.ReLU()
        hooked.register_forward_hook(lambda m, i, o: None)
        return spconv.SparseSequential(
            spconv.SubMConv3d(3, 8, 3, indice_key="s"), nn.BatchNorm1d(8, momentum=None), nn.ReLU(),
            spconv.SubMConv3d(8, 8, 3, indice_key="s"), nn.BatchNorm1d(8), hooked,
            spconv.SubMConv3d(8, 4, 3, indice_key="s"), nn.BatchNorm1d(4), nn.Sigmoid()).double()

    results = []
    for on in (True, False):
        batch_norm.set_enabled(on)
        try:
            m = net()
            for mode in ("train", "train", "eval"):
                m.train(mode == "train")
                x = sparse_input(feats, coords, [6, 6, 6], 1)
                out = m(x)
                out.features.backward(torch.ones_like(out.features))
            results.append((out.features.detach(), x.features.grad, [p.grad for p in m.parameters()],
                            [b.clone() for b in m.buffers()]))
        finally:
            batch_norm.set_enabled(True)
    # BN + ReLU, BN (hooked ReLU), BN (Sigmoid after it), in the two training steps (eval: torch's)
    assert calls == [True, False, False] * 2
    (y, gx, gp, bufs), (ty, tgx, tgp, tbufs) = results
    torch.testing.assert_close(y, ty, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(gx, tgx, rtol=1e-10, atol=1e-12)
    for a, b in zip(gp + bufs, tgp + tbufs):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
