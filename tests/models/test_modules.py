"""Every module's output shape for B = 1 and B = 2, and small independent oracles."""

from __future__ import annotations

import pytest
import torch
import torch.nn as nn

from sgn.models.heads import GeometryHead, OutputHead, SparseSemanticHead, mlp_prior
from sgn.models.image_encoder import FPN, ImageEncoder, ResNet, load_backbone_weights
from sgn.models.mssp import ASPP, MPAC, SDB, SparseMPAC
from sgn.models.sgm import SGB, DenseSGB
from sgn.models.svpn import SFE, SGFE, SVPN, PointVoxelizer, SegHead3D, SubMBasicBlock, UNet2D
from sgn.models.view_transform import FLoSP
from sgn.sparse import SparseTensor

BATCH = [1, 2]


def random_sites(B, shape, n_per_sample, seed=0):
    g = torch.Generator().manual_seed(seed)
    coords = []
    X, Y, Z = shape
    for b in range(B):
        flat = torch.randperm(X * Y * Z, generator=g)[:n_per_sample]
        x, y, z = flat // (Y * Z), (flat // Z) % Y, flat % Z
        coords.append(torch.stack([torch.full_like(x, b), x, y, z], 1))
    c = torch.cat(coords)
    key = ((c[:, 0] * X + c[:, 1]) * Y + c[:, 2]) * Z + c[:, 3]
    return c[torch.argsort(key)].int()


@pytest.mark.parametrize("B", BATCH)
@pytest.mark.parametrize("depth,width,chans", [(18, 8, 32), (50, 8, 128)])
def test_resnet_and_encoder_shapes(B, depth, width, chans):
    x = torch.randn(B, 3, 70, 200)
    r = ResNet(depth, width, out_indices=(1, 2, 3, 4))
    outs = r(x)
    assert [o.shape[1] for o in outs] == [chans // 4, chans // 2, chans, chans * 2]
    assert [tuple(o.shape[2:]) for o in outs] == [(18, 50), (9, 25), (5, 13), (3, 7)]
    enc = ImageEncoder(depth, width, (3,), out_channels=16)
    assert enc(x).shape == (B, 16, 5, 13) and enc.stride == 16


def test_resnet_key_names_are_torchvision():
    keys = set(ResNet(50).state_dict())
    for k in ["conv1.weight", "bn1.running_var", "layer1.0.downsample.0.weight", "layer1.0.downsample.1.bias",
              "layer3.5.conv3.weight", "layer4.2.bn3.num_batches_tracked"]:
        assert k in keys
    assert not any(k.startswith("fc.") for k in keys)
    assert "layer2.0.downsample.0.weight" in ResNet(18).state_dict()


def test_encoder_freezes_stem_stage1_and_backbone_bn():
    enc = ImageEncoder(18, 8, (3,), 16).train()
    frozen = {n for n, p in enc.named_parameters() if not p.requires_grad}
    assert "backbone.conv1.weight" in frozen and "backbone.layer1.0.conv2.weight" in frozen
    assert "backbone.layer2.0.conv1.weight" not in frozen and "neck.lateral_convs.0.weight" not in frozen
    assert all(n in frozen for n, _ in enc.named_parameters() if ".bn" in n or "downsample.1" in n)
    bns = [m for m in enc.backbone.modules() if isinstance(m, nn.BatchNorm2d)]
    assert bns and not any(m.training for m in bns)
    before = bns[-1].running_mean.clone()
    enc(torch.randn(2, 3, 64, 64))
    assert torch.equal(before, bns[-1].running_mean)


def test_pretrained_torchvision_checkpoint_loads_from_local_path(tmp_path):
    src = ResNet(18, 8)
    state = dict(src.state_dict())
    state["fc.weight"] = torch.zeros(1000, 256)
    state["fc.bias"] = torch.zeros(1000)
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    enc = ImageEncoder(18, 8, (3,), 16, pretrained=str(path))
    for k, v in src.state_dict().items():
        assert torch.equal(enc.backbone.state_dict()[k], v)
    with pytest.raises(FileNotFoundError):
        ImageEncoder(18, 8, (3,), 16, pretrained=str(tmp_path / "missing.pth"))
    with pytest.raises(ValueError, match="does not match"):
        load_backbone_weights(ResNet(50, 8), str(path))


@pytest.mark.parametrize("B", BATCH)
def test_fpn_shapes(B):
    f = FPN([32, 64], 16)
    outs = f([torch.randn(B, 32, 8, 10), torch.randn(B, 64, 4, 5)])
    assert [tuple(o.shape) for o in outs] == [(B, 16, 8, 10), (B, 16, 4, 5)]


@pytest.mark.parametrize("B", BATCH)
def test_flosp_matches_per_voxel_oracle(B):
    T, C, Hf, Wf = 3, 4, 3, 5
    grid = (3, 2, 2)
    nf = 12
    g = torch.Generator().manual_seed(0)
    feats = torch.randn(B, T, C, Hf, Wf, generator=g)
    uv = torch.stack([torch.randint(-10, 16 * Wf + 10, (B, T, nf), generator=g),
                      torch.randint(-10, 16 * Hf + 10, (B, T, nf), generator=g)], -1)
    fov = torch.rand(B, T, nf, generator=g) < 0.7
    out = FLoSP(16)(feats, uv, fov, grid)
    assert out.shape == (B, C, *grid)
    ref = torch.zeros(B, C, nf)
    for b in range(B):
        for i in range(nf):
            acc, hits = torch.zeros(C), 0
            for t in range(T):
                u, v = int(uv[b, t, i, 0]) // 16, int(uv[b, t, i, 1]) // 16
                if fov[b, t, i] and 0 <= u < Wf and 0 <= v < Hf:
                    acc += feats[b, t, :, v, u]
                    hits += 1
            ref[b, :, i] = acc / max(hits, 1)
    torch.testing.assert_close(out.reshape(B, C, nf), ref)


@pytest.mark.parametrize("B", BATCH)
def test_dense_mssp_blocks_shapes(B):
    x = torch.randn(B, 8, 6, 5, 4)
    assert MPAC(8)(x).shape == x.shape
    assert ASPP(8)(x).shape == x.shape
    assert SDB(8, 4, 2)(x).shape == (B, 4, 6, 5, 4)
    assert GeometryHead(8)(x).shape == (B, 6, 5, 4)
    assert OutputHead(8, 5)(x).shape == (B, 5, 12, 10, 8)
    assert DenseSGB(8)(x).shape == x.shape


def test_mpac_mixer_softmax_and_residual():
    """Zero convs: each stage outputs sum_i w_i * relu(bias_i) = 0, so MPAC(x) = relu(x)."""
    m = MPAC(4)
    for convs in (m.conv_1x1xk, m.conv_1xkx1, m.conv_kx1x1):
        for c in convs:
            nn.init.zeros_(c.weight)
            nn.init.zeros_(c.bias)
    x = torch.randn(2, 4, 5, 5, 5)
    torch.testing.assert_close(m(x), torch.relu(x))
    # constant bias 1 in every conv: stage outputs sum_i w_i * 1 = 1 (softmax weights sum to 1)
    for convs in (m.conv_1x1xk, m.conv_1xkx1, m.conv_kx1x1):
        for c in convs:
            nn.init.constant_(c.bias, 1.0)
    torch.testing.assert_close(m(x), torch.relu(x + 1))


@pytest.mark.parametrize("B", BATCH)
def test_sparse_mpac_equals_dense_on_a_fully_active_grid(B):
    torch.manual_seed(0)
    dense = MPAC(6)
    sparse = SparseMPAC.from_dense(dense)
    x = torch.randn(B, 6, 7, 6, 8, requires_grad=True)
    st = SparseTensor.from_dense(x, torch.ones(B, 7, 6, 8, dtype=torch.bool))
    y = sparse(st).dense()
    ref = dense(x)
    torch.testing.assert_close(y, ref, rtol=1e-4, atol=1e-5)
    g = torch.randn_like(ref)
    gx_sparse, gw_sparse = torch.autograd.grad(y, [x, sparse.conv_1xkx1[2].weight], g)
    gx_dense, gw_dense = torch.autograd.grad(ref, [x, dense.conv_1xkx1[2].weight], g)
    torch.testing.assert_close(gx_sparse, gx_dense, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(gw_sparse, gw_dense.permute(0, 2, 3, 4, 1), rtol=1e-4, atol=1e-4)


def test_sparse_mpac_equals_masked_dense_on_active_sites():
    """On a partial active set, sparse MPAC = dense MPAC whose every conv input is zeroed off the active set."""
    torch.manual_seed(1)
    dense = MPAC(4)
    sparse = SparseMPAC.from_dense(dense)
    B, shape = 2, (6, 7, 5)
    coords = random_sites(B, shape, 60)
    feats = torch.randn(coords.shape[0], 4)
    st = SparseTensor(feats, coords, shape, B)
    active = torch.zeros(B, *shape, dtype=torch.bool)
    c = coords.long()
    active[c[:, 0], c[:, 1], c[:, 2], c[:, 3]] = True
    am = active.unsqueeze(1).float()
    x = st.dense()
    w = torch.softmax(dense.conv_mx(x).view(B, 3, 3, 1, *shape), 2)
    y = x
    for grp, convs in ((2, dense.conv_1x1xk), (1, dense.conv_1xkx1), (0, dense.conv_kx1x1)):
        y = sum(w[:, grp, i] * torch.relu(conv(y * am)) for i, conv in enumerate(convs))
    ref = torch.relu(y + x)
    out = sparse(st).features
    torch.testing.assert_close(out, ref.permute(0, 2, 3, 4, 1)[active], rtol=1e-4, atol=1e-5)


def sgfe_oracle(m: SGFE, feats, coords):
    h = torch.relu(m.feature_reduce(feats))
    per = []
    for s, fc in zip(m.scales, m.fc_list):
        key = [tuple([int(c[0])] + [int(v) // s for v in c[1:]]) for c in coords]
        groups = {}
        for i, k in enumerate(key):
            groups.setdefault(k, []).append(i)
        means = torch.stack([h[groups[k]].mean(0) for k in key])
        per.append(fc(means))
    a = torch.stack(per, 1)
    z = m.fc(a.sum(1))
    alpha = torch.sigmoid(torch.stack([fc(z) for fc in m.fcs], 1))
    return m.linear_output(torch.cat([h, m.out_fc((a * alpha).sum(1))], 1))


@pytest.mark.parametrize("B", BATCH)
def test_sgfe_matches_loop_oracle(B):
    torch.manual_seed(0)
    m = SGFE(8, 3)
    coords = random_sites(B, (12, 12, 6), 40)
    feats = torch.randn(coords.shape[0], 8)
    out = m(feats, coords)
    assert out.shape == (coords.shape[0], 3)
    torch.testing.assert_close(out, sgfe_oracle(m, feats, coords), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("B", BATCH)
def test_sparse_blocks_shapes(B):
    coords = random_sites(B, (8, 8, 4), 30)
    x = SparseTensor(torch.randn(coords.shape[0], 8), coords, (8, 8, 4), B)
    y = SFE(8, 6, 2, "t")(x)
    assert y.features.shape == (coords.shape[0], 6) and torch.equal(y.coords, coords)
    assert SGB(8, (8, 8, 4))(x.features, coords, B).shape == (coords.shape[0], 8)
    assert SparseSemanticHead(8, 5)(x.features).shape == (coords.shape[0], 5)
    assert mlp_prior(8)(torch.randn(B, 3, 8)).shape == (B, 3, 8)


def test_subm_basic_block_handles_one_and_zero_sites_in_training():
    blk = SubMBasicBlock(4, 4).train()
    one = SparseTensor(torch.randn(1, 4), torch.zeros(1, 4, dtype=torch.int32), (4, 4, 4), 1)
    assert torch.isfinite(blk(one).features).all()
    none = SparseTensor(torch.zeros(0, 4), torch.zeros(0, 4, dtype=torch.int32), (4, 4, 4), 1)
    assert blk(none).features.shape == (0, 4)


def test_sgb_batch_equals_samples_alone():
    torch.manual_seed(0)
    m = SGB(8, (8, 8, 4)).eval()
    coords = random_sites(2, (8, 8, 4), 40, seed=3)
    feats = torch.randn(coords.shape[0], 8)
    both = m(feats, coords, 2)
    for b in range(2):
        sel = coords[:, 0] == b
        c = coords[sel].clone()
        c[:, 0] = 0
        torch.testing.assert_close(both[sel], m(feats[sel], c, 1), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("B", BATCH)
def test_unet_and_seg_head_shapes(B):
    u = UNet2D(16)
    assert u(torch.randn(B, 16, 32, 32)).shape == (B, 8, 16, 16)
    occ, guid = SegHead3D()(torch.randn(B, 8, 16, 16))
    assert occ.shape == (B, 16, 16, 8) and guid.shape == (B, 8, 16, 16, 8)


def test_voxelizer_features_match_oracle():
    vox = PointVoxelizer((4, 4, 2), 1.0, (0.0, -2.0, 0.0), 16)
    pts = torch.tensor([[0.5, -1.5, 0.5], [0.7, -1.1, 0.2], [3.2, 1.9, 1.5], [0.5, -1.5, 0.5],
                        [4.5, 0.0, 0.5],      # outside (x >= 4)
                        [0.00001, 0.0, 0.5],  # inside the 1e-4 margin: dropped
                        [2.5, 0.5, 1.5]])
    pb = torch.tensor([0, 0, 0, 1, 0, 0, 1])
    st = vox(pts, pb, 2)
    assert st.coords.tolist() == [[0, 0, 0, 0], [0, 3, 3, 1], [1, 0, 0, 0], [1, 2, 2, 1]]
    mlp = vox.point_mlp
    p01 = pts[:2]
    mean = p01.mean(0)
    f = mlp(torch.cat([p01, p01 - mean, p01 - torch.tensor([0.0, -2.0, 0.0])], 1)).mean(0)
    torch.testing.assert_close(st.features[0], f)
    p = pts[2:3]
    f2 = mlp(torch.cat([p, p - p, p - torch.tensor([3.0, 1.0, 1.0])], 1))[0]
    torch.testing.assert_close(st.features[1], f2)


@pytest.mark.parametrize("B", BATCH)
def test_svpn_shapes_and_empty_input(B):
    m = SVPN((32, 32, 16), 0.4, (0.0, -6.4, -2.0))
    pts = torch.rand(500, 3) * torch.tensor([12.8, 12.8, 6.4]) + torch.tensor([0.0, -6.4, -2.0])
    pb = torch.randint(0, B, (500,))
    occ, guid = m(pts, pb, B)
    assert occ.shape == (B, 16, 16, 8) and guid.shape == (B, 8, 16, 16, 8)
    m.eval()
    occ0, _ = m(torch.zeros(0, 3), torch.zeros(0, dtype=torch.long), B)
    occ1, _ = m(torch.zeros(0, 3), torch.zeros(0, dtype=torch.long), B)
    assert torch.equal(occ0, occ1)


def test_seg_head_equals_reference_zxy_convolution_order():
    """Our (x, y, z)-layout run equals the reference's nn.Conv3d stack on the (z, x, y) volume."""
    torch.manual_seed(0)
    m = SegHead3D().eval()
    for bn in list(m.bn1) + list(m.bn2) + [m.guidance_layer[1]]:
        bn.running_mean.uniform_(-0.5, 0.5)
        bn.running_var.uniform_(0.5, 2.0)
    x = torch.randn(2, 6, 10, 12)  # [B, Z, X, Y]
    v = torch.relu(m.conv0(x.unsqueeze(1)))
    y = sum(b2(c2(torch.relu(b1(c1(v))))) for c1, b1, c2, b2 in zip(m.conv1, m.bn1, m.conv2, m.bn2))
    v = torch.relu(v + y)
    ref_guid = m.guidance_layer(v).permute(0, 1, 3, 4, 2)
    ref_occ = m.conv_classes(v)[:, 0].permute(0, 2, 3, 1)
    occ, guid = m(x)
    torch.testing.assert_close(occ, ref_occ, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(guid, ref_guid, rtol=1e-4, atol=1e-5)


def test_mpac_fused_stage_equals_the_separate_convs_of_spec_8_1():
    torch.manual_seed(2)
    m = MPAC(5)
    x = torch.randn(2, 5, 6, 7, 8, requires_grad=True)
    B, n = 2, 3
    w = torch.softmax(m.conv_mx(x).view(B, 3, n, 1, 6, 7, 8), dim=2)
    y = x
    for grp, convs in ((2, m.conv_1x1xk), (1, m.conv_1xkx1), (0, m.conv_kx1x1)):
        y = sum(w[:, grp, i] * torch.relu(conv(y)) for i, conv in enumerate(convs))
    ref = torch.relu(y + x)
    out = m(x)
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-6)
    g = torch.randn_like(ref)
    params = [x, m.conv_1x1xk[0].weight, m.conv_1xkx1[1].bias, m.conv_kx1x1[2].weight, m.conv_mx.weight]
    for a, b in zip(torch.autograd.grad(out, params, g), torch.autograd.grad(ref, params, g)):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
