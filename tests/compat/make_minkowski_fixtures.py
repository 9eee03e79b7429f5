"""Writes tests/compat/data/minkowski_0.5.4.pt: what the real MinkowskiEngine (0.5.4, its last
commit 02fc608, CPU build) computes for fixed inputs and parameters, on every layer of the compat
and on ME's example networks (``tests/compat/minkowski_nets.py``), so that the compat tests compare
with ME itself without having it installed: output coordinates, features and the gradients of the
inputs and parameters, and the state_dicts of the networks (loaded with ``strict=True``).

Run with a Python that has ME (its own venv: ``../shared/oracles/build_minkowski.sh /tmp/mevenv``),
from the repository root:

    /tmp/mevenv/bin/python -m tests.compat.make_minkowski_fixtures

Each case is a function ``case(ME, inp)`` over an ME namespace (the real one here, the compat in
the tests) that returns its outputs (sparse tensors, tensor fields or tensors) and the modules whose
parameters it used; the loss is ``sum(F * grad_of(C))`` over the outputs, with ``grad_of`` a fixed
function of the coordinates (the two libraries order output rows differently).
"""

from __future__ import annotations

import math
from pathlib import Path

import torch

OUT = Path(__file__).resolve().parent / "data" / "minkowski_0.5.4.pt"


# ------------------------------------------------------------------ inputs, gradients, parameters

def draw(shape, batch: int, channels: int, density: float, seed: int, tensor_stride: int = 1,
         dtype=torch.float64, offset: int = 0):
    """Unique random coordinates ``[N, 1 + D]`` (int32, multiples of ``tensor_stride``, shifted by
    ``offset``), in random order, and features ``[N, C]``."""
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand((batch,) + tuple(shape), generator=g) < density
    coords = mask.nonzero()
    coords[:, 1:] = coords[:, 1:] * tensor_stride + offset
    coords = coords[torch.randperm(coords.shape[0], generator=g)].int().contiguous()
    return coords, torch.randn(coords.shape[0], channels, generator=g, dtype=torch.float64).to(dtype)


def grad_of(coords: torch.Tensor, channels: int, dtype) -> torch.Tensor:
    """The output gradient at ``coords [N, 1 + D]``: a fixed function of each row's coordinates."""
    c = coords.double()
    w = torch.tensor([1.3, 0.37, 0.61, 0.23, 0.11, 0.07][: c.shape[1]], dtype=torch.float64)
    phase = (c * w).sum(1, keepdim=True) + 0.7 * torch.arange(channels, dtype=torch.float64)
    return torch.cos(phase).to(dtype)


def fill_parameters(module: torch.nn.Module, seed: int) -> None:
    """Every parameter from one seeded generator in ``named_parameters`` order: kernels
    ``N(0, 1 / fan_in)``, norm scales about 1, biases small (the same values in both libraries)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in module.named_parameters():
            v = torch.randn(p.shape, generator=g, dtype=torch.float64)
            if name.endswith("kernel") or (p.dim() > 1 and not name.endswith(("bias", "weight"))):
                fan = p.shape[-2] * (p.shape[0] if p.dim() == 3 else 1) if p.dim() >= 2 else 1
                p.copy_(v / math.sqrt(fan))
            elif name.endswith("weight"):
                p.copy_(1 + 0.1 * v if p.dim() <= 2 and "linear" not in name else v / math.sqrt(p.shape[-1]))
            else:
                p.copy_(0.1 * v)


def sort_rows(coords: torch.Tensor) -> torch.Tensor:
    """The permutation that sorts rows lexicographically (batch index first)."""
    c = coords.long()
    key = torch.zeros(c.shape[0], dtype=torch.long)
    for j in range(c.shape[1]):
        key = key * 4099 + (c[:, j] + 2048)
    return torch.argsort(key)


# ------------------------------------------------------------------ the layer cases

def _x(ME, inp):
    return ME.SparseTensor(inp["features"], coordinates=inp["coordinates"], tensor_stride=inp["tensor_stride"])


def _built(make, ME, inp, i):
    m = make(ME, inp["D"]).to(inp["features"].dtype)
    fill_parameters(m, 100 + i)
    return m


def layer(make):
    """A case of one layer applied to the input."""

    def case(ME, inp):
        m = _built(make, ME, inp, 0)
        return [m(_x(ME, inp))], [m]

    return case


def chain(*makes):
    """Layers applied in turn; every intermediate is an output too."""

    def case(ME, inp):
        mods = [_built(make, ME, inp, i) for i, make in enumerate(makes)]
        outs, y = [], _x(ME, inp)
        for m in mods:
            y = m(y)
            outs.append(y)
        return outs, mods

    return case


def conv(cin, cout, k, s=1, d=1, bias=False, **kw):
    return lambda ME, D: ME.MinkowskiConvolution(cin, cout, kernel_size=k, stride=s, dilation=d, bias=bias,
                                                 dimension=D, **kw)


def convtr(cin, cout, k, s=1, bias=False):
    return lambda ME, D: ME.MinkowskiConvolutionTranspose(cin, cout, kernel_size=k, stride=s, bias=bias, dimension=D)


def gen(cin, cout, k, s=1, bias=False):
    return lambda ME, D: ME.MinkowskiGenerativeConvolutionTranspose(cin, cout, kernel_size=k, stride=s, bias=bias,
                                                                    dimension=D)


def pool(kind, k, s):
    return lambda ME, D: getattr(ME, f"Minkowski{kind}Pooling")(kernel_size=k, stride=s, dimension=D)


def unpool(k, s):
    return lambda ME, D: ME.MinkowskiPoolingTranspose(kernel_size=k, stride=s, dimension=D)


def cross(cin, cout, k, s=1):
    return lambda ME, D: ME.MinkowskiConvolution(
        cin, cout, kernel_generator=ME.KernelGenerator(k, s, region_type=ME.RegionType.HYPER_CROSS, dimension=D),
        dimension=D)


def channelwise(c, k, s=1, bias=False):
    return lambda ME, D: ME.MinkowskiChannelwiseConvolution(c, kernel_size=k, stride=s, bias=bias, dimension=D)


def case_union(ME, inp):
    x = _x(ME, inp)
    c2 = inp["coordinates"].clone()
    c2[:, 1] += 1  # a shifted copy: some coordinates shared, some not
    y = ME.SparseTensor(inp["features"].flip(0) * 0.5, coordinates=c2, coordinate_manager=x.coordinate_manager)
    return [ME.MinkowskiUnion()(x, y), x + y, x - y, x * y], []


def case_pruning(ME, inp):
    x = _x(ME, inp)
    return [ME.MinkowskiPruning()(x, x.F[:, 0] > 0)], []


def case_broadcast(ME, inp):
    x = _x(ME, inp)
    glob = ME.MinkowskiGlobalAvgPooling()(x)
    return [ME.MinkowskiBroadcastAddition()(x, glob), ME.MinkowskiBroadcastMultiplication()(x, glob),
            ME.MinkowskiBroadcastConcatenation()(x, glob), ME.MinkowskiBroadcast()(x, glob)], []


def case_norms(ME, inp):
    c = inp["features"].shape[1]
    bn, inn = ME.MinkowskiBatchNorm(c).double(), ME.MinkowskiInstanceNorm(c).double()
    fill_parameters(bn, 4)
    fill_parameters(inn, 5)
    x = _x(ME, inp)
    return [bn(x), inn(x), ME.MinkowskiELU()(inn(x))], [bn, inn]


def query_points(coords: torch.Tensor, seed: int) -> torch.Tensor:
    """The rows of ``coords`` and points near them: ``[2 N', 1 + D]`` float64."""
    g = torch.Generator().manual_seed(seed)
    c = coords[:40].double()
    q = c.clone()
    q[:, 1:] += torch.rand(q.shape[0], q.shape[1] - 1, generator=g, dtype=torch.float64) * 1.5 - 0.25
    return torch.cat([c, q], 0)


def case_interpolation(ME, inp):
    x = _x(ME, inp)
    return [x.features_at_coordinates(query_points(inp["coordinates"], 3).to(x.dtype))], []


def field_points(coords: torch.Tensor, channels: int, seed: int):
    """Two points in each cell of ``coords``' voxels (continuous coordinates) and their features."""
    g = torch.Generator().manual_seed(seed)
    pts = torch.cat([coords, coords], 0).double()
    pts[:, 1:] += torch.rand(pts.shape[0], pts.shape[1] - 1, generator=g, dtype=torch.float64) * 1.9
    return pts, torch.randn(pts.shape[0], channels, generator=g, dtype=torch.float64).requires_grad_(True)


def case_tensor_field(ME, inp):
    """TensorField quantization modes, sparse(), slice() and cat_slice() at stride 1."""
    pts, feats = field_points(inp["coordinates"], inp["features"].shape[1], 4)
    Q = ME.SparseTensorQuantizationMode
    outs = [ME.TensorField(feats, coordinates=pts, quantization_mode=getattr(Q, m)).sparse()
            for m in ("UNWEIGHTED_AVERAGE", "UNWEIGHTED_SUM", "RANDOM_SUBSAMPLE")]
    tf = ME.TensorField(feats, coordinates=pts)
    s = tf.sparse()
    outs += [s.slice(tf).F, s.cat_slice(tf).F]
    return outs, [], feats


def case_tensor_field_me_cpu_defects(ME, inp):
    """Where ME's CPU build is wrong (the tests check these against brute force and say how ME
    differs): MAX_POOL quantization starts its max from 0, a strided tensor sliced at a field takes
    other voxels' features, and sparse_quantize marks the wrong voxels with ignore_label."""
    pts, feats = field_points(inp["coordinates"], inp["features"].shape[1], 4)
    mx = ME.TensorField(feats, coordinates=pts, quantization_mode=ME.SparseTensorQuantizationMode.MAX_POOL).sparse()
    tf = ME.TensorField(feats, coordinates=pts)
    pooled = ME.MinkowskiMaxPooling(kernel_size=2, stride=2, dimension=inp["D"])(tf.sparse())
    qpts, qlabels = quantize_points(inp)
    _, labels = ME.utils.sparse_quantize(qpts, labels=qlabels, quantization_size=1.5, ignore_label=-100)
    return [mx, pooled, pooled.slice(tf).F, pooled.cat_slice(tf).F, labels.double()], [], feats


def quantize_points(inp) -> tuple[torch.Tensor, torch.Tensor]:
    """Points (two near each voxel) and labels (0, 1, 2 in turn) for ``sparse_quantize``."""
    c = inp["coordinates"].double()[:, 1:]
    g = torch.Generator().manual_seed(6)
    pts = torch.cat([c, c + 0.5], 0) + torch.rand(2 * c.shape[0], c.shape[1], generator=g, dtype=torch.float64)
    return pts, (torch.arange(pts.shape[0]) % 3).int()


def case_sparse_quantize(ME, inp):
    pts, labels = quantize_points(inp)
    q, f, _, idx, inv = ME.utils.sparse_quantize(pts, pts.clone(), labels, quantization_size=1.5,
                                                 return_index=True, return_inverse=True)
    qc, qi = ME.utils.sparse_quantize(pts.numpy(), quantization_size=0.7, return_index=True)
    return [t.double() for t in (q, f, idx, inv, torch.as_tensor(qc), torch.as_tensor(qi))], []


def case_dense(ME, inp):
    x = _x(ME, inp)
    y = ME.MinkowskiConvolution(inp["features"].shape[1], 2, kernel_size=2, stride=2, dimension=inp["D"]).double()
    fill_parameters(y, 8)
    z = y(x)
    d = z.dense(min_coordinate=torch.IntTensor([0] * inp["D"]))[0]
    back = ME.to_sparse(d)
    return [x.dense()[0], z.dense()[0], d, back, ME.MinkowskiToDenseTensor(d.shape)(back)], [y]


def case_global_pools(ME, inp):
    x = _x(ME, inp)
    return [ME.MinkowskiGlobalSumPooling()(x), ME.MinkowskiGlobalAvgPooling()(x), ME.MinkowskiGlobalMaxPooling()(x)], []


# name: (D, grid shape, batch, channels, density, tensor stride, case)
LAYER_CASES = {
    "conv_k3": (3, (7, 6, 5), 2, 3, 0.25, 1, layer(conv(3, 4, 3))),
    "conv_k3_d2_bias": (3, (7, 6, 5), 2, 3, 0.25, 1, layer(conv(3, 4, 3, d=2, bias=True))),
    "conv_k315_aniso": (3, (7, 6, 5), 2, 3, 0.25, 1, layer(conv(3, 4, (3, 1, 5)))),
    "conv_k2_s1": (3, (6, 6, 5), 2, 3, 0.25, 1, layer(conv(3, 2, 2))),
    "conv_k1_mm": (3, (6, 6, 5), 2, 3, 0.25, 1, layer(conv(3, 5, 1, bias=True))),
    "conv_k1_s2": (3, (6, 6, 5), 2, 3, 0.3, 1, layer(conv(3, 5, 1, s=2))),
    "conv_k2_s2": (3, (8, 6, 6), 2, 3, 0.25, 1, layer(conv(3, 4, 2, s=2))),
    "conv_k3_s2": (3, (8, 6, 6), 2, 3, 0.25, 1, layer(conv(3, 4, 3, s=2))),
    "conv_k3_s3": (3, (9, 7, 6), 2, 3, 0.2, 1, layer(conv(3, 4, 3, s=3, bias=True))),
    "conv_k3_s2_ts2": (3, (6, 5, 5), 2, 3, 0.3, 2, layer(conv(3, 4, 3, s=2))),
    "conv_k3_s2_negative": (3, (7, 6, 5), 2, 2, 0.25, 1, layer(conv(2, 3, 3, s=2))),
    "conv_expand_k3": (3, (6, 6, 5), 2, 2, 0.1, 1, layer(conv(2, 3, 3, expand_coordinates=True))),
    "conv_cross_k3": (3, (7, 6, 5), 2, 3, 0.25, 1, layer(cross(3, 4, 3))),
    "conv_cross_k5_s2": (3, (8, 7, 6), 2, 3, 0.25, 1, layer(cross(3, 4, 5, s=2))),
    "convtr_k2_s2": (3, (8, 6, 6), 2, 3, 0.25, 1, chain(conv(3, 4, 2, s=2), convtr(4, 3, 2, s=2))),
    "convtr_k3_s2": (3, (8, 6, 6), 2, 3, 0.25, 1, chain(conv(3, 4, 3, s=2), convtr(4, 3, 3, s=2, bias=True))),
    "convtr_k3_s1": (3, (7, 6, 5), 2, 3, 0.25, 1, layer(convtr(3, 4, 3))),
    "gen_k2_s2": (3, (4, 4, 3), 2, 3, 0.25, 2, layer(gen(3, 2, 2, s=2))),
    "gen_k3_s2": (3, (4, 4, 3), 2, 3, 0.25, 2, layer(gen(3, 2, 3, s=2))),
    "gen_k4_s2": (3, (4, 4, 3), 2, 3, 0.25, 4, layer(gen(3, 2, 4, s=2))),
    "channelwise_k3": (3, (7, 6, 5), 2, 3, 0.25, 1, layer(channelwise(3, 3, bias=True))),
    "channelwise_k3_s2": (3, (8, 6, 6), 2, 3, 0.25, 1, layer(channelwise(3, 3, s=2))),
    "maxpool_k2_s2": (3, (8, 6, 6), 2, 3, 0.3, 1, layer(pool("Max", 2, 2))),
    "avgpool_k2_s2": (3, (8, 6, 6), 2, 3, 0.3, 1, layer(pool("Avg", 2, 2))),
    "sumpool_k2_s2": (3, (8, 6, 6), 2, 3, 0.3, 1, layer(pool("Sum", 2, 2))),
    "maxpool_k3_s2": (3, (8, 6, 6), 2, 3, 0.3, 1, layer(pool("Max", 3, 2))),
    "avgpool_k3_s1": (3, (7, 6, 5), 2, 3, 0.3, 1, layer(pool("Avg", 3, 1))),
    "sumpool_k3_s2": (3, (8, 6, 6), 2, 3, 0.3, 1, layer(pool("Sum", 3, 2))),
    "unpool_k2_s2": (3, (8, 6, 6), 2, 3, 0.3, 1, chain(pool("Sum", 2, 2), unpool(2, 2))),
    "unpool_k3_s2": (3, (8, 6, 6), 2, 3, 0.3, 1, chain(pool("Avg", 3, 2), unpool(3, 2))),
    "global_pools": (3, (6, 5, 5), 3, 3, 0.3, 1, case_global_pools),
    "norms": (3, (6, 6, 5), 2, 3, 0.3, 1, case_norms),
    "union_and_arithmetic": (3, (6, 6, 5), 2, 3, 0.3, 1, case_union),
    "pruning": (3, (6, 6, 5), 2, 3, 0.3, 1, case_pruning),
    "broadcast": (3, (6, 6, 5), 2, 3, 0.3, 1, case_broadcast),
    "interpolation": (3, (6, 6, 5), 2, 3, 0.4, 1, case_interpolation),
    "tensor_field": (3, (6, 6, 5), 2, 3, 0.3, 1, case_tensor_field),
    "tensor_field_me_cpu_defects": (3, (6, 6, 5), 2, 3, 0.3, 1, case_tensor_field_me_cpu_defects),
    "sparse_quantize": (3, (6, 6, 5), 1, 1, 0.3, 1, case_sparse_quantize),
    "dense": (3, (6, 6, 5), 2, 3, 0.3, 1, case_dense),
    "conv1d_chain": (1, (16,), 2, 3, 0.4, 1, chain(conv(3, 4, 3), conv(4, 2, 3, s=2), convtr(2, 3, 3, s=2))),
    "conv2d_chain": (2, (9, 8), 2, 3, 0.3, 1, chain(conv(3, 4, 3), conv(4, 2, 2, s=2), convtr(2, 3, 2, s=2),
                                                    pool("Max", 2, 2))),
    "conv4d_chain": (4, (5, 4, 4, 3), 2, 2, 0.15, 1, chain(conv(2, 3, 3), conv(3, 2, 3, s=2), convtr(2, 3, 3, s=2),
                                                           pool("Avg", 2, 2))),
    "float32_conv_chain": (3, (8, 7, 6), 2, 4, 0.3, 1, chain(conv(4, 8, 3), conv(8, 8, 2, s=2), conv(8, 8, 3),
                                                             convtr(8, 4, 2, s=2))),
}
FLOAT32 = {"float32_conv_chain"}
# cases whose outputs ME's CPU build gets wrong (tests/compat/test_minkowski.py checks them by brute force)
ME_CPU_WRONG = {"tensor_field_me_cpu_defects"}
OFFSET = {"conv_k3_s2_negative": -3}  # coordinates shifted below 0


def layer_input(name: str, seed: int) -> dict:
    D, shape, batch, channels, density, ts, _ = LAYER_CASES[name]
    dtype = torch.float32 if name in FLOAT32 else torch.float64
    coords, feats = draw(shape, batch, channels, density, seed, ts, dtype, OFFSET.get(name, 0))
    return {"D": D, "coordinates": coords, "features": feats, "tensor_stride": ts}


def run_case(ME, case, inp: dict) -> dict:
    """A case's outputs (sparse tensors: coordinates sorted, features in that order, tensor
    strides; tensors as they are), and the gradients of the leaf features and the parameters."""
    inp = dict(inp, features=inp["features"].clone().requires_grad_(True))
    torch.manual_seed(0)
    res = case(ME, inp)
    outs, mods = res[0], res[1]
    leaf = res[2] if len(res) > 2 else inp["features"]
    return record(outs, mods, leaf)


def record(outs, mods, leaf) -> dict:
    loss, rec = 0, []
    for o in outs:
        if isinstance(o, torch.Tensor):
            flat = o.reshape(o.shape[0], -1) if o.dim() else o.reshape(1, 1)
            if flat.is_floating_point() and flat.requires_grad:
                rows = torch.arange(flat.shape[0]).view(-1, 1).repeat(1, 2)
                loss = loss + (flat * grad_of(rows, flat.shape[1], flat.dtype)).sum()
            rec.append({"tensor": o.detach().clone()})
            continue
        c = o.C
        order = sort_rows(c)
        if o.F.requires_grad:
            loss = loss + (o.F * grad_of(c, o.F.shape[1], o.F.dtype)).sum()
        rec.append({"C": c[order].clone(), "F": o.F.detach()[order].clone(), "tensor_stride": list(o.tensor_stride)})
    if torch.is_tensor(loss):
        loss.backward()
    params = {f"{i}.{n}": p.grad.detach().clone() for i, m in enumerate(mods) for n, p in m.named_parameters()
              if p.grad is not None}
    return {"outputs": rec, "grad_features": None if leaf.grad is None else leaf.grad.detach().clone(),
            "grad_params": params}


# ------------------------------------------------------------------ the example networks

def scene(seed: int, n: int = 160, size: float = 14.0) -> list[torch.Tensor]:
    """Two point clouds (a sphere's surface and a floor patch each, at different places): ``[N_b, 3]``
    float64 in ``[0, size)``."""
    g = torch.Generator().manual_seed(seed)
    clouds = []
    for b in range(2):
        d = torch.randn(n, 3, generator=g, dtype=torch.float64)
        r = 3.0 + b
        sphere = d / d.norm(dim=1, keepdim=True) * r + (size / 2 + b)
        floor = torch.rand(n // 2, 3, generator=g, dtype=torch.float64) * torch.tensor([size - 1, size - 1, 0.5])
        clouds.append(torch.cat([sphere, floor]).clamp(0, size - 1e-3))
    return clouds


def net_input(name: str) -> dict:
    clouds = scene(11 if "Completion" not in name else 12, n=120 if "Completion" in name else 160)
    if "ResNet" in name or "ResField" in name:
        # the ResNets reach tensor stride 96: a scene wide enough for more than one voxel per item
        # there (ME's global pooling asserts when every item is down to one)
        clouds = [c * 16 for c in clouds]
    dtype = torch.float32 if name.endswith("float32") else torch.float64
    pts = torch.cat([torch.cat([torch.full((len(c), 1), float(b), dtype=torch.float64), c], 1)
                     for b, c in enumerate(clouds)])
    coords = torch.floor(pts).int()
    g = torch.Generator().manual_seed(5)
    return {"points": pts, "coordinates": coords, "features": (pts[:, 1:] / pts[:, 1:].max()).to(dtype),
            "noise": torch.randn(len(pts), 3, generator=g, dtype=torch.float64).to(dtype)}


def _leaf(inp) -> torch.Tensor:
    """The input features of a network case (a leaf, whose gradient is recorded)."""
    return (inp["features"] + 0.1 * inp["noise"]).detach().requires_grad_(True)


def minkunet(cls_name: str):
    def make(ME):
        return getattr(_nets(ME), cls_name)(3, 5, D=3)

    def forward(ME, net, inp):
        f = _leaf(inp)
        return [net(ME.SparseTensor(f, coordinates=inp["coordinates"]))], f

    return make, forward


def resnet(cls_name: str, field: bool):
    def make(ME):
        return getattr(_nets(ME), cls_name)(3, 4, D=3)

    def forward(ME, net, inp):
        f = _leaf(inp)
        if field:
            x = ME.TensorField(f, coordinates=inp["points"].to(f.dtype))
        else:
            x = ME.SparseTensor(f, coordinates=inp["coordinates"])
        return [net(x)], f

    return make, forward


def fcnn():
    def make(ME):
        return _nets(ME).MinkowskiFCNN(3, 6, embedding_channel=16, channels=(8, 6, 6, 6, 6), hidden=12)

    def forward(ME, net, inp):
        seen = []
        hook = net.final.register_forward_hook(lambda m, a, out: seen.append(out))
        pts = inp["points"].clone()
        pts[:, 1:] = pts[:, 1:] / 0.5  # the example's coordinates / quantization_size
        f = _leaf(inp)
        logits = net(ME.TensorField(coordinates=pts.to(f.dtype), features=f))
        hook.remove()
        return [seen[0]], f, logits

    return make, forward


def completion():
    def make(ME):
        net = _nets(ME).TinyCompletionNet(16)
        with torch.no_grad():  # classifiers that keep a fraction of the generated voxels (random ones keep half)
            for s in (32, 16, 8, 4, 2, 1):
                getattr(net, f"dec_s{s}_cls").bias.fill_(-0.8)
        return net

    def forward(ME, net, inp):
        full = inp["coordinates"]
        partial = full[full[:, 1] < 9]  # the example crops the input
        ones = torch.ones(len(partial), 1, dtype=inp["features"].dtype, requires_grad=True)
        sin = ME.SparseTensor(ones, coordinates=partial)
        target_key, _ = sin.coordinate_manager.insert_and_map(full, string_id="target")
        out_cls, targets, sout = net(sin, target_key)
        sets = [{"coords": c.C[t]} for c, t in zip(out_cls, targets)]
        return out_cls + [sout] + sets, ones

    return make, forward


NET_CASES = {
    "TinyMinkUNet14_float32": (minkunet("TinyMinkUNet14"), True),
    "TinyMinkUNet18": (minkunet("TinyMinkUNet18"), True),
    "TinyMinkUNet34": (minkunet("TinyMinkUNet34"), True),
    "TinyMinkUNet50": (minkunet("TinyMinkUNet50"), True),
    "TinyResNet14": (resnet("TinyResNet14", False), False),
    "TinyResFieldNet14": (resnet("TinyResFieldNet14", True), False),
    "MinkowskiFCNN": (fcnn(), False),
    "TinyCompletionNet": (completion(), True),
}


def _nets(ME):
    from tests.compat.minkowski_nets import build

    return build(ME)


def net_dtype(name: str) -> torch.dtype:
    return torch.float32 if name.endswith("float32") else torch.float64


def run_net(ME, name: str, state_dict: dict | None = None) -> tuple[dict, dict]:
    """A network case: builds the net (ME's initialisation, seeded) or loads ``state_dict``
    (``strict=True``), runs forward (training mode, or eval after one training pass of the batch
    statistics) and backward -> (record, state_dict)."""
    (make, forward), train = NET_CASES[name]
    inp = net_input(name)
    torch.manual_seed(0)
    net = make(ME).to(net_dtype(name))
    if state_dict is None:
        if not train:
            with torch.no_grad():  # running statistics of this batch, so that eval's are sensible
                net.train()
                forward(ME, net, inp)
        state_dict = {k: v.clone() for k, v in net.state_dict().items()}
    else:
        net.load_state_dict(state_dict, strict=True)
    net.train(train)
    res = forward(ME, net, inp)
    outs, leaf = res[0], res[1]
    rec = record_net(outs, net, leaf)
    if len(res) > 2:
        rec["logits"] = res[2].detach().clone()
    return rec, state_dict


def record_net(outs, net, leaf) -> dict:
    loss, rec = 0, []
    for o in outs:
        if isinstance(o, dict):
            c = o["coords"]
            rec.append({"C": c[sort_rows(c)].clone()})
            continue
        c = o.C
        order = sort_rows(c)
        loss = loss + (o.F * grad_of(c, o.F.shape[1], o.F.dtype)).sum()
        rec.append({"C": c[order].clone(), "F": o.F.detach()[order].clone(), "tensor_stride": list(o.tensor_stride)})
    loss.backward()
    return {"outputs": rec, "grad_features": leaf.grad.detach().clone() if leaf.grad is not None else None,
            "grad_params": {n: p.grad.detach().clone() for n, p in net.named_parameters() if p.grad is not None}}


def compact(net_case: dict) -> dict:
    """A network case as stored: its float64 parameters exactly in float32 where they are float32
    values (ME initialises in float32; ``load_state_dict`` casts back exactly), its parameter
    gradients in float32 (the tests compare them to float32 precision)."""
    def exact(t):
        return t.float() if t.dtype == torch.float64 and torch.equal(t.float().double(), t) else t

    state = {k: exact(v) for k, v in net_case["state_dict"].items()}
    result = dict(net_case["result"], grad_params={k: v.float() for k, v in net_case["result"]["grad_params"].items()})
    return {"state_dict": state, "result": result}


def fix_strided_slicing(ME) -> None:
    """Corrects the one defect of ME's CPU build that ME's ModelNet40 example runs into, so that its
    outputs are what ME computes otherwise: ``TensorField.inverse_mapping`` of a strided map indexes
    the output rows of ME's stride map by the input row, but the CPU stride map lists its pairs in
    hash-table order; here the pairs are put in input-row order first (ME's own maps, in order)."""
    original = ME.TensorField.inverse_mapping

    def inverse_mapping(self, key):
        if key not in self._inverse_mapping and not self._manager.exists_field_to_sparse(
                self.coordinate_field_map_key, key):
            keys = self.coordinate_manager.field_to_sparse_keys(self.coordinate_field_map_key)
            one = [k for k in keys if math.prod(k.get_tensor_stride()) == 1][-1]
            _, field_map = self._manager.get_field_to_sparse_map(self.coordinate_field_map_key, one)
            ins, outs = self.coordinate_manager.stride_map(one, key)
            ordered = torch.empty_like(outs)
            ordered[ins.long()] = outs
            self._inverse_mapping[key] = ordered[field_map.long()]
        return original(self, key)

    ME.TensorField.inverse_mapping = inverse_mapping


def main() -> None:
    import MinkowskiEngine as ME

    torch.set_num_threads(1)
    out = {"version": ME.__version__, "commit": "02fc608", "layers": {}, "nets": {}}
    for i, name in enumerate(LAYER_CASES):
        inp = layer_input(name, seed=i)
        out["layers"][name] = {"input": inp, "result": run_case(ME, LAYER_CASES[name][-1], inp)}
        print(name, [o.get("F", o.get("tensor", torch.zeros(0))).shape for o in out["layers"][name]["result"]["outputs"]])
    fix_strided_slicing(ME)  # (after the layer cases, which record the defect as it is)
    for name in NET_CASES:
        rec, state = run_net(ME, name)
        out["nets"][name] = compact({"state_dict": state, "result": rec})
        print(name, [tuple(o["C"].shape) for o in rec["outputs"]])
    OUT.parent.mkdir(parents=True, exist_ok=True)
    torch.save(out, OUT)
    print(f"wrote {OUT} ({OUT.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
