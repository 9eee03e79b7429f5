"""The reference-checkpoint converter on synthetic reference-layout state dicts (SPEC §13.4)."""

from __future__ import annotations

import argparse

import pytest
import torch

from tests.helpers import TINY_CONFIG
from sgn.models import build_model
from sgn.models.convert import add_arguments, convert_state_dict, infer_config, run, to_reference
from sgn.sparse import SparseTensor, SubMConv3d

# names quoted in SPEC §13.4 (a sample of each family), for SGN-S
SPEC_KEYS = [
    "img_backbone.conv1.weight", "img_backbone.bn1.running_mean", "img_backbone.layer4.2.conv3.weight",
    "img_neck.lateral_convs.0.conv.weight", "img_neck.fpn_convs.0.conv.bias",
    "pts_bbox_head.bottleneck.weight", "pts_bbox_head.occ_header.0.conv_in.weight",
    "pts_bbox_head.occ_header.1.weight",
    "pts_bbox_head.pts_header.voxelize.PPmodel.0.weight", "pts_bbox_head.pts_header.voxelize.PPmodel.1.weight",
    "pts_bbox_head.pts_header.voxelize.PPmodel.3.bias",
    "pts_bbox_head.pts_header.voxelize.soft_model.conv_block.spconv_layers.1.layers_in.0.weight",
    "pts_bbox_head.pts_header.voxelize.soft_model.conv_block.spconv_layers.0.layers_in.1.running_var",
    "pts_bbox_head.pts_header.voxelize.soft_model.conv_block.spconv_layers.0.layers.4.weight",
    "pts_bbox_head.pts_header.voxelize.soft_model.proj_block.scale_selection.0.weight",
    "pts_bbox_head.pts_header.voxelize.soft_model.proj_block.fc_list.3.0.weight",
    "pts_bbox_head.pts_header.Encoder_block1.2.weight", "pts_bbox_head.pts_header.Encoder_block4.3.weight",
    "pts_bbox_head.pts_header.conv_out_scale_1_8.weight", "pts_bbox_head.pts_header.deconv1_8.weight",
    "pts_bbox_head.pts_header.deconv_1_8__1_2.weight", "pts_bbox_head.pts_header.deconv_1_4__1_1.weight",
    "pts_bbox_head.pts_header.conv_out_scale_1_2.weight",
    "pts_bbox_head.pts_header.seg_head_1_2.conv1.2.weight", "pts_bbox_head.pts_header.seg_head_1_2.bn2.1.bias",
    "pts_bbox_head.pts_header.seg_head_1_2.guidance_layer.1.weight",
    "pts_bbox_head.pts_header.seg_head_1_2.conv_classes.weight",
    "pts_bbox_head.sgb.conv_block.spconv_layers.0.layers.0.weight",
    "pts_bbox_head.sgb.conv_block_down.spconv_layers.0.layers_in.0.weight",
    "pts_bbox_head.sgb.proj_block.linear_output.2.weight", "pts_bbox_head.sgb.proj_block_down.out_fc.weight",
    "pts_bbox_head.sgb.fc_out.weight", "pts_bbox_head.mlp_prior.3.weight",
    "pts_bbox_head.sdb.diffusion.2.conv_kx1x1.2.weight", "pts_bbox_head.sdb.diffusion.0.conv_mx.weight",
    "pts_bbox_head.sdb.aspp.aspp_4.weight", "pts_bbox_head.sdb.aspp.fusion.bias",
    "pts_bbox_head.sem_header.mlp_head.1.weight", "pts_bbox_head.ssc_header.mlp_head.0.weight",
]


@pytest.fixture(scope="module")
def sgn_s_reference():
    model = build_model("configs/sgn_s_semantickitti.yaml")
    return model, to_reference(model.state_dict())


def test_reference_names_and_shapes_follow_spec(sgn_s_reference):
    _, ref = sgn_s_reference
    missing = [k for k in SPEC_KEYS if k not in ref]
    assert not missing
    assert ref["pts_bbox_head.sgb.conv_block.spconv_layers.0.layers.0.weight"].shape == (128, 3, 3, 3, 128)
    assert ref["pts_bbox_head.pts_header.voxelize.soft_model.conv_block.spconv_layers.0.layers_in.0.weight"].shape == (16, 1, 1, 1, 16)
    assert ref["img_neck.lateral_convs.0.conv.weight"].shape == (128, 1024, 1, 1)
    assert all(k.startswith(("img_backbone.", "img_neck.", "pts_bbox_head.")) for k in ref)


def test_inferred_config_rebuilds_sgn_s(sgn_s_reference):
    model, ref = sgn_s_reference
    cfg = infer_config(ref)
    assert cfg["model"]["embed_dims"] == 128 and cfg["model"]["backbone"]["depth"] == 50
    assert cfg["model"]["mssp_depth"] == 3 and cfg["model"]["geo_head_depth"] == 1
    assert cfg["data"]["num_classes"] == 20 and cfg["data"]["grid_size"][2] == 32


def test_sgb_kernels_are_permuted_from_zyx_and_svpn_kept_xyz(tiny_cfg):
    model = build_model(tiny_cfg)
    ref = to_reference(model.state_dict())
    g = torch.Generator().manual_seed(0)
    ref = {k: torch.randn(v.shape, generator=g) if v.is_floating_point() else v for k, v in ref.items()}
    ours = convert_state_dict(ref, model)
    r = ref["pts_bbox_head.sgb.conv_block.spconv_layers.0.layers.3.weight"]
    o = ours["sgb.conv_block.blocks.0.conv2.weight"]
    for (x, y, z) in [(0, 1, 2), (2, 0, 1), (1, 2, 0)]:
        assert torch.equal(o[:, x, y, z], r[:, z, y, x])
    r = ref["pts_bbox_head.pts_header.voxelize.soft_model.conv_block.spconv_layers.1.layers.0.weight"]
    assert torch.equal(ours["svpn.sfe.blocks.1.conv1.weight"], r)


def test_one_by_one_kernels_follow_spconv_memory_view(tiny_cfg):
    """spconv computes a 1x1x1 subm conv as x @ W.reshape(-1).view(in, out); ours must match."""
    model = build_model(tiny_cfg)
    ref = to_reference(model.state_dict())
    key = "pts_bbox_head.sgb.conv_block.spconv_layers.0.layers_in.0.weight"
    c = ref[key].shape[0]
    w_ref = torch.randn(c, 1, 1, 1, c, generator=torch.Generator().manual_seed(1))
    ref[key] = w_ref
    ours = convert_state_dict(ref, model)
    conv = SubMConv3d(c, c, 1, bias=False)
    conv.weight.data.copy_(ours["sgb.conv_block.blocks.0.conv_skip.weight"])
    feats = torch.randn(5, c)
    coords = torch.tensor([[0, i, 0, 0] for i in range(5)], dtype=torch.int32)
    y = conv(SparseTensor(feats, coords, (8, 8, 8), 1)).features
    torch.testing.assert_close(y, feats @ w_ref.reshape(-1).view(c, c))


def test_cli_round_trips_every_tensor(tiny_cfg, tmp_path):
    torch.manual_seed(3)
    model = build_model(tiny_cfg)
    state = model.state_dict()
    g = torch.Generator().manual_seed(2)
    state = {k: (torch.randn(v.shape, generator=g) if v.is_floating_point() else v) for k, v in state.items()}
    src = tmp_path / "ref.pth"
    torch.save({"state_dict": to_reference(state), "meta": {}}, src)
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    dst = tmp_path / "ours.pth"
    assert run(parser.parse_args([str(src), str(dst), "--config", str(TINY_CONFIG)])) == 0
    out = torch.load(dst, weights_only=False)
    assert out["format"] == "sgn-checkpoint" and out["model"].keys() == state.keys()
    for k, v in state.items():
        assert torch.equal(out["model"][k], v), k
    fresh = build_model(TINY_CONFIG)
    fresh.load_state_dict(out["model"], strict=True)


def test_strict_loading_reports_every_missing_and_unexpected_key(tiny_cfg, tmp_path):
    model = build_model(tiny_cfg)
    ref = to_reference(model.state_dict())
    del ref["pts_bbox_head.mlp_prior.0.weight"]
    del ref["img_backbone.layer2.0.conv1.weight"]
    ref["pts_bbox_head.lss_depth.weight"] = torch.zeros(1)
    with pytest.raises(ValueError) as e:
        convert_state_dict(ref, model)
    msg = str(e.value)
    assert "1 unexpected" in msg and "pts_bbox_head.lss_depth.weight" in msg
    assert "2 missing" in msg and "mlp_prior.0.weight" in msg and "image_encoder.backbone.layer2.0.conv1.weight" in msg
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    with pytest.raises(FileNotFoundError):
        run(parser.parse_args([str(tmp_path / "nope.pth"), str(tmp_path / "o.pth")]))
