"""EfficientNet written here: published parameter counts, timm's state-dict names, TF "same"
padding, a small-width forward, timm-style checkpoints loading, and SGN-S NYU building."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from sgn.models.efficientnet import Conv2dSame, EfficientNet, efficientnet
from sgn.models.image_encoder import build_image_encoder


def _count(m: torch.nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


@pytest.mark.parametrize("variant, published, features", [("b0", 5_288_548, 1280), ("b7", 66_347_960, 2560)])
def test_parameter_count_is_the_published_one_less_the_classifier(variant, published, features):
    # torchvision / timm / Keras count 5,288,548 (B0) and 66,347,960 (B7) with the 1000-class classifier
    assert _count(efficientnet(variant)) == published - (features * 1000 + 1000)


def test_state_dict_names_and_stage_depths_follow_timm_b7():
    m = efficientnet("b7")
    assert [len(s) for s in m.blocks] == [4, 7, 7, 10, 10, 13, 4]  # ceil(3.1 * (1, 2, 2, 3, 3, 4, 1))
    keys = m.state_dict()
    for k in ("conv_stem.weight", "bn1.running_var", "blocks.0.0.conv_dw.weight", "blocks.0.0.se.conv_reduce.bias",
              "blocks.0.0.conv_pw.weight", "blocks.0.3.bn2.weight", "blocks.1.0.conv_pw.weight", "blocks.1.0.bn3.bias",
              "blocks.5.12.se.conv_expand.weight", "blocks.6.3.conv_pwl.weight", "conv_head.weight", "bn2.num_batches_tracked"):
        assert k in keys, k
    assert keys["blocks.1.0.se.conv_reduce.weight"].shape == (8, 192, 1, 1)  # SE on the block input's width / 4
    assert keys["conv_stem.weight"].shape == (64, 3, 3, 3) and keys["conv_head.weight"].shape == (2560, 640, 1, 1)
    assert m.bn1.eps == 1e-3


def test_same_padding_is_tensorflows():
    torch.manual_seed(0)
    conv = Conv2dSame(2, 3, 3, stride=2)
    for n in (7, 8):
        x = torch.randn(1, 2, n, n + 1)
        # TF: total padding (ceil(n/s) - 1) s + k - n, the odd pixel at the bottom / right
        pads = [max((-(-m // 2) - 1) * 2 + 3 - m, 0) for m in (n, n + 1)]
        ref = F.conv2d(F.pad(x, (pads[1] // 2, pads[1] - pads[1] // 2, pads[0] // 2, pads[0] - pads[0] // 2)),
                       conv.weight, None, 2)
        out = conv(x)
        assert out.shape[-2:] == (-(-n // 2), -(-(n + 1) // 2))
        torch.testing.assert_close(out, ref)
    one = Conv2dSame(1, 1, 5, stride=1)
    assert one(torch.zeros(1, 1, 9, 6)).shape[-2:] == (9, 6)


def test_small_width_forward_returns_the_requested_levels():
    m = EfficientNet(0.25, 0.25, out_indices=(2, 3, 4, 5)).eval()
    feats = m(torch.randn(2, 3, 61, 83))
    assert [tuple(f.shape) for f in feats] == [(2, c, -(-61 // s), -(-83 // s)) for c, s in
                                               zip(m.channels(), (4, 8, 16, 32))]
    assert m.unused_modules() == [] and EfficientNet(0.25, 0.25, (3,)).unused_modules()[0] == "blocks.3"
    with pytest.raises(ValueError, match="out_indices must be feature levels in 1..5"):
        EfficientNet(0.25, 0.25, (0,))


def test_timm_style_checkpoint_loads_and_mismatches_are_named(tmp_path):
    cfg = {"arch": "efficientnet", "width_mult": 0.25, "depth_mult": 0.25, "out_indices": [3]}
    src = build_image_encoder(cfg, 8).backbone
    state = {k: torch.randn_like(v) if v.is_floating_point() else v for k, v in src.state_dict().items()}
    state["classifier.weight"], state["classifier.bias"] = torch.zeros(1000, 320), torch.zeros(1000)
    torch.save(state, tmp_path / "tf_efficientnet.pth")
    enc = build_image_encoder({**cfg, "pretrained": str(tmp_path / "tf_efficientnet.pth")}, 8)
    torch.testing.assert_close(enc.backbone.blocks[2][0].conv_pwl.weight, state["blocks.2.0.conv_pwl.weight"])
    with pytest.raises(ValueError, match=r"does not match EfficientNet \(width 0.5, depth 0.25\)"):
        build_image_encoder({**cfg, "width_mult": 0.5, "pretrained": str(tmp_path / "tf_efficientnet.pth")}, 8)
    with pytest.raises(ValueError, match=r"unknown model.backbone keys \['depth'\] for arch efficientnet"):
        build_image_encoder({**cfg, "depth": 50}, 8)


def test_sgn_s_nyuv2_builds_with_its_parameter_count():
    from sgn.models import build_model
    from sgn.models.sgn import count_parameters

    model = build_model("sgn_s_nyuv2")
    counts = count_parameters(model)
    assert counts["all"] == 69_045_680
    assert model.image_encoder.stride == 8 and model.feature_grid == (30, 30, 18)
    assert model.class_weights.shape == (12,)
