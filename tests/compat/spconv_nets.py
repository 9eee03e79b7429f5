"""Sparse networks written the way spconv users write them, built from a namespace of layers: the
real spconv (``spconv.pytorch``, for the fixtures), ``sgn.compat.spconv`` or ``sgn.sparse`` (the
same keyword arguments work on all three). Written here, after the SECOND / OpenPCDet middle
encoder (``VoxelBackBone8x``) and a sparse U-Net; not copied from either."""

from __future__ import annotations

from torch import nn


def block(L, cin, cout, kernel, indice_key, stride=1, padding=0, kind="subm"):
    """conv + BatchNorm1d + ReLU, spconv style."""
    if kind == "subm":
        conv = L.SubMConv3d(cin, cout, kernel, bias=False, indice_key=indice_key)
    elif kind == "spconv":
        conv = L.SparseConv3d(cin, cout, kernel, stride=stride, padding=padding, bias=False, indice_key=indice_key)
    else:
        conv = L.SparseInverseConv3d(cin, cout, kernel, indice_key=indice_key, bias=False)
    return L.SparseSequential(conv, nn.BatchNorm1d(cout, eps=1e-3, momentum=0.01), nn.ReLU())


class VoxelBackbone8x(nn.Module):
    """SubM + strided convs with indice keys and BN/ReLU, x8 down in y/x, ending in a dense
    ``[B, C * D, H, W]`` BEV map: the 3D detectors' sparse middle encoder, small."""

    def __init__(self, L, in_channels: int = 4, width: int = 8):
        super().__init__()
        w = width
        self.conv_input = L.SparseSequential(L.SubMConv3d(in_channels, w, 3, bias=False, indice_key="subm1"),
                                             nn.BatchNorm1d(w, eps=1e-3, momentum=0.01), nn.ReLU())
        self.conv1 = L.SparseSequential(block(L, w, w, 3, "subm1"))
        self.conv2 = L.SparseSequential(block(L, w, 2 * w, 3, "spconv2", 2, 1, "spconv"),
                                        block(L, 2 * w, 2 * w, 3, "subm2"), block(L, 2 * w, 2 * w, 3, "subm2"))
        self.conv3 = L.SparseSequential(block(L, 2 * w, 4 * w, 3, "spconv3", 2, 1, "spconv"),
                                        block(L, 4 * w, 4 * w, 3, "subm3"))
        self.conv4 = L.SparseSequential(block(L, 4 * w, 4 * w, 3, "spconv4", 2, (0, 1, 1), "spconv"),
                                        block(L, 4 * w, 4 * w, 3, "subm4"))
        self.conv_out = L.SparseSequential(
            L.SparseConv3d(4 * w, 8 * w, (3, 1, 1), stride=(2, 1, 1), padding=0, bias=False,
                           indice_key="spconv_down2"),
            nn.BatchNorm1d(8 * w, eps=1e-3, momentum=0.01), nn.ReLU())

    def forward(self, x):
        x = self.conv4(self.conv3(self.conv2(self.conv1(self.conv_input(x)))))
        out = self.conv_out(x).dense()
        n, c, d, h, w = out.shape
        return out.view(n, c * d, h, w)


class SparseUNet(nn.Module):
    """Encoder (SubM, strided) and decoder (SparseInverseConv3d by indice key, skip additions):
    the output is on the input's sites."""

    def __init__(self, L, in_channels: int = 3, width: int = 8, classes: int = 5):
        super().__init__()
        w = width
        self.stem = block(L, in_channels, w, 3, "s1")
        self.down1 = block(L, w, 2 * w, 3, "d1", 2, 1, "spconv")
        self.enc1 = block(L, 2 * w, 2 * w, 3, "s2")
        self.down2 = block(L, 2 * w, 4 * w, 2, "d2", 2, 0, "spconv")
        self.enc2 = block(L, 4 * w, 4 * w, 3, "s3")
        self.up2 = block(L, 4 * w, 2 * w, 2, "d2", kind="inverse")
        self.dec1 = block(L, 2 * w, 2 * w, 3, "s2")
        self.up1 = block(L, 2 * w, w, 3, "d1", kind="inverse")
        self.head = L.SubMConv3d(w, classes, 3, bias=True, indice_key="s1")

    def forward(self, x):
        s1 = self.stem(x)
        s2 = self.enc1(self.down1(s1))
        s3 = self.enc2(self.down2(s2))
        u2 = self.up2(s3)
        u2 = self.dec1(u2.replace_feature(u2.features + s2.features))
        u1 = self.up1(u2)
        return self.head(u1.replace_feature(u1.features + s1.features))


def norm(c: int) -> nn.BatchNorm1d:
    """The detectors' BatchNorm1d (eps 1e-3, momentum 0.01)."""
    return nn.BatchNorm1d(c, eps=1e-3, momentum=0.01)


def SparseBasicBlock(L, planes: int, indice_key: str):
    """The residual block of the detectors' encoders, in their code shape: a ``SparseModule`` of
    two SubM convs that share an indice key, BatchNorm1d / ReLU called on ``.features`` and put back
    with ``replace_feature``, the input added before the last ReLU."""
    return _basic_block_class(L)(L, planes, indice_key)


_BLOCK_CLASSES: dict = {}


def _basic_block_class(L) -> type:
    if L not in _BLOCK_CLASSES:
        class _SparseBasicBlock(L.SparseModule):
            def __init__(self, L, planes: int, indice_key: str):
                super().__init__()
                self.conv1 = L.SubMConv3d(planes, planes, 3, padding=1, bias=False, indice_key=indice_key)
                self.bn1 = norm(planes)
                self.relu = nn.ReLU()
                self.conv2 = L.SubMConv3d(planes, planes, 3, padding=1, bias=False, indice_key=indice_key)
                self.bn2 = norm(planes)

            def forward(self, x):
                identity = x
                out = self.conv1(x)
                out = out.replace_feature(self.relu(self.bn1(out.features)))
                out = self.conv2(out)
                out = out.replace_feature(self.bn2(out.features))
                return out.replace_feature(self.relu(out.features + identity.features))

        _BLOCK_CLASSES[L] = _SparseBasicBlock
    return _BLOCK_CLASSES[L]


def stage(L, cin: int, cout: int, key: str, padding=1, blocks: int = 2, residual: bool = False):
    """A stride-2 SparseConv3d (BN, ReLU) then ``blocks`` SubM blocks (plain or residual)."""
    layers = [block(L, cin, cout, 3, f"spconv{key}", 2, padding, "spconv")]
    for _ in range(blocks):
        layers.append(SparseBasicBlock(L, cout, f"res{key}") if residual else block(L, cout, cout, 3, f"subm{key}"))
    return L.SparseSequential(*layers)


class VoxelResBackbone8x(nn.Module):
    """CenterPoint's voxel encoder (the residual SECOND backbone): residual blocks at four
    resolutions, x8 down in y/x, a dense ``[B, C * D, H, W]`` BEV map out. ``width`` 16 gives the
    published channel plan (16, 32, 64, 128; 128 out)."""

    def __init__(self, L, in_channels: int = 4, width: int = 16):
        super().__init__()
        w = width
        self.conv_input = L.SparseSequential(L.SubMConv3d(in_channels, w, 3, padding=1, bias=False,
                                                          indice_key="subm1"), norm(w), nn.ReLU())
        self.conv1 = L.SparseSequential(SparseBasicBlock(L, w, "res1"), SparseBasicBlock(L, w, "res1"))
        self.conv2 = stage(L, w, 2 * w, "2", residual=True)
        self.conv3 = stage(L, 2 * w, 4 * w, "3", residual=True)
        self.conv4 = stage(L, 4 * w, 8 * w, "4", padding=(0, 1, 1), residual=True)
        self.conv_out = L.SparseSequential(
            L.SparseConv3d(8 * w, 8 * w, (3, 1, 1), stride=(2, 1, 1), padding=0, bias=False,
                           indice_key="spconv_down2"), norm(8 * w), nn.ReLU())

    def forward(self, x):
        x = self.conv4(self.conv3(self.conv2(self.conv1(self.conv_input(x)))))
        out = self.conv_out(x).dense()
        n, c, d, h, w = out.shape
        return out.view(n, c * d, h, w)


class VoxelNeXtBackbone(nn.Module):
    """A fully sparse VoxelNeXt-style encoder: residual stages down to x32, the last two stages'
    sites brought back to x8 by scaling their indices, merged into one 2D BEV map by summing over
    z (the 2D tail), then a 2D SparseConv2d and SubMConv2d; returns the sparse 2D tensor's
    features and indices."""

    def __init__(self, L, in_channels: int = 4, width: int = 16):
        super().__init__()
        w = width
        self.L = L
        self.conv_input = L.SparseSequential(L.SubMConv3d(in_channels, w, 3, padding=1, bias=False,
                                                          indice_key="subm1"), norm(w), nn.ReLU())
        self.conv1 = L.SparseSequential(SparseBasicBlock(L, w, "res1"), SparseBasicBlock(L, w, "res1"))
        self.conv2 = stage(L, w, 2 * w, "2", residual=True)
        self.conv3 = stage(L, 2 * w, 4 * w, "3", residual=True)
        self.conv4 = stage(L, 4 * w, 8 * w, "4", residual=True)
        self.conv5 = stage(L, 8 * w, 8 * w, "5", residual=True)
        self.conv6 = stage(L, 8 * w, 8 * w, "6", residual=True)
        self.conv_out = L.SparseSequential(L.SparseConv2d(8 * w, 8 * w, 3, stride=1, padding=1, bias=False,
                                                          indice_key="spconv_down2"), norm(8 * w), nn.ReLU())
        self.shared_conv = L.SparseSequential(L.SubMConv2d(8 * w, 8 * w, 3, stride=1, padding=1, bias=True),
                                              norm(8 * w), nn.ReLU())

    def bev_out(self, x):
        """3D sites -> 2D (b, y, x) sites, features summed over z."""
        import torch

        idx = x.indices[:, [0, 2, 3]]
        uniq, inv = torch.unique(idx, dim=0, return_inverse=True)
        feats = x.features.new_zeros(uniq.shape[0], x.features.shape[1]).index_add_(0, inv, x.features)
        return self.L.SparseConvTensor(feats, uniq.int().contiguous(), x.spatial_shape[1:], x.batch_size)

    def forward(self, x):
        import torch

        x4 = self.conv4(self.conv3(self.conv2(self.conv1(self.conv_input(x)))))
        x5 = self.conv5(x4)
        x6 = self.conv6(x5)
        i5, i6 = x5.indices.clone(), x6.indices.clone()
        i5[:, 1:] *= 2
        i6[:, 1:] *= 4
        merged = x4.replace_feature(torch.cat([x4.features, x5.features, x6.features]))
        merged.indices = torch.cat([x4.indices, i5, i6])
        out = self.shared_conv(self.conv_out(self.bev_out(merged)))
        return out.features, out.indices


class PartA2UNet(nn.Module):
    """A PartA2-style sparse U-Net: a SECOND encoder, then per level a lateral merge (the bottom's
    and the skip's features concatenated, a SubM conv, the channel pairs summed back) and a
    SparseInverseConv3d to the finer sites; the output is on the input's sites."""

    def __init__(self, L, in_channels: int = 4, width: int = 16):
        super().__init__()
        w = width
        self.conv_input = block(L, in_channels, w, 3, "subm1")
        self.conv1 = L.SparseSequential(block(L, w, w, 3, "subm1"))
        self.conv2 = stage(L, w, 2 * w, "2")
        self.conv3 = stage(L, 2 * w, 4 * w, "3")
        self.conv4 = stage(L, 4 * w, 4 * w, "4", padding=(0, 1, 1))
        self.merge4, self.up4 = block(L, 8 * w, 4 * w, 3, "subm4"), block(L, 4 * w, 4 * w, 3, "spconv4", kind="inverse")
        self.merge3, self.up3 = block(L, 8 * w, 4 * w, 3, "subm3"), block(L, 4 * w, 2 * w, 3, "spconv3", kind="inverse")
        self.merge2, self.up2 = block(L, 4 * w, 2 * w, 3, "subm2"), block(L, 2 * w, w, 3, "spconv2", kind="inverse")
        self.merge1 = block(L, 2 * w, w, 3, "subm1")
        self.head = L.SubMConv3d(w, w, 3, bias=True, indice_key="subm1")

    @staticmethod
    def lateral(merge, bottom, skip):
        import torch

        x = bottom.replace_feature(torch.cat([bottom.features, skip.features], 1))
        m = merge(x)
        n, c = x.features.shape
        reduced = x.features.view(n, m.features.shape[1], c // m.features.shape[1]).sum(2)
        return m.replace_feature(m.features + reduced)

    def forward(self, x):
        x1 = self.conv1(self.conv_input(x))
        x2 = self.conv2(x1)
        x3 = self.conv3(x2)
        x4 = self.conv4(x3)
        u3 = self.up4(self.lateral(self.merge4, x4, x4))
        u2 = self.up3(self.lateral(self.merge3, u3, x3))
        u1 = self.up2(self.lateral(self.merge2, u2, x2))
        return self.head(self.lateral(self.merge1, u1, x1))


def block2d(L, cin: int, cout: int, indice_key: str, stride: int = 1):
    conv = (L.SubMConv2d(cin, cout, 3, padding=1, bias=False, indice_key=indice_key) if stride == 1 else
            L.SparseConv2d(cin, cout, 3, stride=stride, padding=1, bias=False, indice_key=indice_key))
    return L.SparseSequential(conv, norm(cout), nn.ReLU())


class PillarBackbone8x(nn.Module):
    """A 2D sparse pillar backbone (PillarNet style): SubMConv2d stages with stride-2 SparseConv2d
    between, x8 down, a dense ``[B, C, H, W]`` map out. ``width`` 32 gives (32, 64, 128, 256)."""

    def __init__(self, L, in_channels: int = 32, width: int = 32):
        super().__init__()
        w = width
        self.conv1 = L.SparseSequential(block2d(L, in_channels, w, "subm1"), block2d(L, w, w, "subm1"))
        self.conv2 = L.SparseSequential(block2d(L, w, 2 * w, "spconv2", 2), block2d(L, 2 * w, 2 * w, "subm2"),
                                        block2d(L, 2 * w, 2 * w, "subm2"))
        self.conv3 = L.SparseSequential(block2d(L, 2 * w, 4 * w, "spconv3", 2), block2d(L, 4 * w, 4 * w, "subm3"),
                                        block2d(L, 4 * w, 4 * w, "subm3"))
        self.conv4 = L.SparseSequential(block2d(L, 4 * w, 8 * w, "spconv4", 2), block2d(L, 8 * w, 8 * w, "subm4"),
                                        block2d(L, 8 * w, 8 * w, "subm4"))

    def forward(self, x):
        return self.conv4(self.conv3(self.conv2(self.conv1(x)))).dense()


def fill_parameters(module: nn.Module, seed: int) -> None:
    """Every parameter from one seeded generator, in ``named_parameters`` order (the same values for a
    network built from any of the namespaces): conv weights ``N(0, 1 / fan_in)``, BatchNorm scales
    about 1, biases small."""
    import torch

    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in module.named_parameters():
            v = torch.randn(p.shape, generator=g, dtype=torch.float64)
            if p.dim() > 1:
                p.copy_(v / (p[0].numel() ** 0.5))
            elif name.endswith("weight"):
                p.copy_(1 + 0.1 * v)
            else:
                p.copy_(0.1 * v)
