"""Parameter counts: the exact totals of SPEC §13.1 / §13.2 and the closed forms of §13.3."""

from __future__ import annotations

import copy

import pytest
import torch.nn as nn

from sgn.models import build_model, count_parameters, load_config
from sgn.models.heads import GeometryHead, OutputHead, SparseSemanticHead, mlp_prior
from sgn.models.mssp import ASPP, MPAC, SDB
from sgn.models.sgm import SGB
from sgn.models.svpn import SGFE, SubMBasicBlock


def n(m: nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


@pytest.fixture(scope="module")
def sgn_s():
    return build_model("configs/sgn_s_semantickitti.yaml")


@pytest.fixture(scope="module")
def sgn_l():
    return build_model("configs/sgn_l_semantickitti.yaml")


def test_sgn_s_total_used_and_inference_counts(sgn_s):
    c = count_parameters(sgn_s)
    assert c["all"] == 28_157_507
    assert c["used"] == 13_124_391
    assert c["used"] - n(sgn_s.geometry_head) == 12_624_614
    assert c["all"] - c["used"] == 15_033_116
    # trainable = used minus the frozen stem, stage 1 and every backbone BN affine parameter
    assert c["trainable"] < c["used"]


def test_sgn_s_per_module_counts(sgn_s):
    m = sgn_s
    assert n(m.image_encoder.backbone) == 23_508_032
    assert n(m.image_encoder.backbone.layer4) == 14_964_736
    assert n(m.image_encoder.neck) == 278_784
    assert n(m.bottleneck) == 442_496
    assert n(m.geometry_head) == 499_777
    assert n(m.svpn) == 350_298
    assert (n(m.svpn.voxelizer), n(m.svpn.sfe), n(m.svpn.sgfe)) == (464, 28_352, 2_353)
    assert n(m.svpn.unet) == 306_472
    assert n(m.svpn.unet.up_1_8_to_1_1) + n(m.svpn.unet.up_1_4_to_1_1) == 2_060
    assert n(m.svpn.seg_head) == 12_657
    assert n(m.sgb) == 2_174_336
    assert n(m.mlp_prior) == 16_704
    assert n(m.mssp) == 882_816
    assert (n(m.mssp.conv_in), n(m.mssp.diffusion), n(m.mssp.aspp)) == (235_072, 556_416, 91_328)
    assert (n(m.sem_head), n(m.ssc_head)) == (2_836, 1_428)


def test_sgn_l_counts(sgn_l):
    m = sgn_l
    assert count_parameters(m)["all"] == 12_499_203
    assert n(m.image_encoder.backbone) == 11_176_512
    assert n(m.image_encoder.backbone.layer4) == 8_393_728
    assert n(m.image_encoder.neck) == 53_376
    assert n(m.bottleneck) == 110_656
    assert n(m.geometry_head) == 125_729
    assert n(m.svpn) == 350_298
    assert n(m.sgb) == 544_448
    assert n(m.mlp_prior) == 4_256
    assert n(m.mssp) == 131_776
    assert (n(m.sem_head), n(m.ssc_head)) == (1_428, 724)


@pytest.mark.parametrize("name,expected", [("sgn_t_semantickitti", 28_157_507), ("sgn_s_kitti360", 28_157_313),
                                           ("sgn_t_kitti360", 28_157_313), ("sgn_l_kitti360", 12_499_105)])
def test_other_released_configs(name, expected):
    assert count_parameters(build_model(f"configs/{name}.yaml"))["all"] == expected


@pytest.mark.parametrize("overrides,expected", [
    (dict(embed_dims=64, mssp_depth=1), 24_879_875),
    (dict(embed_dims=64, mssp_depth=3), 24_973_187),
    (dict(backbone={"depth": 18}), 15_727_683),
    (dict(backbone={"depth": 50, "out_indices": [4]}), 28_288_579),
    (dict(backbone={"depth": 50, "out_indices": [1]}), 28_059_203),
])
def test_ablation_configurations_of_spec_13_2(overrides, expected):
    cfg = copy.deepcopy(load_config("configs/sgn_s_semantickitti.yaml"))
    cfg["model"].update(overrides)
    assert count_parameters(build_model(cfg))["all"] == expected


@pytest.mark.parametrize("c", [8, 16, 32, 64])
def test_closed_forms_of_spec_13_3(c):
    assert n(SubMBasicBlock(c, c)) == 55 * c * c + 6 * c
    assert n(SGFE(c, c, c)) == 9.75 * c * c + 7 * c
    assert n(SGFE(c, c, c).scale_selection) == 2 * c * c + c
    assert n(SGB(c, (16, 16, 8))) == 132.5 * c * c + 27 * c
    assert n(mlp_prior(c)) == c * c + 2.5 * c
    assert n(MPAC(c)) == 45 * c * c + 18 * c
    assert n(ASPP(c)) == 22.25 * c * c + 3 * c
    for cin, d in [(c, 1), (c + 8, 3)]:
        assert n(SDB(cin, c, d)) == 27 * cin * c + c + d * (45 * c * c + 18 * c) + 22.25 * c * c + 3 * c
    C, K = 2 * c, 20
    assert n(nn.Conv3d(C, C, 3, padding=1)) == 27 * C * C + C
    assert n(GeometryHead(C, 1)) == n(SDB(C, C // 2, 1)) + 27 * C // 2 + 1
    assert n(SparseSemanticHead(C, K)) + n(OutputHead(C // 2, K)) == (2 * C + C * K + K) + (C + C * K // 2 + K)
