"""Horizontal flip: images, projections, points and labels stay consistent."""

from __future__ import annotations

import torch

from sgn.data import build_dataset
from sgn.data.dataset import flip_sample


def test_flip_keeps_every_voxel_on_the_same_image_content(synthetic_small):
    _, cfg = synthetic_small
    plain = build_dataset(cfg, "train")
    s = plain[1]
    H, W = cfg["image_size"]
    X, Y, Z = cfg["grid_size"]
    f = flip_sample(s, (H, W), (X // 2, Y // 2, Z // 2), cfg["origin"], cfg["voxel_size"] * Y)
    assert f["meta"]["flipped"] and not s["meta"]["flipped"]
    # voxel (x, y, z) of the original is voxel (x, Yf-1-y, z) after the flip
    fov = s["fov_mask"][0].view(X // 2, Y // 2, Z // 2)
    fov_f = f["fov_mask"][0].view(X // 2, Y // 2, Z // 2)
    assert torch.equal(fov_f, fov.flip(1))
    uv = s["proj_uv"][0].view(X // 2, Y // 2, Z // 2, 2)[fov]
    uv_f = f["proj_uv"][0].view(X // 2, Y // 2, Z // 2, 2).flip(1)[fov]
    pix = s["img"][0][:, uv[:, 1], uv[:, 0]]
    pix_f = f["img"][0][:, uv_f[:, 1], uv_f[:, 0]]
    torch.testing.assert_close(pix_f, pix)
    assert torch.equal(f["target_1_1"], s["target_1_1"].flip(1))
    assert torch.equal(f["target_1_2"], s["target_1_2"].flip(1))
    # the volume y in [-25.6, 25.6] is centred on 0: points mirror to -y
    torch.testing.assert_close(f["points"][:, 1], -s["points"][:, 1])
    torch.testing.assert_close(f["points"][:, [0, 2]], s["points"][:, [0, 2]])
    # flipping twice is the identity
    ff = flip_sample(f, (H, W), (X // 2, Y // 2, Z // 2), cfg["origin"], cfg["voxel_size"] * Y)
    for key in ("img", "proj_uv", "fov_mask", "points", "target_1_1"):
        assert torch.equal(ff[key], s[key]), key


def test_flip_probability_applies_to_the_train_split_only(synthetic_small):
    _, cfg = synthetic_small
    train = build_dataset(dict(cfg, flip_prob=1.0), "train")
    assert train[0]["meta"]["flipped"]
    val = build_dataset(dict(cfg, flip_prob=1.0), "val")
    assert not val[0]["meta"]["flipped"]
    assert not build_dataset(cfg, "train")[0]["meta"]["flipped"]
