"""What the CUDA kernels compute, checked on the CPU: the conv's per-element code (algo 3, the
fused kernels) and the im2col GEMM path (algo 4) run on the host against dense conv3d and the
torch backend; the per-op dispatch and the CUDA build's kernel registry."""

import pytest
import torch
import torch.nn.functional as F

import sgn.sparse as sp
from sgn.sparse import ops, reference
from tests.helpers import at_sites, check_strided_conv_and_transpose, random_sparse

cpp = pytest.importorskip("sgn._C")

DEVICE_ALGOS = {3: "fused kernel element code", 4: "im2col + GEMM"}


@pytest.mark.parametrize("algo", sorted(DEVICE_ALGOS), ids=list(DEVICE_ALGOS.values()))
@pytest.mark.parametrize("kernel,cin,cout,dil", [(3, 4, 5, 1), ((1, 1, 3), 16, 16, 1), ((3, 1, 1), 3, 40, 2),
                                                 (1, 40, 33, 1), (5, 2, 3, 1)])
def test_device_conv_code_matches_dense_conv3d_with_gradients(algo, kernel, cin, cout, dil):
    dense, mask, x = random_sparse(2, (8, 7, 6), cin, 0.3, seed=cin * cout)
    k = sp.geometry.triple(kernel, "k")
    d = sp.geometry.triple(dil, "d")
    nbr = torch.ops.sgn.subm_map(x.coords, list(x.spatial_shape), 2, list(k), list(d))
    K, centre = nbr.shape[1], nbr.shape[1] // 2
    w = torch.randn(cout, *k, cin, dtype=torch.float64)
    b = torch.randn(cout, dtype=torch.float64)
    wk = w.permute(1, 2, 3, 4, 0).reshape(K, cin, cout).contiguous()
    out = torch.ops.sgn.conv_forward(x.features, wk, b, nbr, centre, algo)
    ref = F.conv3d(dense, w.permute(0, 4, 1, 2, 3), b, padding=[kk // 2 * dd for kk, dd in zip(k, d)], dilation=d)
    torch.testing.assert_close(out, at_sites(ref, x.coords), rtol=1e-10, atol=1e-10)
    g = torch.randn(out.shape, dtype=torch.float64)
    gw = torch.ops.sgn.conv_weight_grad(x.features, g, nbr, centre, algo)
    torch.testing.assert_close(gw, reference.conv_weight_grad(x.features, g, nbr, centre), rtol=1e-10, atol=1e-10)
    # the input gradient is the forward over the mirrored map with W^T (what autograd runs)
    gx = torch.ops.sgn.conv_forward(g, wk.transpose(1, 2).contiguous(), None, nbr, centre, algo, True)
    gx_ref = reference.conv_forward(g, wk.transpose(1, 2).contiguous(), None, nbr, centre, 0, True)
    torch.testing.assert_close(gx, gx_ref, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("algo", sorted(DEVICE_ALGOS), ids=list(DEVICE_ALGOS.values()))
def test_device_conv_code_on_a_strided_map_and_its_transpose(algo):
    check_strided_conv_and_transpose(algo, 6, 7, torch.float64, tol=1e-10, wgrad_tol=1e-10)


def test_device_weight_gradient_sums_fixed_chunks_of_rows():
    """More rows than a few 512-row chunks: partials per chunk, summed in order (float32)."""
    dense, mask, x = random_sparse(2, (24, 24, 16), 8, 0.5, seed=8, dtype=torch.float32)
    assert x.num_sites > 4 * 512
    nbr = torch.ops.sgn.subm_map(x.coords, list(x.spatial_shape), 2, [3, 3, 3], [1, 1, 1])
    g = torch.randn(x.num_sites, 8)
    ref = reference.conv_weight_grad(x.features.double(), g.double(), nbr, 13)
    for algo in (3, 4):
        got = torch.ops.sgn.conv_weight_grad(x.features, g, nbr, 13, algo)
        torch.testing.assert_close(got.double(), ref, rtol=1e-4, atol=1e-3)
        assert torch.equal(got, torch.ops.sgn.conv_weight_grad(x.features, g, nbr, 13, algo))


def test_device_conv_code_bfloat16_accumulates_in_float32():
    dense, mask, x = random_sparse(1, (10, 10, 8), 16, 0.4, seed=6, dtype=torch.float32)
    nbr = torch.ops.sgn.subm_map(x.coords, list(x.spatial_shape), 1, [3, 3, 3], [1, 1, 1])
    w = torch.randn(27, 16, 16) * 0.2
    ref = reference.conv_forward(x.features, w, None, nbr, 13)
    for algo in (3, 4):
        out = torch.ops.sgn.conv_forward(x.features.bfloat16(), w.bfloat16(), None, nbr, 13, algo)
        assert out.dtype == torch.bfloat16
        torch.testing.assert_close(out.float(), ref, rtol=3e-2, atol=5e-2)


def test_conv_rejects_an_unknown_algo():
    x = torch.randn(3, 2)
    nbr = torch.zeros(3, 1, dtype=torch.int32)
    with pytest.raises(RuntimeError, match="algo must be 0-5"):
        torch.ops.sgn.conv_forward(x, torch.randn(1, 2, 2), None, nbr, -1, 7)


def test_weight_gradient_checks_its_arguments_like_the_forward():
    x, nbr = torch.randn(4, 3), torch.zeros(4, 2, dtype=torch.int32)
    with pytest.raises(RuntimeError, match="grad_out has 5 rows"):
        torch.ops.sgn.conv_weight_grad(x, torch.randn(5, 2), nbr, -1)
    with pytest.raises(RuntimeError, match="dtype"):
        torch.ops.sgn.conv_weight_grad(x, torch.randn(4, 2, dtype=torch.float64), nbr, -1)
    with pytest.raises(RuntimeError, match="nbr must be"):
        torch.ops.sgn.conv_weight_grad(x, torch.randn(4, 2), nbr.long(), -1)
    with pytest.raises(RuntimeError, match="centre offset 5 out of range"):
        torch.ops.sgn.conv_weight_grad(x, torch.randn(4, 2), nbr, 5)


def test_every_op_is_dispatched_per_op_and_device():
    assert ops.missing_kernels("cpu") == []
    built_cuda = bool(torch.ops.sgn.built_with_cuda())
    assert ops.missing_kernels("cuda") == ([] if built_cuda else list(ops.OPS))
    assert ops.missing_kernels("mps") == list(ops.OPS)


def test_an_op_without_a_kernel_falls_back_alone(monkeypatch):
    """Only the op without a kernel for the device runs on the torch backend."""
    calls = []
    monkeypatch.setitem(ops._has_kernel, ("scatter_sum", "cpu"), False)
    real = reference.scatter_sum
    monkeypatch.setattr(reference, "scatter_sum", lambda *a: calls.append("ref") or real(*a))
    monkeypatch.setattr(ops, "scatter_sum", ops._dispatch("scatter_sum"))
    src, idx = torch.randn(5, 2), torch.tensor([0, 1, 0, 2, 1])
    torch.testing.assert_close(ops.scatter_sum(src, idx, 3), real(src, idx, 3))
    assert calls == ["ref"]
    assert ops.has_kernel("scatter_max", "cpu")


@pytest.mark.skipif(not torch.ops.sgn.built_with_cuda(), reason="sgn._C was built without CUDA")
def test_the_cuda_build_registers_a_cuda_kernel_for_every_op():
    for name in ops.OPS:
        assert torch._C._dispatch_has_kernel_for_dispatch_key(f"sgn::{name}", "CUDA"), name


def test_autocast_runs_the_conv_in_the_autocast_dtype():
    dense, mask, x = random_sparse(1, (6, 6, 6), 8, 0.3, seed=1, dtype=torch.float32)
    conv = sp.SubMConv3d(8, 8, 3)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y = conv(x)
    assert y.features.dtype == torch.bfloat16
    y.features.float().sum().backward()
    assert conv.weight.grad.dtype == torch.float32  # the cast is differentiable: fp32 master weights
    torch.testing.assert_close(y.features.float(), conv(x).features, rtol=3e-2, atol=5e-2)
