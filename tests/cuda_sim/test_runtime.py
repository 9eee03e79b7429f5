"""The simulator itself: every (block, thread) of a launch runs once, in the order asked for,
with the builtins a GPU gives; grid-stride loops wrap on a capped grid; CUDA's launch limits,
atomics (values and signatures) and sticky device-side asserts. (Barriers, shared memory, warps
and WMMA: test_block.py.)"""

import subprocess
import sys
import textwrap

import pytest
import torch

from tests.cuda_sim import build, sim

rt = lambda: torch.ops.sgn_sim_rt  # noqa: E731  (the library loads in the session fixture)


@pytest.mark.parametrize("mode", sim.MODES, ids=str)
@pytest.mark.parametrize("n,grid,block", [(1000, 4, 256), (5000, 3, 128), (7, 2, 64), (1, 1, 32)])
def test_every_grid_stride_index_runs_once_with_its_builtins(mode, n, grid, block):
    with sim.running(mode):
        hits, who, order = rt().probe(n, grid, block)
    assert torch.equal(hits, torch.ones(n, dtype=torch.long))
    blocks = min(grid, mode.grid_cap) if mode.grid_cap else grid
    # index i is visited by the thread whose global id is i mod (blocks * block)
    tid = torch.arange(n) % (blocks * block)
    assert torch.equal(who[:, 0].long(), tid // block) and torch.equal(who[:, 1].long(), tid % block)
    ran = order[: blocks * block]
    assert torch.equal(ran.sort().values, torch.arange(blocks * block))  # each thread ran once
    assert (order[blocks * block:] == -1).all()  # blocks beyond the cap never ran


def test_orders_are_what_they_say():
    with sim.running(sim.Mode("in_order")):
        _, _, order = rt().probe(512, 2, 256)
    assert torch.equal(order, torch.arange(512))
    with sim.running(sim.Mode("reversed")):
        _, _, order = rt().probe(512, 2, 256)
    assert torch.equal(order, torch.arange(511, -1, -1))
    shuffled = []
    for seed in (1, 1, 2):
        with sim.running(sim.Mode("shuffled", seed)):
            shuffled.append(rt().probe(512, 2, 256)[2])
    assert torch.equal(shuffled[0], shuffled[1])  # a seed replays its order
    assert not torch.equal(shuffled[0], shuffled[2])
    assert not torch.equal(shuffled[0], torch.arange(512))
    # threads of different blocks interleave (the whole grid is shuffled, not block by block)
    first_to_run = (shuffled[0] < 256).nonzero().squeeze(1)  # thread ids of the first 256 to run
    assert (first_to_run < 256).any() and (first_to_run >= 256).any()


def test_each_launch_of_a_run_gets_its_own_order():
    with sim.running(sim.Mode("shuffled", 5)):
        a = rt().probe(256, 1, 256)[2]
        b = rt().probe(256, 1, 256)[2]
    assert not torch.equal(a, b)


def test_two_host_threads_run_the_grid_concurrently_and_completely():
    with sim.running(sim.Mode("shuffled", 9, host_threads=2)):
        hits, _, order = rt().probe(100_000, 64, 256)
    assert torch.equal(hits, torch.ones(100_000, dtype=torch.long))
    assert torch.equal(order.sort().values, torch.arange(64 * 256))


def _xor_of_bits(n: int) -> int:
    v = 0
    for t in range(n):
        v ^= 1 << (t % 32)
    return v


def _signed(v: int, bits: int) -> int:
    v &= (1 << bits) - 1
    return v - (1 << bits) if v >> (bits - 1) else v


@pytest.mark.parametrize("mode", [sim.Mode("shuffled", 1), sim.Mode("in_order"), sim.Mode("reversed"),
                                  sim.Mode("shuffled", 2, host_threads=2)], ids=str)
def test_atomics_give_cudas_values(mode):
    n = 1000
    with sim.running(mode):
        i32, u32, i64, u64, f32, f64, u16 = rt().atomics(n)
    x = _xor_of_bits(n)
    assert i32[:4].tolist() == [n, -2 * n, -3, n - 1]
    assert 1 <= i32[4] <= n and 0 <= i32[5] < n
    assert i32[6:].tolist() == [0, -1, _signed(x, 32)]
    assert u32[:6].tolist() == [_signed(3 * n, 32), _signed(-n, 32), n % 7, (-n) % 7, 10, n - 1]
    assert 1 <= u32[6] <= n and 0 <= u32[7] < n
    assert i64.tolist() == [-5, (n - 1) << 33, 0xFFFFFFFF, _signed(0xFFFFFFFF << 32, 64), x]
    assert u64[0] == n << 33 and 1 <= u64[1] <= n and 0 <= u64[2] < n
    assert u64[3:].tolist() == [7, n - 1, _signed(0xFFFFFFFF << 32, 64), 0xFFFFFFFF, x]
    assert f32.tolist() == [0.5 * n, 2.0] and f64.tolist() == [0.25 * n]
    assert 1 <= u16[0] <= n
    if mode.order == "in_order":  # the first thread to run wins a compare-and-swap
        assert (i32[4], u32[6], u64[1], u16[0]) == (1, 1, 1, 1)
    if mode.order == "reversed":
        assert (i32[4], u32[6], u64[1], u16[0]) == (n, n, n, n)


def test_launch_limits_are_cudas():
    rt().launch_with([1, 1, 1], [1024, 1, 1], 0)
    rt().launch_with([1, 1, 1], [32, 32, 1], 48 * 1024)
    rt().launch_with([1, 65535, 1], [1, 1, 1], 0)  # (not 65535 blocks of 1024 fibers: 67 M thread starts)
    for grid, block, shared, what in [([1, 1, 1], [1025, 1, 1], 0, "block 1025x1x1"),
                                      ([1, 1, 1], [32, 32, 2], 0, "block 32x32x2"),
                                      ([1, 1, 1], [1, 1, 65], 0, "block 1x1x65"),
                                      ([0, 1, 1], [32, 1, 1], 0, "grid 0x1x1"),
                                      ([1, 65536, 1], [32, 1, 1], 0, "grid 1x65536x1"),
                                      ([1, 1, 1], [32, 1, 1], 48 * 1024 + 1, "shared memory 49153")]:
        with pytest.raises(RuntimeError, match=what):
            rt().launch_with(grid, block, shared)
    rt().launch_with([1, 1, 1], [32, 1, 1], 0)  # a launch error does not stick


def test_a_device_side_assert_sticks_until_the_device_is_reset():
    with pytest.raises(RuntimeError, match=r"device-side assert triggered: .*runtime.cpp:\d+: .*"
                                           r"Assertion `bad < 0` failed\. in trap_kernel"):
        rt().trap(1)
    with pytest.raises(RuntimeError, match="device-side assert triggered"):  # as a poisoned CUDA context
        rt().probe(10, 1, 32)
    assert "bad < 0" in sim.reset_device()
    rt().probe(10, 1, 32)
    rt().trap(-1)  # the assert holds: nothing happens


def test_launch_counts_name_each_kernel_instantiation():
    sim.reset_counts()
    rt().probe(10, 1, 32)
    rt().probe(10, 1, 32)
    counts = sim.sites()
    assert counts["probe_kernel"] == 2 and counts["trap_kernel"] == 0
    assert "sgn::fused_forward_kernel<c10::Half>" in counts  # registered at load, launched or not


SHIM_SNIPPET = """
#include "cuda_sim.h"
#include <cstdint>
__global__ void k(int64_t* p, unsigned long long* q, float* f) {{
  {body};
}}
"""


def _compiles(body: str) -> tuple[bool, str]:
    src = SHIM_SNIPPET.format(body=body)
    proc = subprocess.run(["c++", "-std=c++17", "-fsyntax-only", f"-I{build.SHIM}", "-x", "c++", "-"],
                          input=src, capture_output=True, text=True)
    return proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("body", ["atomicAdd(q, 1ULL)", "atomicCAS(q, 0ULL, 1ULL)", "atomicAdd(f, 1.0f)",
                                  "atomicMin(reinterpret_cast<long long*>(p), (long long)threadIdx.x)",
                                  "atomicAdd(reinterpret_cast<unsigned long long*>(p), 1ULL)", "__syncthreads()",
                                  "*f = __shfl_down_sync(0xffffffffu, 1.0f, 1u)", "*p = __ballot_sync(~0u, *p > 0)",
                                  "*p = __syncthreads_or(*p > 0)", "__syncwarp()"])
def test_calls_cuda_accepts_compile_against_the_shim(body):
    ok, err = _compiles(body)
    assert ok, err


@pytest.mark.parametrize("body,why", [
    ("atomicAdd(p, (int64_t)1)", "invalid conversion|no matching"),  # CUDA has no int64_t (long) overload
    ("atomicCAS(p, (int64_t)0, (int64_t)1)", "invalid conversion|no matching"),
    ("atomicAdd(reinterpret_cast<double*>(p), 1.0f, 2)", "no matching"),
    ("__shared__ float tile[32]", "plain __shared__"),  # the checked declarations are csrc/common/cuda_block.cuh's
    ("__syncthreads(1)", "no matching|invalid conversion"),
])
def test_what_cuda_rejects_or_the_simulation_cannot_run_does_not_compile(body, why):
    ok, err = _compiles(body)
    assert not ok
    assert any(w in err for w in why.split("|")), err


if sim.SANITIZE:  # the sanitized run (.ci/cuda_sim.sh) only: proof that the instrumentation is live

    @pytest.mark.parametrize("lib", ["sgn_sim", "sgn_sim_cpu"])
    def test_the_sanitizer_catches_a_read_past_a_buffer(lib):
        """The unchecked path (check_map=False) with an entry past the rows: AddressSanitizer stops it."""
        code = textwrap.dedent(f"""
            import torch
            from tests.cuda_sim import sim
            sim.load()
            nbr = torch.tensor([[0], [1], [40000]], dtype=torch.int32)
            torch.ops.{lib}.conv_forward(torch.randn(3, 4), torch.randn(1, 4, 4), None, nbr, -1, 2, False, False)
        """)
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=build.ROOT)
        assert proc.returncode != 0 and "AddressSanitizer" in proc.stderr, proc.stderr[-2000:]
        assert torch.ops.sgn_sim_rt.sanitized()
