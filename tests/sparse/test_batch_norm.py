"""The fused BatchNorm (+ ReLU) of sparse features (sgn.sparse.batch_norm, the CPU ops
batch_norm_relu / batch_norm_relu_backward) against torch's own ``BatchNorm1d`` and ``ReLU``
modules on the same rows: outputs, running statistics, ``num_batches_tracked`` and every
gradient, in float64 to float noise and in float32 to float32 rounding; over row counts on either
side of a chunk and channel counts on and off the unrolled kernels (16 / 32 / 64 / 128 and others).
"""

import os
import subprocess
import sys

import pytest
import torch
from torch import nn

from sgn.sparse import batch_norm as B
from sgn.sparse import ops, reference
from tests.helpers import REPO, generator

pytest.importorskip("sgn._C")

SHAPES = [(2, 1), (7, 3), (300, 16), (1000, 32), (2000, 64), (513, 128), (700, 200), (9000, 16)]


def draw(n, c, dtype, seed):
    g = generator(seed)
    x = torch.randn(n, c, generator=g, dtype=dtype) * 2 + torch.randn(c, generator=g, dtype=dtype)
    grad = torch.randn(n, c, generator=g, dtype=dtype)
    return x, grad


def make_pair(c, dtype, affine=True, track=True, momentum=0.01, seed=0):
    """A BatchNorm1d with random affine parameters and running statistics, and a copy of it."""
    bn = nn.BatchNorm1d(c, eps=1e-3, momentum=momentum, affine=affine, track_running_stats=track).to(dtype)
    g = generator(seed)
    with torch.no_grad():
        if affine:
            bn.weight.copy_(1 + 0.5 * torch.randn(c, generator=g, dtype=dtype))
            bn.bias.copy_(0.3 * torch.randn(c, generator=g, dtype=dtype))
        if track:
            bn.running_mean.copy_(torch.randn(c, generator=g, dtype=dtype))
            bn.running_var.copy_(0.5 + torch.rand(c, generator=g, dtype=dtype))
    twin = nn.BatchNorm1d(c, eps=1e-3, momentum=momentum, affine=affine, track_running_stats=track).to(dtype)
    twin.load_state_dict(bn.state_dict())
    return bn, twin


def run_both(bn, twin, x, grad, relu):
    """(ours, torch's): output, input gradient, parameter gradients, buffers."""
    results = []
    for m, fused in ((bn, True), (twin, False)):
        xi = x.clone().requires_grad_()
        if fused:
            assert B.fuses(m, xi) == m.training  # (eval mode runs torch's modules; the op is tested here)
            y = B.batch_norm_module(m, xi, relu)
        else:
            y = m(xi)
            y = torch.relu(y) if relu else y
        y.backward(grad)
        params = [p.grad for p in m.parameters()]
        results.append((y.detach(), xi.grad, params, [b.clone() for b in m.buffers()]))
    return results


def assert_all_close(ours, theirs, **tol):
    (y, gx, gp, bufs), (ty, tgx, tgp, tbufs) = ours, theirs
    torch.testing.assert_close(y, ty, **tol)
    torch.testing.assert_close(gx, tgx, **tol)
    for a, b in zip(gp, tgp):
        torch.testing.assert_close(a, b, **tol)
    for a, b in zip(bufs, tbufs):
        torch.testing.assert_close(a, b, **tol)


@pytest.mark.parametrize("training", [True, False], ids=["train", "eval"])
@pytest.mark.parametrize("relu", [True, False], ids=["relu", "bn"])
@pytest.mark.parametrize("n,c", SHAPES)
def test_equals_torch_batchnorm_float64(n, c, relu, training):
    x, grad = draw(n, c, torch.float64, seed=n + c)
    bn, twin = make_pair(c, torch.float64)
    bn.train(training), twin.train(training)
    assert_all_close(*run_both(bn, twin, x, grad, relu), rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("training", [True, False], ids=["train", "eval"])
@pytest.mark.parametrize("n,c", [(300, 16), (2000, 64), (700, 200), (9000, 16)])
def test_equals_torch_batchnorm_float32(n, c, training):
    x, grad = draw(n, c, torch.float32, seed=n + c)
    bn, twin = make_pair(c, torch.float32)
    bn.train(training), twin.train(training)
    (y, gx, gp, bufs), theirs = run_both(bn, twin, x, grad, True)
    # parameter gradients are sums over n rows: compared at that scale (ours sum in double)
    scale = n ** 0.5
    torch.testing.assert_close(y, theirs[0], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(gx, theirs[1], rtol=1e-4, atol=1e-5)
    for a, b in zip(gp, theirs[2]):
        torch.testing.assert_close(a / scale, b / scale, rtol=1e-4, atol=1e-5)
    for a, b in zip(bufs, theirs[3]):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("affine,track,momentum", [(False, True, 0.1), (True, False, 0.1), (True, True, None),
                                                    (False, False, 0.3)])
def test_module_variants_as_torch(affine, track, momentum):
    """No affine parameters, no running statistics (eval then normalises by the batch's), and
    momentum None (the cumulative average over num_batches_tracked), over three steps."""
    bn, twin = make_pair(24, torch.float64, affine=affine, track=track, momentum=momentum)
    for step in range(3):
        x, grad = draw(50 + step, 24, torch.float64, seed=step)
        assert_all_close(*run_both(bn, twin, x, grad, True), rtol=1e-10, atol=1e-10)
    bn.eval(), twin.eval()
    x, grad = draw(40, 24, torch.float64, seed=9)
    assert_all_close(*run_both(bn, twin, x, grad, True), rtol=1e-10, atol=1e-10)
    if track:
        assert int(bn.num_batches_tracked) == int(twin.num_batches_tracked) == 3


@pytest.mark.parametrize("training", [True, False], ids=["train", "eval"])
@pytest.mark.parametrize("relu", [True, False], ids=["relu", "bn"])
def test_gradcheck_float64(relu, training):
    g = generator(3)
    x = torch.randn(9, 5, generator=g, dtype=torch.float64, requires_grad=True)
    w = (1 + 0.5 * torch.randn(5, generator=g, dtype=torch.float64)).requires_grad_()
    b = (0.2 * torch.randn(5, generator=g, dtype=torch.float64)).requires_grad_()
    rm, rv = torch.zeros(5, dtype=torch.float64), torch.ones(5, dtype=torch.float64)

    def fn(x, w, b):
        return B.batch_norm_relu(x, w, b, rm.clone(), rv.clone(), training, 0.1, 1e-3, relu)

    assert torch.autograd.gradcheck(fn, (x, w, b))


def test_the_torch_reference_equals_the_op():
    """sgn.sparse.reference's form (the torch backend's) against the kernel: forward (with the
    running statistics) and backward."""
    x, grad = draw(1000, 32, torch.float64, seed=5)
    w, b = torch.rand(32, dtype=torch.float64) + 0.5, torch.randn(32, dtype=torch.float64)
    for training in (True, False):
        for relu in (True, False):
            rm, rv = torch.randn(32, dtype=torch.float64), torch.rand(32, dtype=torch.float64) + 0.5
            rm2, rv2 = rm.clone(), rv.clone()
            out = torch.ops.sgn.batch_norm_relu(x, w, b, rm, rv, training, 0.1, 1e-3, relu)
            ref = reference.batch_norm_relu(x, w, b, rm2, rv2, training, 0.1, 1e-3, relu)
            for a, r in zip(list(out) + [rm, rv], list(ref) + [rm2, rv2]):
                torch.testing.assert_close(a, r, rtol=1e-12, atol=1e-12)
            y, mean, invstd = out
            for need in ((True, True), (True, False), (False, True)):
                got = torch.ops.sgn.batch_norm_relu_backward(grad, x, y, w, mean, invstd, training, relu, *need)
                want = reference.batch_norm_relu_backward(grad, x, y, w, mean, invstd, training, relu, *need)
                for a, r in zip(got, want):
                    torch.testing.assert_close(a, r, rtol=1e-10, atol=1e-10)


def test_same_bits_for_any_thread_count():
    """Chunks of a size fixed by C alone, merged in order: the statistics, the running buffers, the
    output and every gradient are the same bits at one and two threads (torch's BatchNorm weight
    gradient is not)."""
    x, grad = draw(40000, 16, torch.float32, seed=1)
    prev = torch.get_num_threads()
    runs = []
    try:
        for threads in (1, 2, 1):
            torch.set_num_threads(threads)
            bn, twin = make_pair(16, torch.float32)
            runs.append(run_both(bn, twin, x, grad, True)[0])
    finally:
        torch.set_num_threads(prev)
    for run in runs[1:]:
        for a, b in zip(run[:2], runs[0][:2]):
            assert torch.equal(a, b)
        for a, b in zip(run[2] + run[3], runs[0][2] + runs[0][3]):
            assert torch.equal(a, b)


CAP_RUN = """
import torch
from torch import nn
from sgn.sparse import batch_norm as B
torch.manual_seed(0)
x = (torch.randn(5000, 48) * 3 + 1).requires_grad_()
bn = nn.BatchNorm1d(48, eps=1e-3, momentum=0.01)
with torch.no_grad():
    bn.weight.uniform_(0.5, 1.5); bn.bias.normal_()
y = B.batch_norm_module(bn, x, True)
y.backward(torch.randn(5000, 48))
print(torch.cat([y.flatten(), x.grad.flatten(), bn.weight.grad, bn.bias.grad, bn.running_mean,
                 bn.running_var]).detach().double().numpy().tobytes().hex())
"""


def test_same_bits_at_avx2_and_avx512():
    """ATEN_CPU_CAPABILITY picks the kernels' instruction set; the per-channel sums run in row
    order at any vector width, so AVX2 and AVX-512 give the same bits (the unvectorised kernels
    round their multiply-adds separately: float32 noise)."""
    runs = {}
    for cap in (None, "avx2", "default"):
        env = {k: v for k, v in os.environ.items() if k != "ATEN_CPU_CAPABILITY"}
        if cap:
            env["ATEN_CPU_CAPABILITY"] = cap
        proc = subprocess.run([sys.executable, "-c", CAP_RUN], env=env, cwd=REPO, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        runs[cap] = torch.frombuffer(bytearray.fromhex(proc.stdout.strip()), dtype=torch.float64)
    assert torch.equal(runs["avx2"], runs[None])
    err = float((runs["default"] - runs[None]).abs().max() / runs[None].abs().max())
    assert err < 1e-5


def test_falls_back_to_the_modules_where_it_does_not_apply():
    bn = nn.BatchNorm1d(8)
    x = torch.randn(10, 8)
    assert B.fuses(bn, x)
    assert not B.fuses(bn.eval(), x)         # eval mode: torch's modules (an exported graph's bits)
    bn.train()
    assert not B.fuses(bn, x[:1])            # one row: torch's own "more than 1 value" error
    assert not B.fuses(bn, x.half())         # half precision
    assert not B.fuses(bn, x.double())       # dtypes that differ from the module's
    assert not B.fuses(nn.BatchNorm2d(8), x)
    assert not B.fuses(type("MyBN", (nn.BatchNorm1d,), {})(8), x)  # a subclass may change forward
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert not B.fuses(bn, x)
    handle = bn.register_forward_hook(lambda *a: None)
    assert not B.fuses(bn, x)
    handle.remove()
    relu = nn.ReLU()
    assert B.fuses_relu(relu) and B.fuses_relu(nn.ReLU(inplace=True))
    assert not B.fuses_relu(nn.LeakyReLU()) and not B.fuses_relu(None)
    handle = relu.register_forward_pre_hook(lambda *a: None)
    assert not B.fuses_relu(relu)
    handle.remove()
    try:
        B.set_enabled(False)
        assert not B.fuses(bn, x)
    finally:
        B.set_enabled(True)
    prev = ops.get_backend()
    try:
        ops.set_backend("torch")
        assert not B.fuses(bn, x)
    finally:
        ops.set_backend(prev)


def test_nan_as_torch():
    """A NaN stays NaN through the ReLU (torch's relu keeps it) and passes its gradient, as
    torch's threshold_backward passes it (zero only where the output is <= 0)."""
    x = torch.randn(20, 4, dtype=torch.float64)
    x[3, 1] = float("nan")
    bn, twin = make_pair(4, torch.float64)
    bn.eval(), twin.eval()
    grad = torch.randn(20, 4, dtype=torch.float64)
    ours, theirs = run_both(bn, twin, x, grad, True)
    torch.testing.assert_close(ours[0], theirs[0], equal_nan=True)
    torch.testing.assert_close(ours[1], theirs[1], equal_nan=True)


@pytest.mark.parametrize("change,match", [
    (lambda a: (a[0].t(),) + a[1:], "x .*contiguous"),
    (lambda a: (a[0][:, :, None],) + a[1:], "x .*2 dims"),
    (lambda a: (a[0].half(),) + a[1:], "float32 or float64"),
    (lambda a: a[:1] + (a[1][:3],) + a[2:], "weight must be \\[8\\]"),
    (lambda a: a[:1] + (a[1].double(),) + a[2:], "weight is Double but x is Float"),
    (lambda a: a[:1] + (a[1], None) + a[3:], "weight and bias together"),
    (lambda a: a[:3] + (None, None, False) + a[6:], "eval mode needs running_mean"),
])
def test_errors_name_the_argument(change, match):
    args = (torch.randn(10, 8), torch.ones(8), torch.zeros(8), torch.zeros(8), torch.ones(8), True, 0.1, 1e-3, True)
    with pytest.raises(RuntimeError, match=match):
        torch.ops.sgn.batch_norm_relu(*change(args))


def test_backward_errors_name_the_argument():
    x = torch.randn(10, 8)
    with pytest.raises(RuntimeError, match="grad is \\[10, 4\\] but x is \\[10, 8\\]"):
        torch.ops.sgn.batch_norm_relu_backward(torch.randn(10, 4), x, x, None, torch.zeros(8), torch.ones(8), True,
                                               True, True, True)
    with pytest.raises(RuntimeError, match="invstd must be \\[8\\]"):
        torch.ops.sgn.batch_norm_relu_backward(x, x, x, None, torch.zeros(8), torch.ones(7), True, True, True, True)
