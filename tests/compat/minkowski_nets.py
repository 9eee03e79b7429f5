"""MinkowskiEngine's example networks, written here after ME's examples (``examples/resnet.py``,
``minkunet.py``, ``classification_modelnet40.py``, ``completion.py`` at ME's last commit) with the
same module names, shapes and forward passes, so that a state_dict of the real example loads into
them with ``strict=True``; not copied from them. ``build(ME)`` defines them over an ME namespace:
the real ``MinkowskiEngine`` (for the fixtures) or ``sgn.compat.MinkowskiEngine``. Channel widths
are class attributes or arguments, as in the examples; the ``Tiny*`` variants keep the fixtures
small."""

from __future__ import annotations

from types import SimpleNamespace

import torch
import torch.nn as nn


def build(ME) -> SimpleNamespace:
    from importlib import import_module

    blocks = import_module(ME.__name__ + ".modules.resnet_block")
    BasicBlock, Bottleneck = blocks.BasicBlock, blocks.Bottleneck

    class ResNetBase(nn.Module):
        """conv (k3 s2) + instance norm + ReLU + max pool, four residual stages of stride 2, a k3 s3
        conv with dropout / instance norm / GELU, global max pooling and a linear classifier."""

        BLOCK = None
        LAYERS = ()
        INIT_DIM = 64
        PLANES = (64, 128, 256, 512)

        def __init__(self, in_channels, out_channels, D=3):
            nn.Module.__init__(self)
            self.D = D
            assert self.BLOCK is not None
            self.network_initialization(in_channels, out_channels, D)
            self.weight_initialization()

        def network_initialization(self, in_channels, out_channels, D):
            self.inplanes = self.INIT_DIM
            self.conv1 = nn.Sequential(
                ME.MinkowskiConvolution(in_channels, self.inplanes, kernel_size=3, stride=2, dimension=D),
                ME.MinkowskiInstanceNorm(self.inplanes), ME.MinkowskiReLU(inplace=True),
                ME.MinkowskiMaxPooling(kernel_size=2, stride=2, dimension=D))
            for i in range(4):
                setattr(self, f"layer{i + 1}", self._make_layer(self.BLOCK, self.PLANES[i], self.LAYERS[i], stride=2))
            self.conv5 = nn.Sequential(
                ME.MinkowskiDropout(),
                ME.MinkowskiConvolution(self.inplanes, self.inplanes, kernel_size=3, stride=3, dimension=D),
                ME.MinkowskiInstanceNorm(self.inplanes), ME.MinkowskiGELU())
            self.glob_pool = ME.MinkowskiGlobalMaxPooling()
            self.final = ME.MinkowskiLinear(self.inplanes, out_channels, bias=True)

        def weight_initialization(self):
            for m in self.modules():
                if isinstance(m, ME.MinkowskiConvolution):
                    ME.utils.kaiming_normal_(m.kernel, mode="fan_out", nonlinearity="relu")
                if isinstance(m, ME.MinkowskiBatchNorm):
                    nn.init.constant_(m.bn.weight, 1)
                    nn.init.constant_(m.bn.bias, 0)

        def _make_layer(self, block, planes, blocks, stride=1, dilation=1, bn_momentum=0.1):
            downsample = None
            if stride != 1 or self.inplanes != planes * block.expansion:
                downsample = nn.Sequential(
                    ME.MinkowskiConvolution(self.inplanes, planes * block.expansion, kernel_size=1, stride=stride,
                                            dimension=self.D),
                    ME.MinkowskiBatchNorm(planes * block.expansion))
            layers = [block(self.inplanes, planes, stride=stride, dilation=dilation, downsample=downsample,
                            dimension=self.D)]
            self.inplanes = planes * block.expansion
            layers += [block(self.inplanes, planes, stride=1, dilation=dilation, dimension=self.D)
                       for _ in range(1, blocks)]
            return nn.Sequential(*layers)

        def forward(self, x):
            x = self.conv1(x)
            for i in range(4):
                x = getattr(self, f"layer{i + 1}")(x)
            return self.final(self.glob_pool(self.conv5(x)))

    class ResNet14(ResNetBase):
        BLOCK = BasicBlock
        LAYERS = (1, 1, 1, 1)

    class ResFieldNetBase(ResNetBase):
        """A field network (sinusoidal features, to a sparse tensor, sliced back and concatenated
        with the field) in front of the ResNet."""

        def network_initialization(self, in_channels, out_channels, D):
            field_ch, field_ch2 = self.FIELD_CHANNELS
            self.field_network = nn.Sequential(
                ME.MinkowskiSinusoidal(in_channels, field_ch), ME.MinkowskiBatchNorm(field_ch),
                ME.MinkowskiReLU(inplace=True), ME.MinkowskiLinear(field_ch, field_ch),
                ME.MinkowskiBatchNorm(field_ch), ME.MinkowskiReLU(inplace=True), ME.MinkowskiToSparseTensor())
            self.field_network2 = nn.Sequential(
                ME.MinkowskiSinusoidal(field_ch + in_channels, field_ch2), ME.MinkowskiBatchNorm(field_ch2),
                ME.MinkowskiReLU(inplace=True), ME.MinkowskiLinear(field_ch2, field_ch2),
                ME.MinkowskiBatchNorm(field_ch2), ME.MinkowskiReLU(inplace=True), ME.MinkowskiToSparseTensor())
            ResNetBase.network_initialization(self, field_ch2, out_channels, D)

        def forward(self, x):
            otensor = self.field_network(x)
            otensor2 = self.field_network2(otensor.cat_slice(x))
            return ResNetBase.forward(self, otensor2)

    class ResFieldNet14(ResFieldNetBase):
        BLOCK = BasicBlock
        LAYERS = (1, 1, 1, 1)
        FIELD_CHANNELS = (32, 64)

    class MinkUNetBase(ResNetBase):
        """Stem (k5), four stride-2 stages (k2 s2 convs + residual blocks) and four transposed-conv
        stages back to stride 1, each concatenated with the encoder tensor of its stride."""

        BLOCK = None
        PLANES = (32, 64, 128, 256, 256, 128, 96, 96)
        DILATIONS = (1, 1, 1, 1, 1, 1, 1, 1)
        LAYERS = (2, 2, 2, 2, 2, 2, 2, 2)
        INIT_DIM = 32
        OUT_TENSOR_STRIDE = 1

        def network_initialization(self, in_channels, out_channels, D):
            P, L, E = self.PLANES, self.LAYERS, self.BLOCK.expansion
            self.inplanes = self.INIT_DIM
            self.conv0p1s1 = ME.MinkowskiConvolution(in_channels, self.inplanes, kernel_size=5, dimension=D)
            self.bn0 = ME.MinkowskiBatchNorm(self.inplanes)
            for i, name in enumerate(("conv1p1s2", "conv2p2s2", "conv3p4s2", "conv4p8s2")):
                setattr(self, name, ME.MinkowskiConvolution(self.inplanes, self.inplanes, kernel_size=2, stride=2,
                                                            dimension=D))
                setattr(self, f"bn{i + 1}", ME.MinkowskiBatchNorm(self.inplanes))
                setattr(self, f"block{i + 1}", self._make_layer(self.BLOCK, P[i], L[i]))
            skips = (P[2] * E, P[1] * E, P[0] * E, self.INIT_DIM)
            for i, name in enumerate(("convtr4p16s2", "convtr5p8s2", "convtr6p4s2", "convtr7p2s2")):
                setattr(self, name, ME.MinkowskiConvolutionTranspose(self.inplanes, P[4 + i], kernel_size=2,
                                                                     stride=2, dimension=D))
                setattr(self, f"bntr{4 + i}", ME.MinkowskiBatchNorm(P[4 + i]))
                self.inplanes = P[4 + i] + skips[i]
                setattr(self, f"block{5 + i}", self._make_layer(self.BLOCK, P[4 + i], L[4 + i]))
            self.final = ME.MinkowskiConvolution(P[7] * E, out_channels, kernel_size=1, bias=True, dimension=D)
            self.relu = ME.MinkowskiReLU(inplace=True)

        def forward(self, x):
            out_p1 = self.relu(self.bn0(self.conv0p1s1(x)))
            skips, out = [out_p1], out_p1
            for i, name in enumerate(("conv1p1s2", "conv2p2s2", "conv3p4s2", "conv4p8s2")):
                out = self.relu(getattr(self, f"bn{i + 1}")(getattr(self, name)(out)))
                out = getattr(self, f"block{i + 1}")(out)
                skips.append(out)
            for i, name in enumerate(("convtr4p16s2", "convtr5p8s2", "convtr6p4s2", "convtr7p2s2")):
                out = self.relu(getattr(self, f"bntr{4 + i}")(getattr(self, name)(out)))
                out = getattr(self, f"block{5 + i}")(ME.cat(out, skips[3 - i]))
            return self.final(out)

    class MinkUNet14(MinkUNetBase):
        BLOCK = BasicBlock
        LAYERS = (1, 1, 1, 1, 1, 1, 1, 1)

    class MinkUNet18(MinkUNetBase):
        BLOCK = BasicBlock
        LAYERS = (2, 2, 2, 2, 2, 2, 2, 2)

    class MinkUNet34(MinkUNetBase):
        BLOCK = BasicBlock
        LAYERS = (2, 3, 4, 6, 2, 2, 2, 2)

    class MinkUNet50(MinkUNetBase):
        BLOCK = Bottleneck
        LAYERS = (2, 3, 4, 6, 2, 2, 2, 2)

    class MinkUNet14A(MinkUNet14):
        PLANES = (32, 64, 128, 256, 128, 128, 96, 96)

    class MinkUNet34C(MinkUNet34):
        PLANES = (32, 64, 128, 256, 256, 128, 96, 96)

    tiny = dict(INIT_DIM=8, PLANES=(8, 8, 8, 8, 8, 8, 8, 8))
    TinyMinkUNet14 = type("TinyMinkUNet14", (MinkUNet14,), dict(tiny))
    TinyMinkUNet18 = type("TinyMinkUNet18", (MinkUNet18,), dict(tiny))
    TinyMinkUNet34 = type("TinyMinkUNet34", (MinkUNet34,), dict(tiny))
    TinyMinkUNet50 = type("TinyMinkUNet50", (MinkUNet50,), dict(INIT_DIM=8, PLANES=(4, 4, 4, 4, 4, 4, 4, 4)))
    TinyResNet14 = type("TinyResNet14", (ResNet14,), dict(INIT_DIM=8, PLANES=(8, 8, 8, 8)))
    TinyResFieldNet14 = type("TinyResFieldNet14", (ResFieldNet14,),
                             dict(INIT_DIM=8, PLANES=(8, 8, 8, 8), FIELD_CHANNELS=(8, 8)))

    class MinkowskiFCNN(ME.MinkowskiNetwork):
        """ModelNet40 classifier on a TensorField: a point MLP, a sparse tensor, four conv + max-pool
        stages sliced back to the points and concatenated, three strided convs, global max and
        average pooling, an MLP head. (``hidden``: the head's width, 512 in ME's example.)"""

        def __init__(self, in_channel, out_channel, embedding_channel=1024, channels=(32, 48, 64, 96, 128), D=3,
                     hidden=512):
            ME.MinkowskiNetwork.__init__(self, D)
            self.network_initialization(in_channel, out_channel, channels=channels,
                                        embedding_channel=embedding_channel, kernel_size=3, D=D, hidden=hidden)
            self.weight_initialization()

        def get_mlp_block(self, in_channel, out_channel):
            return nn.Sequential(ME.MinkowskiLinear(in_channel, out_channel, bias=False),
                                 ME.MinkowskiBatchNorm(out_channel), ME.MinkowskiLeakyReLU())

        def get_conv_block(self, in_channel, out_channel, kernel_size, stride):
            return nn.Sequential(
                ME.MinkowskiConvolution(in_channel, out_channel, kernel_size=kernel_size, stride=stride,
                                        dimension=self.D),
                ME.MinkowskiBatchNorm(out_channel), ME.MinkowskiLeakyReLU())

        def network_initialization(self, in_channel, out_channel, channels, embedding_channel, kernel_size, D=3,
                                   hidden=512):
            self.mlp1 = self.get_mlp_block(in_channel, channels[0])
            for i, stride in enumerate((1, 2, 2, 2)):
                setattr(self, f"conv{i + 1}", self.get_conv_block(channels[i], channels[i + 1],
                                                                  kernel_size=kernel_size, stride=stride))
            e = embedding_channel
            self.conv5 = nn.Sequential(
                self.get_conv_block(sum(channels[1:5]), e // 4, kernel_size=3, stride=2),
                self.get_conv_block(e // 4, e // 2, kernel_size=3, stride=2),
                self.get_conv_block(e // 2, e, kernel_size=3, stride=2))
            self.pool = ME.MinkowskiMaxPooling(kernel_size=3, stride=2, dimension=D)
            self.global_max_pool = ME.MinkowskiGlobalMaxPooling()
            self.global_avg_pool = ME.MinkowskiGlobalAvgPooling()
            self.final = nn.Sequential(self.get_mlp_block(e * 2, hidden), ME.MinkowskiDropout(),
                                       self.get_mlp_block(hidden, hidden),
                                       ME.MinkowskiLinear(hidden, out_channel, bias=True))

        def weight_initialization(self):
            for m in self.modules():
                if isinstance(m, ME.MinkowskiConvolution):
                    ME.utils.kaiming_normal_(m.kernel, mode="fan_out", nonlinearity="relu")
                if isinstance(m, ME.MinkowskiBatchNorm):
                    nn.init.constant_(m.bn.weight, 1)
                    nn.init.constant_(m.bn.bias, 0)

        def forward(self, x):
            x = self.mlp1(x)
            y = x.sparse()
            pooled = []
            for i in range(4):
                y = self.pool(getattr(self, f"conv{i + 1}")(y))
                pooled.append(y)
            x = ME.cat(*[p.slice(x) for p in pooled])
            y = self.conv5(x.sparse())
            return self.final(ME.cat(self.global_max_pool(y), self.global_avg_pool(y))).F

    class CompletionNet(nn.Module):
        """Shape completion: a stride-64 encoder, then six generative transposed-conv stages, each
        adding the encoder's tensor of its stride, classifying occupancy and pruning to the voxels
        classified occupied (in training, plus the target's)."""

        ENC_CHANNELS = [16, 32, 64, 128, 256, 512, 1024]
        DEC_CHANNELS = [16, 32, 64, 128, 256, 512, 1024]

        def __init__(self, resolution, in_nchannel=512):
            nn.Module.__init__(self)
            self.resolution = resolution
            enc, dec = self.ENC_CHANNELS, self.DEC_CHANNELS

            def cbe(cin, cout, **kw):  # conv + batch norm + ELU
                return [ME.MinkowskiConvolution(cin, cout, dimension=3, **kw), ME.MinkowskiBatchNorm(cout),
                        ME.MinkowskiELU()]

            self.enc_block_s1 = nn.Sequential(*cbe(1, enc[0], kernel_size=3, stride=1))
            for i, name in enumerate(("s1s2", "s2s4", "s4s8", "s8s16", "s16s32", "s32s64")):
                setattr(self, f"enc_block_{name}", nn.Sequential(
                    *cbe(enc[i], enc[i + 1], kernel_size=2, stride=2), *cbe(enc[i + 1], enc[i + 1], kernel_size=3)))
            ins = (enc[6], enc[5], dec[4], dec[3], dec[2], dec[1])
            for j, (name, s) in enumerate((("s64s32", 32), ("s32s16", 16), ("s16s8", 8), ("s8s4", 4), ("s4s2", 2),
                                            ("s2s1", 1))):
                out = dec[5 - j]
                setattr(self, f"dec_block_{name}", nn.Sequential(
                    ME.MinkowskiGenerativeConvolutionTranspose(ins[j], out, kernel_size=4 if j == 0 else 2, stride=2,
                                                               dimension=3),
                    ME.MinkowskiBatchNorm(out), ME.MinkowskiELU(), *cbe(out, out, kernel_size=3)))
                setattr(self, f"dec_s{s}_cls", ME.MinkowskiConvolution(out, 1, kernel_size=1, bias=True, dimension=3))
            self.pruning = ME.MinkowskiPruning()

        def get_target(self, out, target_key, kernel_size=1):
            with torch.no_grad():
                target = torch.zeros(len(out), dtype=torch.bool, device=out.device)
                cm = out.coordinate_manager
                strided_target_key = cm.stride(target_key, out.tensor_stride[0])
                kernel_map = cm.kernel_map(out.coordinate_map_key, strided_target_key, kernel_size=kernel_size,
                                           region_type=1)
                for _, curr_in in kernel_map.items():
                    target[curr_in[0].long()] = 1
            return target

        def forward(self, partial_in, target_key):
            out_cls, targets = [], []
            enc = [self.enc_block_s1(partial_in)]
            for name in ("s1s2", "s2s4", "s4s8", "s8s16", "s16s32", "s32s64"):
                enc.append(getattr(self, f"enc_block_{name}")(enc[-1]))
            dec = enc[6]
            for j, (name, s) in enumerate((("s64s32", 32), ("s32s16", 16), ("s16s8", 8), ("s8s4", 4), ("s4s2", 2),
                                            ("s2s1", 1))):
                dec = getattr(self, f"dec_block_{name}")(dec)
                cls_layer = getattr(self, f"dec_s{s}_cls")
                if s == 1:
                    cls_layer(dec)  # (the example classifies the stride-1 tensor once before the skip)
                dec = dec + enc[5 - j]
                cls = cls_layer(dec)
                keep = (cls.F > 0).squeeze()
                target = self.get_target(dec, target_key)
                targets.append(target)
                out_cls.append(cls)
                if self.training and s > 1:
                    keep += target
                dec = self.pruning(dec, keep)
            return out_cls, targets, dec

    class TinyCompletionNet(CompletionNet):
        ENC_CHANNELS = [4, 4, 8, 8, 8, 8, 8]
        DEC_CHANNELS = [4, 4, 8, 8, 8, 8, 8]

    return SimpleNamespace(**{k: v for k, v in locals().items() if isinstance(v, type)})
