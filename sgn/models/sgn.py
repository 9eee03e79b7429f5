"""The SGN model (SPEC §2): assembles encoder, FLoSP, SVPN, SGM, MSSP and heads; built from a config."""

from __future__ import annotations

import contextlib
import logging
import os
from typing import Any, Mapping, Sequence

import torch
import torch.nn as nn

from sgn.configs import load_config
from sgn.configs.schema import check_section, settings
from sgn.data.classes import get_class_table
from sgn.models.heads import GeometryHead, OutputHead, SparseSemanticHead, mlp_prior
from sgn.models.image_encoder import build_image_encoder
from sgn.models.losses import sgn_losses
from sgn.models.mssp import SDB
from sgn.models.sgm import SGB, DenseSGB
from sgn.models.svpn import SVPN
from sgn.models.view_transform import FLoSP

log = logging.getLogger(__name__)

# the defaults of the model keys: the config table's (sgn.configs.schema), the one list of them
DEFAULTS = settings({}, "model")


class SGN(nn.Module):
    """Sparse Guidance Network. ``forward(batch) -> dict``, ``loss(out, batch) -> dict``.

    Outputs: ``ssc_logits [B, K, X, Y, Z]`` (1:1 grid), ``occ_logits [B, Xf, Yf, Zf]`` (SVPN),
    ``guidance [B, 8, Xf, Yf, Zf]``, ``seed_logits [N_s, K]``, ``seed_coords [N_s, 4]`` int32
    (b, x, y, z) on the feature grid, and in training ``geo_logits [B, Xf, Yf, Zf]``.

    Degenerate inputs (deterministic): a sample without points (or none inside the volume)
    gives an all-zero SVPN grid; a sample with fewer than ``min_seeds`` seeds (e.g. zero) uses
    every feature voxel as a seed, as does one whose every voxel is a seed; any image size of
    at least 16x16 works (the stride-16 map has ceil(H/16) x ceil(W/16) cells, so every in-view
    pixel has a cell: 370x1220 -> 24x77); NaN/inf in ``points`` or ``img`` raise ``ValueError``
    (``check_inputs=False`` skips that check and its one host sync).
    """

    def __init__(self, num_classes: int, grid_size: Sequence[int], voxel_size: float, origin: Sequence[float],
                 embed_dims: int = DEFAULTS["embed_dims"], backbone: Mapping[str, Any] | None = None,
                 mssp_depth: int = DEFAULTS["mssp_depth"], geo_head_depth: int = DEFAULTS["geo_head_depth"],
                 svpn: Mapping[str, Any] | None = None, sgb_scales: Sequence[int] = tuple(DEFAULTS["sgb_scales"]),
                 seed_threshold: float = DEFAULTS["seed_threshold"], min_seeds: int = DEFAULTS["min_seeds"],
                 class_weights: Sequence[float] | None = None, dense_sgm: bool = DEFAULTS["dense_sgm"],
                 check_inputs: bool = DEFAULTS["check_inputs"]):
        super().__init__()
        self.num_classes = int(num_classes)
        self.grid_size = tuple(int(g) for g in grid_size)
        if any(g % 2 for g in self.grid_size):
            raise ValueError(f"grid_size must be even (the feature grid is grid_size // 2), got {self.grid_size}")
        self.feature_grid = tuple(g // 2 for g in self.grid_size)
        self.embed_dims = C = int(embed_dims)
        self.seed_threshold = float(seed_threshold)
        self.min_seeds = int(min_seeds)
        self.check_inputs = check_inputs
        self.stage_timer = None  # optional callable name -> context manager (benchmarks)
        if C % 4:
            raise ValueError(f"embed_dims must be divisible by 4 (MSSP works at C/2, its ASPP at C/4), got {C}")
        # channels-last 2D convs: 1.5-1.7x faster encoder on CPU (oneDNN), the layout tensor cores want on GPUs
        self.image_encoder = build_image_encoder(backbone, C).to(memory_format=torch.channels_last)
        self.flosp = FLoSP(self.image_encoder.stride)
        self.bottleneck = nn.Conv3d(C, C, 3, padding=1)
        self.geometry_head = GeometryHead(C, geo_head_depth)
        cfg = {"model": {"svpn": dict(svpn or {})}}
        check_section(cfg, "model.svpn", source=None)
        sv = settings(cfg, "model.svpn")
        self.svpn = SVPN(self.grid_size, voxel_size, origin, sv["point_channels"], sv["sfe_blocks"],
                         sv["guidance_channels"], sv["scales"])
        self.dense_sgm = dense_sgm
        self.sgb = DenseSGB(C) if dense_sgm else SGB(C, self.feature_grid, sgb_scales)
        self.sem_head = SparseSemanticHead(C, self.num_classes)
        self.mlp_prior = mlp_prior(C)
        self.mssp = SDB(C + sv["guidance_channels"], C // 2, mssp_depth)
        self.ssc_head = OutputHead(C // 2, self.num_classes)
        if class_weights is None:
            class_weights = [1.0] * self.num_classes
        if len(class_weights) != self.num_classes:
            raise ValueError(f"class_weights has {len(class_weights)} entries for {self.num_classes} classes")
        self.register_buffer("class_weights", torch.tensor(class_weights, dtype=torch.float32), persistent=False)
        for name in self.unused_modules():
            self.get_submodule(name).requires_grad_(False)

    # ------------------------------------------------------------------ bookkeeping
    def unused_modules(self) -> list[str]:
        """Modules built for parity with the reference (and its parameter count) that never run."""
        names = [f"image_encoder.backbone.{n}" for n in self.image_encoder.backbone.unused_modules()]
        names += ["svpn.sgfe.scale_selection", "svpn.unet.up_1_8_to_1_1", "svpn.unet.up_1_4_to_1_1",
                  "sgb.proj_block.scale_selection", "sgb.proj_block_down.scale_selection"]
        return names

    def _validate(self, batch: Mapping[str, Any]) -> None:
        validate_batch(batch, self.image_encoder.stride)

    # ------------------------------------------------------------------ stages
    def encode_images(self, img: torch.Tensor) -> torch.Tensor:
        """img [B, T, 3, H, W] -> [B, T, C, Hf, Wf] (all frames in one encoder batch)."""
        B, T = img.shape[:2]
        f = self.image_encoder(img.flatten(0, 1).contiguous(memory_format=torch.channels_last)).contiguous()
        return f.view(B, T, *f.shape[1:])

    def select_seeds(self, occ_logits: torch.Tensor) -> torch.Tensor:
        """occ_logits [B, Xf, Yf, Zf] -> seed mask (no gradient); a sample with < min_seeds seeds uses every voxel."""
        mask = occ_logits.detach() > self.seed_threshold
        few = mask.flatten(1).sum(1) < self.min_seeds
        return mask | few.view(-1, 1, 1, 1)

    def aggregate(self, x3d: torch.Tensor, seed_coords: torch.Tensor, seed_feats: torch.Tensor,
                  guidance: torch.Tensor) -> torch.Tensor:
        """Seeds take the SGB features, the rest mlp_prior(F3D'); concat F_o -> [B, C+8, Xf, Yf, Zf]
        in channels-last 3D memory format (concatenated channels last, no transposing copy of the
        C prior channels; the MSSP's first conv is faster on it too)."""
        prior = self.mlp_prior(x3d.permute(0, 2, 3, 4, 1))  # [B, X, Y, Z, C]
        c = seed_coords.long()
        # in place: the prior is the last Linear's output, which no backward reads
        prior.index_put_((c[:, 0], c[:, 1], c[:, 2], c[:, 3]), seed_feats)
        return torch.cat([prior, guidance.permute(0, 2, 3, 4, 1)], -1).permute(0, 4, 1, 2, 3)

    def _stage(self, name: str):
        """Context of one forward stage; a no-op unless a profiler set ``self.stage_timer``."""
        return self.stage_timer(name) if self.stage_timer is not None else contextlib.nullcontext()

    def forward(self, batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        # the data checks need the data: eager only (a traced / exported graph leaves them to
        # whoever feeds it, e.g. sgn predict --model validates each batch first)
        if self.check_inputs and not torch.compiler.is_compiling():
            self._validate(batch)
        img = batch["img"]
        B = img.shape[0]
        out: dict[str, torch.Tensor] = {}
        with self._stage("encoder"):
            feats = self.encode_images(img)
        with self._stage("flosp"):
            x3d = self.flosp(feats, batch["proj_uv"], batch["fov_mask"], self.feature_grid)
            x3d = self.bottleneck(x3d)
        if self.training:
            with self._stage("geometry"):
                out["geo_logits"] = self.geometry_head(x3d)
        with self._stage("svpn"):
            occ, guidance = self.svpn(batch["points"], batch["points_batch"], B)
        out["occ_logits"], out["guidance"] = occ, guidance
        with self._stage("sgm"):
            mask = self.select_seeds(occ)
            coords = mask.nonzero().int()  # [N_s, 4] sorted by (b, x, y, z)
            if self.dense_sgm:
                seed_feats = self.sgb(x3d).permute(0, 2, 3, 4, 1)[mask]
            else:
                seed_feats = self.sgb(x3d.permute(0, 2, 3, 4, 1)[mask], coords, B)
            out["seed_logits"] = self.sem_head(seed_feats)
        out["seed_coords"] = coords
        with self._stage("aggregate"):
            agg = self.aggregate(x3d, coords, seed_feats, guidance)
        with self._stage("mssp"):
            vox = self.mssp(agg)
        with self._stage("head"):
            out["ssc_logits"] = self.ssc_head(vox)
        return out

    def loss(self, out: Mapping[str, torch.Tensor], batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """Dict of the six SPEC §9 terms (``loss_occ`` only when ``geo_logits`` is present); total = sum."""
        return sgn_losses(dict(out), dict(batch), self.class_weights)


# ---------------------------------------------------------------------- config

def validate_batch(batch: Mapping[str, Any], stride: int) -> None:
    """The model inputs' shapes and data (finite values, sample indices in range), naming the
    tensor: what the eager model checks first, and what a package's loader checks before a call
    (sgn.models.export). ``stride``: the image encoder's."""
    img = batch["img"]
    if img.dim() != 5 or img.shape[2] != 3:
        raise ValueError(f"batch['img'] must be [B, T, 3, H, W], got {tuple(img.shape)}")
    H, W = img.shape[-2:]
    if H < stride or W < stride:
        raise ValueError(f"images must be at least {stride}x{stride} pixels (encoder stride {stride}), got {H}x{W}")
    pts = batch["points"]
    if pts.dim() != 2 or pts.shape[1] < 3:
        raise ValueError(f"batch['points'] must be [P, 3], got {tuple(pts.shape)}")
    if batch["points_batch"].shape != pts.shape[:1]:
        raise ValueError(f"batch['points_batch'] must be [P] = [{pts.shape[0]}], got {tuple(batch['points_batch'].shape)}")
    # one reduction and one host sync for the whole check, not one per tensor
    pb = batch["points_batch"]
    bad = torch.stack([~torch.isfinite(pts).all(), ~torch.isfinite(img).all(),
                       ((pb < 0) | (pb >= img.shape[0])).any()]).tolist()
    if bad[0]:
        raise ValueError("batch['points'] contains NaN or inf")
    if bad[1]:
        raise ValueError("batch['img'] contains NaN or inf")
    if bad[2]:
        raise ValueError(f"batch['points_batch'] has sample indices outside [0, {img.shape[0]})")


def build_model(cfg: Mapping[str, Any] | str | os.PathLike, **overrides: Any) -> SGN:
    """Build SGN from a config: ``cfg["model"]`` for the architecture (its keys checked against
    the config table, :mod:`sgn.configs.schema`); grid, volume and class count come from
    ``cfg["data"]`` unless the model section sets them (else the dataset's defaults)."""
    cfg = load_config(cfg)
    if "model" not in cfg:
        raise ValueError("config must be a mapping with a 'model' section")
    cfg["model"] = m = dict(cfg["model"] or {})
    m.update(overrides)
    source = f"config {cfg['name']}" if cfg.get("name") else "config"
    for section in ("model", "model.backbone", "model.svpn"):
        check_section(cfg, section, source)
    data = cfg.get("data") or {}
    if "num_classes" not in m and "num_classes" not in data:
        raise ValueError("config sets no num_classes (neither model.num_classes nor data.num_classes)")
    filled = settings(cfg, "model")
    for key in ("num_classes", "grid_size", "voxel_size", "origin"):
        m[key] = filled[key]
    if m.get("class_weights") is None:
        m["class_weights"] = default_class_weights(data.get("dataset", "semantickitti"), int(m["num_classes"]))
    return SGN(**m)


def default_class_weights(dataset: str, num_classes: int) -> list[float] | None:
    """The dataset's CE weights from its class table (``synthetic`` and the other aliases
    included); None (uniform weights, with a warning) for a dataset without a table or a class
    count other than its table's."""
    try:
        table = get_class_table(dataset)
    except ValueError:
        log.warning("dataset %r has no class table: uniform class weights (set model.class_weights)", dataset)
        return None
    if len(table.weights) != num_classes:
        log.warning("dataset %r has %d classes but num_classes is %d: uniform class weights "
                    "(set model.class_weights)", dataset, len(table.weights), num_classes)
        return None
    return list(table.weights)


def count_parameters(model: nn.Module) -> dict[str, int]:
    """``all`` registered parameters, ``trainable`` (requires_grad) and ``used`` (on the training
    graph: all minus the modules of ``model.unused_modules()``, frozen ones included)."""
    params = dict(model.named_parameters())
    total = sum(p.numel() for p in params.values())
    trainable = sum(p.numel() for p in params.values() if p.requires_grad)
    unused = getattr(model, "unused_modules", lambda: [])()
    prefixes = tuple(n + "." for n in unused)
    used = sum(p.numel() for n, p in params.items() if not n.startswith(prefixes))
    return {"all": total, "trainable": trainable, "used": used}
