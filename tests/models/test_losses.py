"""Loss functions against hand-computed values on tiny tensors (SPEC §9)."""

from __future__ import annotations

import math

import torch

from sgn.models.losses import (geo_scal_loss, lovasz_softmax, occupancy_bce, seed_semantic_loss, sem_scal_loss,
                               sgn_losses, weighted_ce)

ln = math.log


def close(a: torch.Tensor, b: float, tol: float = 1e-5) -> None:
    assert abs(float(a.detach()) - b) < tol, (float(a.detach()), b)


def test_weighted_ce_averages_over_valid_count_not_weight_sum():
    logits = torch.zeros(3, 4)  # p = 1/3 everywhere
    target = torch.tensor([0, 2, 255, 1])
    w = torch.tensor([0.5, 1.0, 2.0])
    close(weighted_ce(logits, target, w), (0.5 + 2.0 + 1.0) * ln(3) / 3)


def test_weighted_ce_with_nonuniform_logits():
    logits = torch.tensor([[2.0, 0.0], [0.0, 1.0]])  # [K=2, N=2]
    target = torch.tensor([0, 1])
    w = torch.tensor([1.0, 3.0])
    nll0 = -ln(math.exp(2) / (math.exp(2) + 1))
    nll1 = -ln(math.e / (1 + math.e))
    close(weighted_ce(logits, target, w), (nll0 + 3 * nll1) / 2)


def test_sem_scal_skips_absent_classes_and_ignored_voxels():
    logits = torch.zeros(3, 4)  # p = 1/3
    target = torch.tensor([0, 0, 1, 255])  # class 2 absent
    l0 = -ln(2 / 3) - ln(1 / 3) - ln(2 / 3)
    l1 = -ln(1 / 3) - ln(1 / 3) - ln(2 / 3)
    close(sem_scal_loss(logits, target), (l0 + l1) / 2)


def test_sem_scal_single_class_skips_specificity():
    logits = torch.zeros(2, 3)
    target = torch.tensor([1, 1, 1])  # no negatives for class 1 -> specificity skipped
    close(sem_scal_loss(logits, target), -ln(1.0) - ln(0.5))


def test_geo_scal_hand_value():
    logits = torch.zeros(3, 4)
    target = torch.tensor([0, 0, 1, 255])
    close(geo_scal_loss(logits, target), -ln(1 / 3) - ln(2 / 3) - ln(1 / 3))


def test_geo_scal_without_occupied_voxels_skips_recall():
    logits = torch.zeros(2, 2)  # q = 1/2
    target = torch.tensor([0, 0])
    # precision = 0 / 1 -> -log clamped to 100; recall skipped; specificity = 1/2
    close(geo_scal_loss(logits, target), 100.0 - ln(0.5), 1e-3)


def test_lovasz_softmax_hand_value_with_ignore():
    probs = torch.tensor([[0.8, 0.2], [0.4, 0.6], [0.1, 0.9]])
    close(lovasz_softmax(probs, torch.tensor([0, 0, 255])), 0.4)


def lovasz_reference(probs, labels):
    """Berman et al.'s per-class loop (classes='present')."""
    valid = labels != 255
    probs, labels = probs[valid], labels[valid]
    losses = []
    for c in range(probs.shape[1]):
        fg = (labels == c).float()
        if fg.sum() == 0:
            continue
        errors = (fg - probs[:, c]).abs()
        e, perm = torch.sort(errors, descending=True)
        g = fg[perm]
        gts = g.sum()
        inter = gts - g.cumsum(0)
        union = gts + (1 - g).cumsum(0)
        jac = 1 - inter / union
        jac[1:] = jac[1:] - jac[:-1]
        losses.append(torch.dot(e, jac))
    return torch.stack(losses).mean()


def test_lovasz_softmax_matches_per_class_reference_on_random_data():
    g = torch.Generator().manual_seed(0)
    probs = torch.softmax(torch.randn(200, 6, generator=g), 1)
    labels = torch.randint(0, 5, (200,), generator=g)  # class 5 absent
    labels[torch.rand(200, generator=g) < 0.2] = 255
    torch.testing.assert_close(lovasz_softmax(probs, labels), lovasz_reference(probs, labels))


def test_seed_semantic_loss_is_lovasz_plus_ce_and_handles_empty():
    logits = torch.log(torch.tensor([[0.8, 0.2], [0.4, 0.6], [0.1, 0.9]]))
    target = torch.tensor([0, 0, 255])
    ce = -(ln(0.8) + ln(0.4)) / 2
    close(seed_semantic_loss(logits, target), 0.4 + ce)
    close(seed_semantic_loss(torch.zeros(0, 4, requires_grad=True), torch.zeros(0, dtype=torch.long)), 0.0)
    close(seed_semantic_loss(logits, torch.full((3,), 255)), 0.0)


def test_occupancy_bce_binarises_and_ignores():
    close(occupancy_bce(torch.zeros(3), torch.tensor([0, 5, 255])), ln(2))
    logits = torch.tensor([2.0, -1.0])
    y = torch.tensor([7, 0])
    close(occupancy_bce(logits, y), (-ln(1 / (1 + math.exp(-2))) - ln(1 - 1 / (1 + math.exp(1)))) / 2)


def test_batch_losses_are_per_sample_means():
    """Sample 0 has 1 valid voxel, sample 1 has 3: the batch value is the mean of the two sample values."""
    g = torch.Generator().manual_seed(1)
    K, X, Y, Z = 3, 2, 2, 2
    ssc = torch.randn(2, K, X, Y, Z, generator=g)
    y1 = torch.full((2, X, Y, Z), 255)
    y1[0, 0, 0, 0] = 1
    y1[1, 0, 0, 0], y1[1, 1, 0, 0], y1[1, 1, 1, 1] = 0, 2, 2
    y2 = torch.tensor([[[[0]]], [[[2]]]])
    occ = torch.tensor([[[[0.5]]], [[[-0.3]]]])
    seed_coords = torch.tensor([[0, 0, 0, 0], [1, 0, 0, 0]], dtype=torch.int32)
    seed_logits = torch.randn(2, K, generator=g)
    out = {"ssc_logits": ssc, "occ_logits": occ, "geo_logits": occ * 2, "seed_logits": seed_logits,
           "seed_coords": seed_coords}
    w = torch.tensor([1.0, 2.0, 3.0])
    losses = sgn_losses(out, {"target_1_1": y1, "target_1_2": y2}, w)
    per = [weighted_ce(ssc[b].reshape(K, -1), y1[b].reshape(-1), w) for b in range(2)]
    torch.testing.assert_close(losses["loss_ssc"], (per[0] + per[1]) / 2)
    pooled = weighted_ce(ssc.permute(1, 0, 2, 3, 4).reshape(K, -1), y1.reshape(-1), w)
    assert abs(float(pooled) - float(losses["loss_ssc"])) > 1e-4
    sem = [seed_semantic_loss(seed_logits[b : b + 1], y2[b].reshape(1)) for b in range(2)]
    torch.testing.assert_close(losses["loss_sem"], (sem[0] + sem[1]) / 2)
    pts = [occupancy_bce(occ[b], y2[b]) for b in range(2)]
    torch.testing.assert_close(losses["loss_pts"], (pts[0] + pts[1]) / 2)
    for k in ("loss_sem_scal", "loss_geo_scal", "loss_occ"):
        assert torch.isfinite(losses[k])


def test_losses_of_a_fully_ignored_sample_are_zero_and_finite_gradients():
    ssc = torch.randn(1, 3, 2, 2, 2, requires_grad=True)
    y = torch.full((1, 2, 2, 2), 255)
    out = {"ssc_logits": ssc, "occ_logits": torch.zeros(1, 1, 1, 1), "seed_logits": torch.zeros(0, 3),
           "seed_coords": torch.zeros(0, 4, dtype=torch.int32)}
    losses = sgn_losses(out, {"target_1_1": y, "target_1_2": torch.full((1, 1, 1, 1), 255)}, torch.ones(3))
    for v in losses.values():
        assert float(v.detach()) == 0.0
    sum(losses.values()).backward()
    assert torch.isfinite(ssc.grad).all()
