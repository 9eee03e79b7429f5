"""The fused output head (upsample_head) against torch's interpolate + layer_norm + linear.

The oracle is torch's own op-by-op form on the same tensors (float64 for exactness), over
random shapes: odd and unit sizes, batches, channel counts on and off the float32 vector
path (multiples of 8 or not), class counts on either side of the vector blocks.
"""

import pytest
import torch
import torch.nn.functional as F

from sgn.sparse import ops
from sgn.sparse.output_head import upsample_head
from tests.helpers import generator


def oracle(x, nw, nb, w, b, eps=1e-5):
    """torch's op-by-op form on channels-first data: [B, X, Y, Z, C] -> [B, 2X, 2Y, 2Z, K]."""
    up = F.interpolate(x.permute(0, 4, 1, 2, 3), scale_factor=2, mode="trilinear", align_corners=True)
    return F.linear(F.layer_norm(up.permute(0, 2, 3, 4, 1), (x.shape[-1],), nw, nb, eps), w, b)


def draw(shape, k, dtype, seed):
    g = generator(seed)
    c = shape[-1]
    x = torch.randn(shape, generator=g, dtype=dtype).relu() + 0.1 * torch.rand(shape, generator=g, dtype=dtype)
    return (x, 1 + 0.5 * torch.randn(c, generator=g, dtype=dtype), 0.1 * torch.randn(c, generator=g, dtype=dtype),
            torch.randn(k, c, generator=g, dtype=dtype) / c ** 0.5, torch.randn(k, generator=g, dtype=dtype))


SHAPES = [
    # [B, X, Y, Z, C], K
    ((1, 4, 5, 3, 16), 20),     # vector path, K with a partial vector
    ((2, 3, 2, 5, 64), 20),     # SGN's 64 channels, batch of two
    ((1, 1, 3, 1, 8), 1),       # unit axes (identity along them is not a x2 case: 1 -> 2)
    ((2, 5, 1, 2, 13), 7),      # C off the vector path
    ((1, 2, 3, 4, 24), 40),     # K over three vectors (two column blocks)
    ((1, 3, 3, 40, 8), 12),     # a z-line longer than a tile (2Z = 80)
]


@pytest.mark.parametrize("shape,k", SHAPES, ids=[f"{s}-K{k}" for s, k in SHAPES])
def test_upsample_head_equals_torch_float64(backend, shape, k):
    args = draw(shape, k, torch.float64, seed=sum(shape) + k)
    out = ops.upsample_head(*args, 1e-5)
    assert out.shape == (shape[0], 2 * shape[1], 2 * shape[2], 2 * shape[3], k) and out.is_contiguous()
    torch.testing.assert_close(out, oracle(*args), rtol=1e-11, atol=1e-11)


@pytest.mark.parametrize("shape,k", SHAPES, ids=[f"{s}-K{k}" for s, k in SHAPES])
def test_upsample_head_float32(backend, shape, k):
    args = draw(shape, k, torch.float32, seed=sum(shape) + k)
    ref = oracle(*[a.double() for a in args]).float()
    torch.testing.assert_close(ops.upsample_head(*args, 1e-5), ref, rtol=1e-5, atol=2e-5)


def test_upsample_head_sgn_shape_float32(backend):
    """SGN's own head: 64 channels, 20 classes, a 1:2 grid of 8 x 6 x 4 (a slab of 128 x 128 x 16)."""
    args = draw((1, 8, 6, 4, 64), 20, torch.float32, seed=3)
    ref = oracle(*[a.double() for a in args]).float()
    torch.testing.assert_close(ops.upsample_head(*args, 1e-5), ref, rtol=1e-5, atol=2e-5)


def test_upsample_head_empty(backend):
    for shape in ((0, 3, 3, 3, 8), (1, 0, 3, 3, 8)):
        x, nw, nb, w, b = draw((1, 1, 1, 1, 8), 5, torch.float64, seed=0)
        out = ops.upsample_head(torch.zeros(shape, dtype=torch.float64), nw, nb, w, b, 1e-5)
        assert out.shape == (shape[0], 2 * shape[1], 2 * shape[2], 2 * shape[3], 5)


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_upsample_head_same_bits_for_any_thread_count(threads):
    args = draw((2, 6, 5, 4, 64), 20, torch.float32, seed=9)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = ops.upsample_head(*args, 1e-5)
        torch.set_num_threads(threads)
        assert torch.equal(ops.upsample_head(*args, 1e-5), one)
    finally:
        torch.set_num_threads(before)


def test_upsample_head_gradcheck_float64(backend):
    """The autograd wrapper's backward (the op-by-op form recomputed) in float64."""
    args = [a.requires_grad_() for a in draw((2, 2, 3, 2, 5), 3, torch.float64, seed=5)]
    assert torch.autograd.gradcheck(lambda *a: upsample_head(*a, eps=1e-5), args)


def test_upsample_head_gradients_equal_the_op_by_op_form(backend):
    args = draw((1, 3, 4, 2, 16), 6, torch.float64, seed=6)
    mine = [a.clone().requires_grad_() for a in args]
    theirs = [a.clone().requires_grad_() for a in args]
    g = torch.randn((1, 6, 8, 4, 6), generator=generator(7), dtype=torch.float64)
    (upsample_head(*mine, eps=1e-5) * g).sum().backward()
    (oracle(*theirs) * g).sum().backward()
    for a, b in zip(mine, theirs):
        torch.testing.assert_close(a.grad, b.grad, rtol=1e-12, atol=1e-12)


def test_upsample_head_takes_the_op_by_op_form_under_autocast_and_half_precision(backend):
    args = draw((1, 2, 2, 2, 8), 4, torch.float32, seed=8)
    dev = args[0].device.type
    with torch.autocast(dev, dtype=torch.bfloat16):
        out, ref = upsample_head(*args), oracle(*args)
    assert out.dtype == ref.dtype == torch.bfloat16
    assert torch.equal(out, ref)
    half = [a.bfloat16() for a in args]
    assert torch.equal(upsample_head(*half), oracle(*half))


@pytest.mark.parametrize("change,match", [
    (lambda a: (a[0][0],) + a[1:], "must have 5 dims"),
    (lambda a: (a[0].int(),) + a[1:], "float32 or float64"),
    (lambda a: (a[0], a[1][:-1]) + a[2:], "norm_weight and norm_bias must be"),
    (lambda a: a[:3] + (a[3][:, :-1], a[4]), "weight is"),
    (lambda a: a[:4] + (a[4][:-1],), "bias must be"),
    (lambda a: (a[0], a[1].double()) + a[2:], "norm_weight is"),
    (lambda a: (a[0].transpose(1, 2),) + a[1:], "must be contiguous"),
])
def test_upsample_head_errors_name_the_argument(change, match):
    if not ops.extension_loaded():
        pytest.skip("the checks are the extension's")
    args = draw((1, 2, 3, 2, 8), 4, torch.float32, seed=0)
    with pytest.raises(RuntimeError, match=match):
        torch.ops.sgn.upsample_head(*change(args), 1e-5)
