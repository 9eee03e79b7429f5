"""SGN-tiny end to end: forward/backward, batch consistency, degenerate inputs, no host round-trips."""

from __future__ import annotations

import copy

import pytest
import torch

from tests.helpers import TINY_CONFIG, make_batch, slice_batch
from sgn.models import SGN, build_model, count_parameters

LOSS_NAMES = {"loss_ssc", "loss_sem_scal", "loss_geo_scal", "loss_sem", "loss_occ", "loss_pts"}


@pytest.fixture(scope="module")
def model(tiny_cfg) -> SGN:
    torch.manual_seed(0)
    return build_model(tiny_cfg)


@pytest.fixture(scope="module")
def batch2(tiny_cfg) -> dict:
    return make_batch(tiny_cfg, B=2, seed=1)


def test_build_model_from_path_and_dict_agree(tiny_cfg):
    torch.manual_seed(0)
    a = build_model(TINY_CONFIG)
    torch.manual_seed(0)
    b = build_model(tiny_cfg)
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)


def test_build_model_rejects_unknown_keys(tiny_cfg):
    cfg = copy.deepcopy(tiny_cfg)
    cfg["model"]["embed_dim"] = 3
    with pytest.raises(ValueError, match="embed_dim"):
        build_model(cfg)
    with pytest.raises(FileNotFoundError):
        build_model("configs/does_not_exist.yaml")
    cfg = copy.deepcopy(tiny_cfg)
    cfg["model"]["backbone"]["pretrainde"] = "x.pth"
    with pytest.raises(ValueError, match="pretrainde"):
        build_model(cfg)
    with pytest.raises(ValueError, match="divisible by 4"):
        build_model(tiny_cfg, embed_dims=18)


@pytest.mark.parametrize("B", [1, 2])
def test_tiny_forward_backward_finite_losses_and_gradients(tiny_cfg, B):
    torch.manual_seed(0)
    model = build_model(tiny_cfg).train()
    batch = make_batch(tiny_cfg, B=B, seed=2)
    out = model(batch)
    X, Y, Z = tiny_cfg["data"]["grid_size"]
    K = tiny_cfg["data"]["num_classes"]
    assert out["ssc_logits"].shape == (B, K, X, Y, Z)
    assert out["occ_logits"].shape == (B, X // 2, Y // 2, Z // 2)
    assert out["geo_logits"].shape == (B, X // 2, Y // 2, Z // 2)
    assert out["guidance"].shape == (B, 8, X // 2, Y // 2, Z // 2)
    n_s = out["seed_coords"].shape[0]
    assert out["seed_logits"].shape == (n_s, K) and out["seed_coords"].shape == (n_s, 4)
    losses = model.loss(out, batch)
    assert set(losses) == LOSS_NAMES
    for name, v in losses.items():
        assert v.dim() == 0 and torch.isfinite(v), name
    sum(losses.values()).backward()
    unused = tuple(n + "." for n in model.unused_modules())
    for name, p in model.named_parameters():
        if name.startswith(unused):
            assert not p.requires_grad, name
            continue
        if not p.requires_grad:
            continue
        assert p.grad is not None and torch.count_nonzero(p.grad) > 0, f"no gradient for {name}"


def test_eval_mode_skips_geometry_head_and_keeps_backbone_bn_frozen(model, batch2):
    model.train()
    assert all(not m.training for m in model.image_encoder.backbone.modules() if isinstance(m, torch.nn.BatchNorm2d))
    assert model.svpn.seg_head.bn1[0].training
    model.eval()
    with torch.no_grad():
        out = model(batch2)
    assert "geo_logits" not in out
    losses = model.loss(out, batch2)
    assert "loss_occ" not in losses and len(losses) == 5


def test_batch_of_two_equals_each_sample_alone(model, batch2):
    model.eval()
    with torch.no_grad():
        both = model(batch2)
        lb = model.loss(both, batch2)
        singles = [model(slice_batch(batch2, b)) for b in range(2)]
        ls = [model.loss(o, slice_batch(batch2, b)) for b, o in enumerate(singles)]
    for b in range(2):
        torch.testing.assert_close(both["ssc_logits"][b], singles[b]["ssc_logits"][0], rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(both["occ_logits"][b], singles[b]["occ_logits"][0], rtol=1e-4, atol=1e-4)
        sel = both["seed_coords"][:, 0] == b
        torch.testing.assert_close(both["seed_logits"][sel], singles[b]["seed_logits"], rtol=1e-4, atol=1e-4)
        assert torch.equal(both["seed_coords"][sel][:, 1:], singles[b]["seed_coords"][:, 1:])
    for k in lb:
        torch.testing.assert_close(lb[k], (ls[0][k] + ls[1][k]) / 2, rtol=1e-4, atol=1e-5)


def test_forward_makes_no_host_round_trips(model, batch2, monkeypatch):
    """.cpu() / .numpy() / .item() are forbidden inside forward (the seed path in particular)."""
    calls = []

    def forbid(name):
        def f(self, *a, **k):
            calls.append(name)
            raise AssertionError(f"Tensor.{name}() called inside SGN.forward")
        return f

    for name in ("cpu", "numpy", "item"):
        monkeypatch.setattr(torch.Tensor, name, forbid(name))
    model.train()
    out = model(batch2)
    model.eval()
    with torch.no_grad():
        model(batch2)
    monkeypatch.undo()
    assert not calls
    assert out["seed_coords"].shape[0] > 0


def test_empty_point_cloud_gives_zero_svpn_input_deterministically(model, tiny_cfg):
    batch = make_batch(tiny_cfg, B=2, seed=3, empty_points=(0,))
    none = make_batch(tiny_cfg, B=1, seed=3, empty_points=(0,))
    model.eval()
    with torch.no_grad():
        a = model(batch)
        c1 = model(none)
        c2 = model(none)
    torch.testing.assert_close(c1["ssc_logits"], c2["ssc_logits"], rtol=0, atol=0)
    # sample 0 sees an all-zero SVPN grid: equal to a batch of one without points
    torch.testing.assert_close(a["occ_logits"][0], c1["occ_logits"][0], rtol=1e-5, atol=1e-5)
    assert all(torch.isfinite(v) for v in model.loss(a, batch).values())
    model.train()
    out = model(none)
    assert all(torch.isfinite(v) for v in model.loss(out, none).values())


def test_zero_seeds_fall_back_to_every_voxel(model, tiny_cfg):
    """No seed (threshold above every logit) falls back to all voxels of that sample."""
    batch = make_batch(tiny_cfg, B=1, seed=7)
    model.eval()
    old = model.seed_threshold
    model.seed_threshold = 1e9
    try:
        with torch.no_grad():
            out = model(batch)
        nf = 1
        for s in model.feature_grid:
            nf *= s
        assert out["seed_coords"].shape[0] == nf
        assert all(torch.isfinite(v) for v in model.loss(out, batch).values())
        model.seed_threshold = -1e9  # every voxel a seed: the same seed set
        assert model.select_seeds(out["occ_logits"]).all()
    finally:
        model.seed_threshold = old


def test_single_seed_per_sample_falls_back_to_all_voxels(model):
    occ = torch.full((2, 4, 4, 2), -1.0)
    occ[0, 1, 1, 1] = 1.0  # one seed: < 2 -> all voxels
    occ[1, 0, 0, 0] = occ[1, 2, 2, 1] = 1.0
    mask = model.select_seeds(occ)
    assert mask[0].all()
    assert mask[1].sum() == 2


def test_bad_inputs_are_rejected_with_clear_errors(model, tiny_cfg):
    batch = make_batch(tiny_cfg, B=1, seed=4)
    bad = dict(batch, points=batch["points"].clone())
    bad["points"][3, 1] = float("nan")
    with pytest.raises(ValueError, match="points.*NaN"):
        model(bad)
    bad = dict(batch, img=batch["img"].clone())
    bad["img"][0, 0, 0, 0, 0] = float("inf")
    with pytest.raises(ValueError, match="img.*NaN or inf"):
        model(bad)
    with pytest.raises(ValueError, match=r"\[B, T, 3, H, W\]"):
        model(dict(batch, img=batch["img"][0]))
    with pytest.raises(ValueError, match="at least 16x16"):
        model(dict(batch, img=batch["img"][..., :8, :8]))
    with pytest.raises(ValueError, match="outside"):
        model(dict(batch, points_batch=batch["points_batch"] + 1))
    with pytest.raises(ValueError, match="proj_uv"):
        model(dict(batch, proj_uv=batch["proj_uv"][:, :, :10]))


@pytest.mark.parametrize("hw", [(64, 192), (70, 200)])
def test_any_image_size_works(model, tiny_cfg, hw):
    cfg = copy.deepcopy(tiny_cfg)
    cfg["data"]["image_size"] = list(hw)
    batch = make_batch(cfg, B=1, seed=5)
    model.eval()
    with torch.no_grad():
        out = model(batch)
    assert torch.isfinite(out["ssc_logits"]).all()


def test_count_parameters_of_tiny_is_consistent(model):
    c = count_parameters(model)
    assert c["all"] >= c["used"] >= c["trainable"] > 0


def test_dense_sgm_baseline_runs_and_trains(tiny_cfg):
    torch.manual_seed(0)
    model = build_model(tiny_cfg, dense_sgm=True)
    batch = make_batch(tiny_cfg, B=1, seed=6)
    out = model(batch)
    losses = model.loss(out, batch)
    assert all(torch.isfinite(v) for v in losses.values())
    sum(losses.values()).backward()
    assert model.sgb.fc_out.weight.grad is not None


@pytest.mark.parametrize("dataset,table", [("semantickitti", "semantickitti"), ("semantic_kitti", "semantickitti"),
                                           ("synthetic", "semantickitti"), ("kitti360", "kitti360"),
                                           ("kitti-360", "kitti360"), ("sscbench-kitti360", "kitti360"),
                                           ("sscbench_kitti360", "kitti360"), ("nyu", "nyuv2")])
def test_class_weights_come_from_the_class_table_for_every_dataset_name(tiny_cfg, dataset, table):
    from sgn.data.classes import get_class_table

    cfg = copy.deepcopy(tiny_cfg)
    cfg["data"]["dataset"] = dataset
    want = get_class_table(table).weights
    cfg["data"]["num_classes"] = len(want)
    model = build_model(cfg)
    assert model.class_weights.tolist() == pytest.approx(list(want))


def test_released_configs_take_their_class_weights_from_the_table():
    import glob
    import os

    from tests.helpers import REPO
    from sgn.data.classes import get_class_table
    from sgn.models import load_config
    from sgn.models.sgn import default_class_weights

    for path in glob.glob(os.path.join(REPO, "configs", "*.yaml")):
        cfg = load_config(path)
        assert "class_weights" not in cfg["model"], f"{path}: the class table is the one source"
        data = cfg["data"]
        assert default_class_weights(data["dataset"], data["num_classes"]) == list(get_class_table(data["dataset"]).weights)


def test_unknown_dataset_or_class_count_warns_and_uses_uniform_weights(caplog):
    from sgn.models.sgn import default_class_weights

    with caplog.at_level("WARNING"):
        assert default_class_weights("nuscenes", 12) is None
        assert default_class_weights("semantickitti", 12) is None
    assert "no class table" in caplog.text and "has 20 classes but num_classes is 12" in caplog.text
