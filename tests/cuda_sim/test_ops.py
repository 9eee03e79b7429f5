"""Every CUDA op, run in the simulation (torch.ops.sgn_sim: the real csrc/**/*_cuda.cu on the
host), against the CPU op (torch.ops.sgn, sgn._C): maps and index outputs exactly, hash tables by
contents and lookups, values to float tolerance (bit-exact where both devices run the same
element code), error messages equal. Every case runs in every launch mode of sim.MODES (two
shuffled orders, in order, reversed, a grid capped at two blocks, two host threads) and must
give the same bits in all of them."""

from __future__ import annotations

import pytest
import torch

import sgn.sparse as sp
from tests.cuda_sim import sim
from tests.helpers import SUBM_MAP_CASES, random_sparse

CPU, GPU = sim.cpu_ops, sim.gpu_ops  # functions: the namespaces exist once the session fixture loaded them


def bits(t):
    """A tensor as its bit pattern, so NaNs compare equal to themselves."""
    if t.is_floating_point():
        return t.contiguous().view({2: torch.int16, 4: torch.int32, 8: torch.int64}[t.element_size()])
    return t


def identical(a, b) -> bool:
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(identical(u, v) for u, v in zip(a, b))
    return a.dtype == b.dtype and a.shape == b.shape and torch.equal(bits(a), bits(b))


def same_in_every_mode(fn, canonical=lambda r: r, modes=sim.MODES):
    """fn()'s result, after checking it is identical (after canonical()) in every launch mode."""
    results = sim.in_every_mode(fn, modes)
    ref = canonical(results[0])
    for mode, r in zip(modes[1:], results[1:]):
        assert identical(canonical(r), ref), f"the result differs under launch mode {mode}"
    return results[0]


def same_error(cpu_call, gpu_call) -> str:
    """Both calls raise; the messages are equal. Returns the message."""
    with pytest.raises(RuntimeError) as cpu_err:
        cpu_call()
    with pytest.raises(RuntimeError) as gpu_err:
        gpu_call()
    assert sim.reset_device() == "", "the error came from a device-side assert"
    c, g = str(cpu_err.value).splitlines()[0], str(gpu_err.value).splitlines()[0]
    assert c == g
    return c


def draw_coords(n, shape, batch, seed, unique=True):
    g = torch.Generator().manual_seed(seed)
    c = torch.stack([torch.randint(0, batch, (n,), generator=g)] +
                    [torch.randint(0, s, (n,), generator=g) for s in shape], 1).int()
    if unique:
        c = torch.unique(c, dim=0)
        c = c[torch.randperm(c.shape[0], generator=g)]
    return c.contiguous()


# ---------------------------------------------------------------- hash tables, unique_coords

def table_contents(table):
    keys, vals = table
    occupied = keys != -1
    k, v = keys[occupied], vals[occupied]
    order = k.argsort()
    assert (vals[~occupied] == -1).all()
    return k[order], v[order]


@pytest.mark.parametrize("n,capacity", [(0, 0), (1, 0), (1000, 0), (5000, 0), (1000, 1024), (255, 256)])
def test_hash_build_has_the_cpu_tables_contents_and_lookups(n, capacity):
    g = torch.Generator().manual_seed(n)
    keys = torch.randperm(50 * n + 10, generator=g)[:n].long()
    gpu = same_in_every_mode(lambda: GPU().hash_build(keys, capacity), table_contents)
    cpu = CPU().hash_build(keys, capacity)
    assert gpu[0].shape == cpu[0].shape
    assert identical(table_contents(gpu), table_contents(cpu))
    queries = torch.cat([keys, torch.randint(0, 60 * n + 10, (500,), generator=g), torch.tensor([-1, -7])])
    found = same_in_every_mode(lambda: GPU().hash_query(*gpu, queries))
    assert identical(found, CPU().hash_query(*cpu, queries))
    assert identical(CPU().hash_query(*gpu, queries), found)  # a table either device can read
    expect = torch.full((queries.numel(),), -1, dtype=torch.int32)
    pos = {int(k): i for i, k in enumerate(keys)}
    for i, q in enumerate(queries.tolist()):
        expect[i] = pos.get(q, -1)
    assert identical(found, expect)


@pytest.mark.parametrize("keys,capacity", [([7, 3, 7, 3], 0), ([1, -2], 0), ([1, 2, 3], 12), ([1, 2, 3], 2)])
def test_hash_build_errors_are_the_cpus(keys, capacity):
    k = torch.tensor(keys, dtype=torch.long)
    same_error(lambda: CPU().hash_build(k, capacity), lambda: GPU().hash_build(k, capacity))


@pytest.mark.parametrize("n,shape,batch", [(1, (1, 1, 1), 1), (3000, (8, 8, 4), 2), (20000, (60, 60, 10), 3),
                                           (500, (3, 200, 2), 1)])
def test_unique_coords_equals_the_cpus(n, shape, batch):
    coords = draw_coords(n, shape, batch, seed=n, unique=False)  # repeats, unsorted
    gpu = same_in_every_mode(lambda: GPU().unique_coords(coords))
    assert identical(gpu, CPU().unique_coords(coords))


def test_unique_coords_edge_cases_and_errors():
    empty = torch.empty(0, 4, dtype=torch.int32)
    assert identical(GPU().unique_coords(empty), CPU().unique_coords(empty))
    bad = torch.tensor([[0, 1, 2, 3], [0, 1, -2, 3]], dtype=torch.int32)
    same_error(lambda: CPU().unique_coords(bad), lambda: GPU().unique_coords(bad))
    same_error(lambda: CPU().unique_coords(bad[:, :3].contiguous()), lambda: GPU().unique_coords(bad[:, :3].contiguous()))


# ---------------------------------------------------------------- kernel maps

MAP_CASES = SUBM_MAP_CASES + [(1, (5, 5, 5), 0.4, [1, 1, 1], [1, 1, 1])]


@pytest.mark.parametrize("case", MAP_CASES, ids=str)
def test_subm_map_equals_the_cpus_exactly(case):
    b, shape, density, ks, dil = case
    _, _, x = random_sparse(b, shape, 1, density, seed=len(ks) + b)
    coords = x.coords[torch.randperm(x.num_sites, generator=torch.Generator().manual_seed(1))].contiguous()
    gpu = same_in_every_mode(lambda: GPU().subm_map(coords, list(shape), b, ks, dil))
    assert identical(gpu, CPU().subm_map(coords, list(shape), b, ks, dil))


CONV_MAP_CASES = [([3, 3, 3], [2, 2, 2], [1, 1, 1], [1, 1, 1]), ([2, 2, 2], [2, 2, 2], [0, 0, 0], [1, 1, 1]),
                  ([1, 3, 3], [1, 2, 2], [0, 1, 1], [1, 1, 1]), ([3, 3, 3], [1, 1, 1], [1, 1, 1], [2, 2, 2]),
                  ([4, 1, 2], [3, 1, 2], [2, 0, 1], [1, 1, 2])]


@pytest.mark.parametrize("transposed", [False, True], ids=["strided", "transposed"])
@pytest.mark.parametrize("ks,stride,pad,dil", CONV_MAP_CASES, ids=str)
def test_conv_map_and_its_inverse_equal_the_cpus_exactly(ks, stride, pad, dil, transposed):
    _, _, x = random_sparse(3, (11, 10, 9), 1, 0.2, seed=7)
    coords = x.coords.flip(0).contiguous()
    if transposed:
        out_shape = list(sp.geometry.conv_transpose_output_shape(x.spatial_shape, ks, stride, pad, dil, [0, 0, 0]))
    else:
        out_shape = list(sp.geometry.conv_output_shape(x.spatial_shape, ks, stride, pad, dil))
    args = (list(x.spatial_shape), 3, ks, stride, pad, dil, out_shape, transposed)
    gpu = same_in_every_mode(lambda: GPU().conv_map(coords, *args))
    cpu = CPU().conv_map(coords, *args)
    assert identical(gpu, cpu)
    inv = same_in_every_mode(lambda: GPU().invert_map(gpu[1], x.num_sites))
    assert identical(inv, CPU().invert_map(cpu[1], x.num_sites))


def test_map_edge_cases_and_errors():
    empty = torch.empty(0, 4, dtype=torch.int32)
    assert identical(GPU().subm_map(empty, [4, 4, 4], 1, [3, 3, 3], [1, 1, 1]),
                     CPU().subm_map(empty, [4, 4, 4], 1, [3, 3, 3], [1, 1, 1]))
    conv_args = ([4, 4, 4], 1, [3, 3, 3], [2, 2, 2], [1, 1, 1], [1, 1, 1], [2, 2, 2])
    assert identical(GPU().conv_map(empty, *conv_args), CPU().conv_map(empty, *conv_args))
    dup = torch.tensor([[0, 1, 1, 1], [0, 2, 2, 2], [0, 1, 1, 1]], dtype=torch.int32)
    msg = same_error(lambda: CPU().subm_map(dup, [4, 4, 4], 1, [3, 3, 3], [1, 1, 1]),
                     lambda: GPU().subm_map(dup, [4, 4, 4], 1, [3, 3, 3], [1, 1, 1]))
    assert "duplicate coordinate (b, x, y, z) = (0, 1, 1, 1) in coords rows 0 and 2" in msg
    same_error(lambda: CPU().conv_map(dup, *conv_args), lambda: GPU().conv_map(dup, *conv_args))
    ok = dup[:2].contiguous()
    same_error(lambda: CPU().subm_map(ok, [4, 4, 4], 1, [2, 3, 3], [1, 1, 1]),
               lambda: GPU().subm_map(ok, [4, 4, 4], 1, [2, 3, 3], [1, 1, 1]))
    nbr = torch.tensor([[0, -1], [2, 1], [-1, 3]], dtype=torch.int32)
    assert identical(GPU().invert_map(nbr, 4), CPU().invert_map(nbr, 4))
    msg = same_error(lambda: CPU().invert_map(nbr, 3), lambda: GPU().invert_map(nbr, 3))
    assert "3" in msg


# ---------------------------------------------------------------- convolution

def conv_case(cin, cout, kernel, dtype, seed, batch=2, shape=(10, 9, 7), density=0.25):
    _, _, x = random_sparse(batch, shape, cin, density, seed=seed, dtype=torch.float64)
    k = list(sp.geometry.triple(kernel, "k"))
    nbr = CPU().subm_map(x.coords, list(x.spatial_shape), batch, k, [1, 1, 1])
    K = nbr.shape[1]
    g = torch.Generator().manual_seed(seed)
    w = torch.randn(K, cin, cout, generator=g, dtype=torch.float64) / (K * cin) ** 0.5
    b = torch.randn(cout, generator=g, dtype=torch.float64)
    go = torch.randn(x.num_sites, cout, generator=g, dtype=torch.float64)
    return [t.to(dtype) for t in (x.features, w, b, go)] + [nbr]


# cin, cout, kernel, CUDA algo (0 auto, 1 im2col GEMM, 2 fused, 6 implicit GEMM) and the CPU algo
# running the same element code on the host (3 fused, 4 im2col): the implicit GEMM's FMA kernels
# sum in the fused kernel's order, so algo 3 is their host twin too
CONV_CASES = [(16, 16, 3, 2, 3), (16, 16, 3, 1, 4), (8, 24, (1, 1, 3), 2, 3), (33, 32, 3, 1, 4),
              (64, 32, (3, 1, 1), 2, 3), (40, 48, 1, 0, 4), (3, 5, 5, 0, 3), (16, 16, 3, 0, 3),
              (40, 24, 3, 6, 3), (8, 24, (1, 1, 3), 6, 3), (32, 16, (3, 3, 1), 6, 3), (20, 70, 3, 6, 3)]
DTYPES = (torch.float32, torch.float64, torch.bfloat16)
# the block-level kernels cost the simulation most: each of their cases runs in three modes (a
# shuffled order, a grid of two blocks, two host threads), float64 for one shape
IMPLICIT_MODES = [sim.MODES[0], sim.MODES[4], sim.MODES[5]]
CONV_PARAMS = [(*case, dt) for case in CONV_CASES for dt in DTYPES
               if not (case[3] == 6 and dt == torch.float64 and case[:2] != (40, 24))]


def implicit_path(cin, cout, kernel, algo) -> bool:
    """Whether the CUDA conv takes the implicit GEMM (csrc/conv/implicit_gemm.h: cuda_conv_path;
    the cases have more rows than the tests' row threshold, conftest.py)."""
    k = sp.geometry.triple(kernel, "k")
    return algo == 6 or (algo == 0 and min(cin, cout) >= 8 and k != (1, 1, 1))


@pytest.mark.parametrize("cin,cout,bn", [(16, 16, 16), (48, 40, 64)])
def test_auto_keeps_small_float32_convs_on_the_fused_kernel(monkeypatch, cin, cout, bn):
    """Below SGN_CUDA_IMPLICIT_MIN_ROWS rows auto keeps float32 on the fused kernel, whatever the
    width (a few FMA tiles would leave a GPU idle); from it on, the implicit GEMM."""
    x, w, b, go, nbr = conv_case(cin, cout, 3, torch.float32, seed=2, shape=(6, 6, 5))
    for rows, kernel in ((nbr.shape[0] + 1, "sgn::fused_forward_kernel<float>"),
                         (nbr.shape[0], f"sgn::implicit_forward_fma_kernel<float, {bn}>")):
        monkeypatch.setenv("SGN_CUDA_IMPLICIT_MIN_ROWS", str(rows))
        sim.reset_counts()
        GPU().conv_forward(x, w, b, nbr, 13)
        assert sim.sites()[kernel] == 1


@pytest.mark.parametrize("cin,cout,kernel,algo,host_algo,dtype", CONV_PARAMS, ids=str)
def test_conv_and_its_gradients_equal_the_cpus(cin, cout, kernel, algo, host_algo, dtype):
    x, w, b, go, nbr = conv_case(cin, cout, kernel, dtype, seed=cin + cout)
    K = nbr.shape[1]
    wt = w.transpose(1, 2).contiguous()
    implicit = implicit_path(cin, cout, kernel, algo)
    modes = IMPLICIT_MODES if implicit else sim.MODES
    out = same_in_every_mode(lambda: GPU().conv_forward(x, w, b, nbr, K // 2, algo), modes=modes)
    gx = same_in_every_mode(lambda: GPU().conv_forward(go, wt, None, nbr, K // 2, algo, True), modes=modes)
    gw = same_in_every_mode(lambda: GPU().conv_weight_grad(x, go, nbr, K // 2, algo), modes=modes)
    if not (dtype == torch.bfloat16 and implicit):  # tensor cores add in their own order
        # the same element code (or the same order of the same sums) on the host gives the same bits
        assert identical(out, CPU().conv_forward(x, w, b, nbr, K // 2, host_algo))
        assert identical(gx, CPU().conv_forward(go, wt, None, nbr, K // 2, host_algo, True))
        assert identical(gw, CPU().conv_weight_grad(x, go, nbr, K // 2, host_algo))
    # and the CPU's own kernels agree to float tolerance
    tol = {torch.float64: 1e-12, torch.float32: 2e-5, torch.bfloat16: 3e-2}[dtype]
    close = lambda a, e: torch.testing.assert_close(a.double(), e.double(), rtol=tol, atol=tol * (1 + e.abs().max().item()))  # noqa: E731
    close(out, CPU().conv_forward(x, w, b, nbr, K // 2))
    close(gx, CPU().conv_forward(go, wt, None, nbr, K // 2, 0, True))
    close(gw, CPU().conv_weight_grad(x, go, nbr, K // 2))


@pytest.mark.parametrize("cin,cout,algo", [(16, 16, 2), (48, 40, 1), (40, 24, 6)], ids=["fused", "gemm", "implicit"])
def test_float16_convs_equal_the_cpus_float32_on_the_same_values(cin, cout, algo):
    """The CPU has no float16 kernels: the GPU's half conv accumulates in float32 over the same
    half values, so it is the CPU's float32 result rounded once, to half tolerance."""
    x, w, b, go, nbr = conv_case(cin, cout, 3, torch.float16, seed=5)
    modes = IMPLICIT_MODES if algo == 6 else sim.MODES
    out = same_in_every_mode(lambda: GPU().conv_forward(x, w, b, nbr, 13, algo), modes=modes)
    gw = same_in_every_mode(lambda: GPU().conv_weight_grad(x, go, nbr, 13, algo), modes=modes)
    assert out.dtype == gw.dtype == torch.float16
    ref = CPU().conv_forward(x.float(), w.float(), b.float(), nbr, 13)
    torch.testing.assert_close(out.float(), ref, rtol=2e-3, atol=2e-3)
    ref_gw = CPU().conv_weight_grad(x.float(), go.float(), nbr, 13)
    torch.testing.assert_close(gw.float(), ref_gw, rtol=2e-3, atol=2e-3 * (1 + ref_gw.abs().max().item()))


@pytest.fixture
def allow_tf32():
    was = torch.backends.cuda.matmul.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = True
    yield
    torch.backends.cuda.matmul.allow_tf32 = was


@pytest.mark.parametrize("cin,cout", [(40, 24)])
def test_float32_convs_on_tf32_tensor_cores_when_allowed(cin, cout, allow_tf32):
    """With torch.backends.cuda.matmul.allow_tf32 the implicit GEMM multiplies float32 on tf32
    tensor cores (10-bit mantissas, float32 sums): within tf32's tolerance of the CPU, and no
    longer the FMA kernels' exact sums."""
    x, w, b, go, nbr = conv_case(cin, cout, 3, torch.float32, seed=6)
    sim.reset_counts()
    out = same_in_every_mode(lambda: GPU().conv_forward(x, w, b, nbr, 13, 6), modes=IMPLICIT_MODES)
    gw = same_in_every_mode(lambda: GPU().conv_weight_grad(x, go, nbr, 13, 6), modes=IMPLICIT_MODES)
    launched = [name for name, n in sim.sites().items() if n and "implicit" in name]
    assert all("mma" in name or "sum_partials" in name for name in launched), launched
    ref, ref_gw = CPU().conv_forward(x, w, b, nbr, 13), CPU().conv_weight_grad(x, go, nbr, 13)
    torch.testing.assert_close(out, ref, rtol=3e-3, atol=3e-3 * (1 + ref.abs().max().item()))
    torch.testing.assert_close(gw, ref_gw, rtol=3e-3, atol=3e-3 * (1 + ref_gw.abs().max().item()))
    assert not identical(out, CPU().conv_forward(x, w, b, nbr, 13, 3))


@pytest.mark.parametrize("cin,cout,kernel,dtype,kernel_name", [
    (16, 16, 3, torch.float32, "implicit_forward_fma_kernel<float, 16>"),
    (16, 40, 3, torch.float64, "implicit_forward_fma_kernel<double, 64>"),
    (16, 32, 3, torch.bfloat16, "implicit_forward_mma_kernel<c10::BFloat16, 32>"),
    (4, 16, 3, torch.float32, "fused_forward_kernel<float>"),      # too narrow for tiles
    (40, 48, 1, torch.float32, "gather_kernel"),                  # 1x1x1: one GEMM (no gather: none runs)
])
def test_auto_picks_the_documented_path(cin, cout, kernel, dtype, kernel_name):
    x, w, b, go, nbr = conv_case(cin, cout, kernel, dtype, seed=3, shape=(6, 6, 5))
    sim.reset_counts()
    GPU().conv_forward(x, w, b, nbr, nbr.shape[1] // 2)
    ran = {name for name, n in sim.sites().items() if n}
    if kernel_name == "gather_kernel":
        assert not any("fused" in r or "implicit" in r or "gather" in r for r in ran), ran
    else:
        assert f"sgn::{kernel_name}" in ran, ran


def test_implicit_weight_gradient_over_many_chunks():
    """Rows over three 512-row chunks of float partials, summed in chunk order: the fused kernel's
    partials bit for bit."""
    x, w, b, go, nbr = conv_case(8, 8, 3, torch.float32, seed=9, shape=(14, 14, 12), density=0.35)
    assert x.shape[0] > 2 * 512
    gw = same_in_every_mode(lambda: GPU().conv_weight_grad(x, go, nbr, 13, 6), modes=IMPLICIT_MODES)
    assert identical(gw, CPU().conv_weight_grad(x, go, nbr, 13, 3))


def test_fused_weight_gradient_over_many_chunks():
    """More rows than a few 512-row chunks: the partials per chunk are summed in chunk order."""
    x, w, b, go, nbr = conv_case(8, 8, 3, torch.float32, seed=8, shape=(24, 24, 16), density=0.5)
    assert x.shape[0] > 4 * 512
    gw = same_in_every_mode(lambda: GPU().conv_weight_grad(x, go, nbr, 13, 2))
    assert identical(gw, CPU().conv_weight_grad(x, go, nbr, 13, 3))


def test_strided_conv_on_its_map_and_transpose():
    x, w, b, go, _ = conv_case(6, 7, 3, torch.float64, seed=4, batch=3, shape=(9, 8, 7))
    _, _, xs = random_sparse(3, (9, 8, 7), 6, 0.25, seed=4)
    coords = xs.coords
    out_coords, nbr = CPU().conv_map(coords, [9, 8, 7], 3, [3, 3, 3], [2, 2, 2], [1, 1, 1], [1, 1, 1], [5, 4, 4])
    w27 = torch.randn(27, 6, 7, dtype=torch.float64)
    out = same_in_every_mode(lambda: GPU().conv_forward(xs.features, w27, None, nbr, -1))
    assert identical(out, CPU().conv_forward(xs.features, w27, None, nbr, -1, 3))
    t = CPU().invert_map(nbr, xs.num_sites)
    g = torch.randn(out.shape, dtype=torch.float64)
    wt = w27.transpose(1, 2).contiguous()
    gx = same_in_every_mode(lambda: GPU().conv_forward(g, wt, None, t, -1))
    assert identical(gx, CPU().conv_forward(g, wt, None, t, -1, 3))
    gw = same_in_every_mode(lambda: GPU().conv_weight_grad(xs.features, g, nbr, -1))
    assert identical(gw, CPU().conv_weight_grad(xs.features, g, nbr, -1, 3))


def test_conv_edge_cases():
    x = torch.randn(5, 4)
    no_rows = torch.empty(0, 3, dtype=torch.int32)
    for algo in (0, 1, 2, 6):
        assert identical(GPU().conv_forward(x, torch.randn(3, 4, 6), None, no_rows, -1, algo),
                         CPU().conv_forward(x, torch.randn(3, 4, 6), None, no_rows, -1, 0))
        assert identical(GPU().conv_weight_grad(x, torch.empty(0, 6), no_rows, -1, algo), torch.zeros(3, 4, 6))
    nbr = torch.arange(5, dtype=torch.int32).unsqueeze(1)  # 1x1x1: a plain GEMM on the GEMM path
    w, b = torch.randn(1, 4, 40), torch.randn(40)
    for algo in (0, 1, 2, 6):
        torch.testing.assert_close(GPU().conv_forward(x, w, b, nbr, 0, algo), x @ w[0] + b)
        torch.testing.assert_close(GPU().conv_weight_grad(x, torch.ones(5, 40), nbr, 0, algo),
                                   (x.t() @ torch.ones(5, 40)).unsqueeze(0))


def test_conv_errors_are_the_cpus():
    x, nbr = torch.randn(4, 3), torch.zeros(4, 2, dtype=torch.int32)
    w = torch.randn(2, 3, 5)
    cases = [
        (lambda lib: lib.conv_forward(x, torch.randn(3, 3, 5), None, nbr, -1)),       # offsets
        (lambda lib: lib.conv_forward(x, torch.randn(2, 4, 5), None, nbr, -1)),       # channels
        (lambda lib: lib.conv_forward(x, w, torch.randn(4), nbr, -1)),                # bias
        (lambda lib: lib.conv_forward(x, w.double(), None, nbr, -1)),                 # dtype
        (lambda lib: lib.conv_forward(x, w, None, nbr.long(), -1)),                   # map dtype
        (lambda lib: lib.conv_forward(x, w, None, nbr, 5)),                           # centre
        (lambda lib: lib.conv_weight_grad(x, torch.randn(5, 2), nbr, -1)),            # grad rows
    ]
    for case in cases:
        same_error(lambda: case(CPU()), lambda: case(GPU()))
    with pytest.raises(RuntimeError, match="algo must be 0-4 or 6 \\(implicit GEMM\\) on CUDA"):
        GPU().conv_forward(x, w, None, nbr, -1, 5)
    with pytest.raises(RuntimeError, match="implicit GEMM\\) takes up to 1024 kernel offsets, got 1331"):
        GPU().conv_forward(x, torch.randn(1331, 3, 5), None, torch.zeros(4, 1331, dtype=torch.int32), -1, 6)


# ---------------------------------------------------------------- pooling

@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.bfloat16], ids=str)
@pytest.mark.parametrize("mode", [0, 1], ids=["sum", "max"])
@pytest.mark.parametrize("c", [1, 5, 40])
def test_pool_forward_equals_the_cpus_exactly(mode, c, dtype):
    _, _, x = random_sparse(2, (12, 10, 9), c, 0.3, seed=c, dtype=torch.float64)
    _, nbr = CPU().conv_map(x.coords, [12, 10, 9], 2, [3, 3, 3], [2, 2, 2], [1, 1, 1], [1, 1, 1], [6, 5, 5])
    f = x.features.to(dtype)
    f[::11][: f[1::11].shape[0]] = f[1::11]  # ties
    f[3, 0] = float("nan")
    t = CPU().invert_map(nbr, x.num_sites)  # rows without active offsets too
    for m in (nbr, t):
        g = f if m is nbr else torch.randn(nbr.shape[0], c, dtype=torch.float64).to(dtype)
        gpu = same_in_every_mode(lambda: GPU().pool_forward(g, m, mode))
        assert identical(gpu, CPU().pool_forward(g, m, mode))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.bfloat16], ids=str)
def test_pool_max_backward_equals_the_cpus_exactly(dtype):
    _, _, x = random_sparse(2, (12, 10, 9), 6, 0.3, seed=2, dtype=torch.float64)
    _, nbr = CPU().conv_map(x.coords, [12, 10, 9], 2, [3, 3, 3], [1, 2, 2], [1, 1, 1], [1, 1, 1], [12, 5, 5])
    f = x.features.to(dtype)
    _, arg = CPU().pool_forward(f, nbr, 1)
    g = torch.randn(nbr.shape[0], 6, dtype=torch.float64).to(dtype)
    t = CPU().invert_map(nbr, x.num_sites)
    gpu = same_in_every_mode(lambda: GPU().pool_max_backward(g, arg, t))
    assert identical(gpu, CPU().pool_max_backward(g, arg, t))
    same_error(lambda: CPU().pool_max_backward(g[:-1], arg, t), lambda: GPU().pool_max_backward(g[:-1], arg, t))
    same_error(lambda: CPU().pool_max_backward(g[:3].contiguous(), arg[:3].contiguous(), t),
               lambda: GPU().pool_max_backward(g[:3].contiguous(), arg[:3].contiguous(), t))


def test_float16_pool_is_the_cpus_float32_rounded_once():
    _, _, x = random_sparse(2, (8, 8, 8), 4, 0.4, seed=1, dtype=torch.float64)
    _, nbr = CPU().conv_map(x.coords, [8, 8, 8], 2, [2, 2, 2], [2, 2, 2], [0, 0, 0], [1, 1, 1], [4, 4, 4])
    f = x.features.half()
    for mode in (0, 1):
        out, arg = same_in_every_mode(lambda: GPU().pool_forward(f, nbr, mode))
        ref, ref_arg = CPU().pool_forward(f.float(), nbr, mode)
        assert identical(out, ref.half()) and identical(arg, ref_arg)


def test_pool_errors_are_the_cpus():
    x, nbr = torch.randn(4, 3), torch.tensor([[0, 1], [2, 4]], dtype=torch.int32)
    cases = [(lambda lib: lib.pool_forward(x, nbr, 1)),                      # entry past the rows
             (lambda lib: lib.pool_forward(x, nbr.clamp(max=3), 2)),         # mode
             (lambda lib: lib.pool_forward(x.int(), nbr.clamp(max=3), 0)),   # dtype
             (lambda lib: lib.pool_forward(x[0], nbr.clamp(max=3), 0))]      # shape
    for case in cases:
        same_error(lambda: case(CPU()), lambda: case(GPU()))


# ---------------------------------------------------------------- scatter

def scatter_case(n, c, m, dtype, seed, ties=True, nans=False):
    g = torch.Generator().manual_seed(seed)
    src = torch.randn(n, c, generator=g, dtype=torch.float64)
    if ties and n > 14:
        src[::7] = src[1::7][: src[::7].shape[0]]
    if nans and n > 3 and c > 0:
        src[3, 0] = float("nan")
        src[0, -1] = float("nan")
    index = torch.randint(0, max(m - 2, 1), (n,), generator=g) if m else torch.empty(0, dtype=torch.long)
    return src.to(dtype), index


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.bfloat16], ids=str)
@pytest.mark.parametrize("n,c,m", [(300, 5, 45), (5000, 3, 70), (40, 1, 3), (1, 2, 1), (0, 3, 4), (10, 0, 4),
                                   (20, 3, 0)])
def test_scatter_ops_equal_the_cpus_exactly(n, c, m, dtype):
    src, index = scatter_case(n, c, m, dtype, seed=n + c, nans=True)
    if m == 0:
        src, index = src[:0], index[:0]
    assert identical(same_in_every_mode(lambda: GPU().scatter_sum(src, index, m)), CPU().scatter_sum(src, index, m))
    assert identical(same_in_every_mode(lambda: GPU().scatter_max(src, index, m)), CPU().scatter_max(src, index, m))
    assert identical(same_in_every_mode(lambda: GPU().scatter_count(index, m)), CPU().scatter_count(index, m))


def test_float16_scatters_are_the_cpus_float32_rounded_once():
    src, index = scatter_case(3000, 4, 50, torch.float16, seed=2)
    total = same_in_every_mode(lambda: GPU().scatter_sum(src, index, 50))
    assert identical(total, CPU().scatter_sum(src.float(), index, 50).half())  # float32 sums, one rounding
    values, arg = same_in_every_mode(lambda: GPU().scatter_max(src, index, 50))
    ref_values, ref_arg = CPU().scatter_max(src.float(), index, 50)
    assert identical(values, ref_values.half()) and identical(arg, ref_arg)


def test_scatter_errors_are_the_cpus():
    src = torch.randn(4, 2)
    cases = [(lambda lib: lib.scatter_sum(src, torch.tensor([0, 1, 2]), 3)),
             (lambda lib: lib.scatter_sum(src, torch.tensor([0, 1, 2, 3]).int(), 4)),
             (lambda lib: lib.scatter_max(src, torch.tensor([0, 1, 2, 3]), -1)),
             (lambda lib: lib.scatter_count(torch.tensor([[0, 1]]), 3))]
    for case in cases:
        same_error(lambda: case(CPU()), lambda: case(GPU()))


# ---------------------------------------------------------------- the output head

HEAD_SHAPES = [((1, 4, 5, 3, 16), 20), ((2, 3, 2, 5, 64), 20), ((1, 1, 3, 1, 8), 1), ((2, 5, 1, 2, 13), 7),
               ((1, 2, 3, 4, 24), 40), ((1, 3, 3, 40, 8), 12)]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=str)
@pytest.mark.parametrize("shape,k", HEAD_SHAPES, ids=str)
def test_upsample_head_equals_the_cpus(shape, k, dtype):
    g = torch.Generator().manual_seed(k)
    c = shape[-1]
    x = torch.randn(shape, generator=g, dtype=dtype)
    args = (1 + 0.5 * torch.randn(c, generator=g, dtype=dtype), 0.1 * torch.randn(c, generator=g, dtype=dtype),
            torch.randn(k, c, generator=g, dtype=dtype) / c ** 0.5, torch.randn(k, generator=g, dtype=dtype), 1e-5)
    out = same_in_every_mode(lambda: GPU().upsample_head(x, *args))
    tol = 1e-12 if dtype == torch.float64 else 2e-5
    torch.testing.assert_close(out, CPU().upsample_head(x, *args), rtol=tol, atol=tol)


def test_upsample_head_edge_cases_and_errors():
    x = torch.randn(0, 2, 2, 2, 8)
    args = (torch.ones(8), torch.zeros(8), torch.randn(3, 8), torch.zeros(3), 1e-5)
    assert identical(GPU().upsample_head(x, *args), CPU().upsample_head(x, *args))
    x = torch.randn(1, 2, 2, 2, 8)
    for bad in [(torch.ones(7), *args[1:]), (*args[:2], torch.randn(3, 7), *args[3:]),
                (*args[:3], torch.zeros(4), 1e-5), (args[0].double(), *args[1:])]:
        same_error(lambda: CPU().upsample_head(x, *bad), lambda: GPU().upsample_head(x, *bad))
    same_error(lambda: CPU().upsample_head(x[0], *args), lambda: GPU().upsample_head(x[0], *args))


@pytest.mark.parametrize("n_sites", [60, 0], ids=["sites", "empty"])
def test_no_simulated_op_returns_a_tensor_twice_or_an_input(n_sites):
    from tests.sparse.test_op_schemas import check_no_aliasing_returns, op_cases

    check_no_aliasing_returns(op_cases(n_sites, GPU()))


# ---------------------------------------------------------------- voxelize

VOXEL_CASES = [  # (points, voxel size, range min, grid, point axes, max voxels, max points, empty mean, voxel dtype)
    ("kitti-like", [0.05, 0.05, 0.1], [-3.0, -40.0, 0.0], [40, 1600, 1408], [2, 1, 0], 3000, 5, False, None),
    ("capped-mean", [0.5, 0.4, 0.25], [0.0, -1.0, 0.0], [8, 10, 8], [2, 1, 0], 25, 2, True, None),
    ("float64-to-float32", [0.3, 0.3], [0.0, 0.0], [20, 20], [0, 1], 10000, 3, True, torch.float32),
    ("4d", [1.0, 0.5, 0.5, 0.5], [0.0, 0.0, 0.0, 0.0], [3, 4, 6, 6], [3, 2, 1, 0], 400, 3, False, None),
    ("empty", [0.5, 0.4, 0.25], [0.0, -1.0, 0.0], [8, 10, 8], [2, 1, 0], 25, 2, True, None),
]


@pytest.mark.parametrize("case", VOXEL_CASES, ids=lambda c: c[0])
def test_voxelize_equals_the_cpus_exactly(case):
    from tests.compat.voxel_cases import lidar_scan, small_cloud

    name, *args = case
    if name == "kitti-like":
        pts = lidar_scan(n_beams=16, n_azimuth=800)
    elif name == "float64-to-float32":
        pts = small_cloud(3000, 2, 4, seed=3, dtype=torch.float64)
    elif name == "4d":
        pts = small_cloud(800, 4, 5, seed=4, lo=0.0, hi=3.0)
    else:
        pts = small_cloud(0 if name == "empty" else 1500, 3, 4, seed=2)
    want = CPU().voxelize(pts, *args)
    got = same_in_every_mode(lambda: GPU().voxelize(pts, *args))
    assert identical(got, want)


def test_voxelize_errors_are_the_cpus():
    pts = torch.rand(10, 4)
    same_error(lambda: CPU().voxelize(pts.half(), [1.0], [0.0], [2], [0], 5, 2),
               lambda: GPU().voxelize(pts.half(), [1.0], [0.0], [2], [0], 5, 2))
    same_error(lambda: CPU().voxelize(pts, [0.0], [0.0], [2], [0], 5, 2),
               lambda: GPU().voxelize(pts, [0.0], [0.0], [2], [0], 5, 2))
