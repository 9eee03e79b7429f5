"""The register-blocked float32 conv kernels (algo 5, csrc/conv/blocked_cpu.h), which the CPU
picks for convs too wide for the fused kernels: against dense conv3d in float64, with the
input and weight gradients, random shapes (Cin not a multiple of the block, Cout with a
partial column block), batches, strided maps, empty inputs, and bit-identical results
for any thread count."""

import random

import pytest
import torch
import torch.nn.functional as F

import sgn.sparse as sp
from sgn.sparse import reference
from tests.helpers import at_sites, check_strided_conv_and_transpose, random_sparse

cpp = pytest.importorskip("sgn._C")

BLOCKED = 5


def blocked_available() -> bool:
    try:
        torch.ops.sgn.conv_forward(torch.zeros(1, 1), torch.zeros(1, 1, 16), None,
                                   torch.zeros(1, 1, dtype=torch.int32), 0, BLOCKED)
        return True
    except RuntimeError as exc:  # a CPU without AVX2 + FMA
        assert "algo 5" in str(exc)
        return False


pytestmark = pytest.mark.skipif(not blocked_available(), reason="this CPU has no AVX2 + FMA")


def subm_case(batch, shape, cin, cout, kernel, dil, density, seed):
    dense, mask, x = random_sparse(batch, shape, cin, density, seed=seed)
    k, d = sp.geometry.triple(kernel, "k"), sp.geometry.triple(dil, "d")
    nbr = torch.ops.sgn.subm_map(x.coords, list(x.spatial_shape), batch, list(k), list(d))
    g = torch.Generator().manual_seed(seed)
    w = torch.randn(cout, *k, cin, generator=g, dtype=torch.float64) / (cin * nbr.shape[1]) ** 0.5
    b = torch.randn(cout, generator=g, dtype=torch.float64)
    return dense, x, nbr, k, d, w, b


@pytest.mark.parametrize("trial", range(8))
def test_blocked_conv_matches_dense_conv3d_with_both_gradients(trial):
    rng = random.Random(trial)
    cin = rng.choice([1, 5, 13, 64, 128])
    cout = rng.choice([16, 48, 80, 128, 144])
    kernel = rng.choice([3, (1, 1, 3), (3, 1, 1), (1, 5, 1), 5])
    dil = rng.choice([1, 2])
    batch = rng.randint(1, 3)
    dense, x, nbr, k, d, w, b = subm_case(batch, (9, 8, 7), cin, cout, kernel, dil, 0.35, seed=trial)
    K, centre = nbr.shape[1], nbr.shape[1] // 2
    wk = w.permute(1, 2, 3, 4, 0).reshape(K, cin, cout).contiguous()
    f32 = dict(dtype=torch.float32)
    out = torch.ops.sgn.conv_forward(x.features.to(**f32), wk.to(**f32), b.to(**f32), nbr, centre, BLOCKED)
    ref = F.conv3d(dense, w.permute(0, 4, 1, 2, 3), b, padding=[kk // 2 * dd for kk, dd in zip(k, d)], dilation=d)
    torch.testing.assert_close(out.double(), at_sites(ref, x.coords), rtol=1e-5, atol=1e-5)
    g = torch.randn(out.shape, dtype=torch.float64)
    gw = torch.ops.sgn.conv_weight_grad(x.features.to(**f32), g.to(**f32), nbr, centre, BLOCKED)
    torch.testing.assert_close(gw.double(), reference.conv_weight_grad(x.features, g, nbr, centre),
                               rtol=1e-4, atol=1e-4)
    wt = wk.transpose(1, 2).contiguous()
    if cin % 16 == 0:  # the input gradient is a conv with Cin outputs
        gx = torch.ops.sgn.conv_forward(g.to(**f32), wt.to(**f32), None, nbr, centre, BLOCKED, True)
        gx_ref = reference.conv_forward(g, wt, None, nbr, centre, 0, True)
        torch.testing.assert_close(gx.double(), gx_ref, rtol=1e-5, atol=1e-5)


def test_blocked_conv_on_a_strided_map_and_its_transpose():
    check_strided_conv_and_transpose(BLOCKED, 32, 48, torch.float32, tol=1e-5, wgrad_tol=1e-4)


def test_blocked_conv_is_bit_identical_for_any_thread_count():
    """Several forward tiles, several pair chunks per offset and several of the weight gradient's
    512-row chunks (its 64-pair blocks run across them; one to four sets of offsets for one to
    four threads): each output row and each weight-gradient element has one summation order,
    whatever the threads do."""
    dense, x, nbr, k, d, w, b = subm_case(2, (24, 20, 8), 40, 48, 3, 1, 0.3, seed=7)
    assert nbr.shape[0] > 4 * 512 and int((nbr[:, 0] >= 0).sum()) > 4 * 64
    xf = x.features.float()
    wk = torch.randn(27, 40, 48)
    g = torch.randn(nbr.shape[0], 48)
    prev = torch.get_num_threads()
    results = []
    try:
        for threads in (1, 2, 3, 4):
            torch.set_num_threads(threads)
            results.append((torch.ops.sgn.conv_forward(xf, wk, None, nbr, 13, BLOCKED),
                            torch.ops.sgn.conv_weight_grad(xf, g, nbr, 13, BLOCKED)))
    finally:
        torch.set_num_threads(prev)
    for out, gw in results[1:]:
        assert torch.equal(out, results[0][0]) and torch.equal(gw, results[0][1])
    # few offsets of unequal pair counts: the weight gradient splits the channels instead, into
    # equal shares in multiples of 4 (64 + 64 for 2 threads, 44 + 44 + 40 for 3, 8 x 16 for 8)
    dense, x, nbr, k, d, w, b = subm_case(2, (24, 20, 8), 128, 32, (1, 1, 3), 1, 0.3, seed=8)
    xf, g = x.features.float(), torch.randn(nbr.shape[0], 32)
    grads = []
    try:
        for threads in (1, 2, 3, 8):
            torch.set_num_threads(threads)
            grads.append(torch.ops.sgn.conv_weight_grad(xf, g, nbr, 1, BLOCKED))
    finally:
        torch.set_num_threads(prev)
    assert all(torch.equal(grads[0], gw) for gw in grads[1:])
    torch.testing.assert_close(grads[0].double(), reference.conv_weight_grad(xf.double(), g.double(), nbr, 1),
                               rtol=1e-4, atol=1e-4)


def test_blocked_weight_grad_on_maps_of_growing_and_shrinking_size():
    """The pair lists are not zero-filled (every entry is written): maps one after another, larger
    then smaller, each against the float64 reference."""
    cases = [subm_case(1, (10, 9, 8), 16, 16, 3, 1, 0.2, seed=11), subm_case(2, (20, 18, 8), 16, 16, 3, 1, 0.4, seed=12),
             subm_case(1, (6, 5, 4), 16, 16, 3, 1, 0.3, seed=13)]
    for dense, x, nbr, k, d, w, b in cases:
        g = torch.randn(nbr.shape[0], 16, dtype=torch.float64)
        gw = torch.ops.sgn.conv_weight_grad(x.features.float(), g.float(), nbr, 13, BLOCKED)
        torch.testing.assert_close(gw.double(), reference.conv_weight_grad(x.features, g, nbr, 13), rtol=1e-4,
                                   atol=1e-4)


def test_blocked_conv_with_no_rows_or_no_pairs():
    x, w = torch.randn(5, 8), torch.randn(3, 8, 16)
    empty = torch.zeros(0, 3, dtype=torch.int32)
    assert torch.ops.sgn.conv_forward(x, w, None, empty, -1, BLOCKED).shape == (0, 16)
    assert torch.equal(torch.ops.sgn.conv_weight_grad(x, torch.zeros(0, 16), empty, -1, BLOCKED),
                       torch.zeros(3, 8, 16))
    none = torch.full((4, 3), -1, dtype=torch.int32)  # rows whose neighbours are all inactive
    b = torch.randn(16)
    assert torch.equal(torch.ops.sgn.conv_forward(x, w, b, none, -1, BLOCKED), b.expand(4, 16))
    assert torch.equal(torch.ops.sgn.conv_weight_grad(x, torch.randn(4, 16), none, -1, BLOCKED),
                       torch.zeros(3, 8, 16))


def test_auto_picks_the_blocked_kernels_for_wide_float32_convs():
    dense, x, nbr, k, d, w, b = subm_case(2, (9, 8, 7), 64, 64, 3, 1, 0.3, seed=3)
    xf, wk = x.features.float(), torch.randn(27, 64, 64)
    assert torch.equal(torch.ops.sgn.conv_forward(xf, wk, None, nbr, 13, 0),
                       torch.ops.sgn.conv_forward(xf, wk, None, nbr, 13, BLOCKED))
    g = torch.randn(nbr.shape[0], 64)
    assert torch.equal(torch.ops.sgn.conv_weight_grad(xf, g, nbr, 13, 0),
                       torch.ops.sgn.conv_weight_grad(xf, g, nbr, 13, BLOCKED))


def test_the_blocked_module_path_trains_like_dense_conv3d():
    """SubMConv3d in float32 at 64 channels (algo 0 -> blocked): output and gradients of
    features, weight and bias against dense conv3d in float64."""
    dense, mask, x = random_sparse(2, (8, 7, 6), 64, 0.3, seed=11, dtype=torch.float32)
    conv = sp.SubMConv3d(64, 64, 3)
    feats = x.features.clone().requires_grad_(True)
    y = conv(x.replace_features(feats))
    g = torch.randn(y.features.shape)
    (y.features * g).sum().backward()
    d64 = dense.double().requires_grad_(True)
    w64 = conv.weight.detach().double().permute(0, 4, 1, 2, 3).requires_grad_(True)
    b64 = conv.bias.detach().double().requires_grad_(True)
    ref = F.conv3d(d64, w64, b64, padding=1)
    ref_rows = at_sites(ref, x.coords)
    torch.testing.assert_close(y.features.double(), ref_rows.detach(), rtol=1e-5, atol=1e-5)
    (ref_rows * g.double()).sum().backward()
    torch.testing.assert_close(feats.grad.double(), at_sites(d64.grad, x.coords), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(conv.weight.grad.double(), w64.grad.permute(0, 2, 3, 4, 1), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(conv.bias.grad.double(), b64.grad, rtol=1e-4, atol=1e-4)


def test_blocked_algo_names_what_it_needs():
    x, w = torch.randn(5, 8, dtype=torch.float64), torch.randn(3, 8, 16, dtype=torch.float64)
    nbr = torch.zeros(5, 3, dtype=torch.int32)
    with pytest.raises(RuntimeError, match="algo 5.*float32.*Double"):
        torch.ops.sgn.conv_forward(x, w, None, nbr, -1, BLOCKED)
    with pytest.raises(RuntimeError, match="Cout a multiple of.*Cout 20"):
        torch.ops.sgn.conv_weight_grad(x.float(), torch.randn(5, 20), nbr, -1, BLOCKED)


CAP_RUN = """
import torch, sgn.sparse.ops as o
torch.manual_seed(0)
n, cin, cout, K = 3000, 48, 32, 27
x = torch.randn(n, cin)
w = torch.randn(K, cin, cout) / (cin * K) ** 0.5
nbr = torch.randint(-n // 2, n, (n, K), dtype=torch.int32).clamp_min(-1)
nbr[:, 13] = torch.arange(n, dtype=torch.int32)  # a submanifold map's centre: each row itself
out = torch.ops.sgn.conv_forward(x, w, None, nbr, 13, 0)
gw = torch.ops.sgn.conv_weight_grad(x, out, nbr, 13, 0)
print(o.backend_info()["cpu_kernels"])
print(torch.cat([out.flatten(), gw.flatten()]).double().numpy().tobytes().hex())
"""


def test_aten_cpu_capability_caps_the_cpu_kernels_as_it_caps_atens():
    """ATEN_CPU_CAPABILITY picks sgn's vector kernels too (one setting for ATen and sgn, so that a
    machine can sum as one of another instruction set does: docs/install.md); every choice gives
    the same convs to float32 noise, and the blocked kernels the same bits at either width."""
    import os
    import subprocess
    import sys

    from tests.helpers import REPO

    runs = {}
    for cap in (None, "avx512", "avx2", "default"):
        env = {k: v for k, v in os.environ.items() if k != "ATEN_CPU_CAPABILITY"}
        if cap:
            env["ATEN_CPU_CAPABILITY"] = cap
        proc = subprocess.run([sys.executable, "-c", CAP_RUN], env=env, cwd=REPO, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        kernels, values = proc.stdout.split()
        runs[cap] = (kernels, torch.frombuffer(bytearray.fromhex(values), dtype=torch.float64))
    assert runs[None][0] in ("avx512", "avx2")  # (this file runs only where the blocked kernels do)
    assert runs["avx512"][0] == runs[None][0]  # a cap above the CPU changes nothing
    assert runs["avx2"][0] == "avx2" and runs["default"][0] == "none"
    ref = runs["default"][1]
    for cap, (_, v) in runs.items():
        err = float((v - ref).abs().max() / ref.abs().max())
        assert err < 1e-6, f"ATEN_CPU_CAPABILITY={cap}: {err:.2e} of the scale off the unvectorised kernels"
    assert torch.equal(runs["avx2"][1], runs[None][1])
