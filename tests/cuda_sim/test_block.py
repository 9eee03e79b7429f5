"""The block-level simulation (tests/cuda_sim/block.cpp, shim/mma.h) on its probe kernels
(probes.cpp): barriers every thread must reach, shared memory whose races, out-of-bounds accesses
and unwritten reads end the launch, the warp intrinsics with CUDA's values and rules, and WMMA's
products. Each check runs in every launch mode."""

import pytest
import torch

from tests.cuda_sim import sim

rt = lambda: torch.ops.sgn_sim_rt  # noqa: E731  (the library loads in the session fixture)

MODES = [m for m in sim.MODES if m.grid_cap == 0]  # the probes index blocks directly (no grid-stride loops)


def fails(fn, match: str) -> str:
    """fn() ends its launch with an error matching `match`; returns the message (the device reset)."""
    with pytest.raises(RuntimeError, match=match) as err:
        fn()
    assert sim.reset_device(), "the failure did not stick as a device error does"
    return str(err.value)


@pytest.mark.parametrize("mode", MODES, ids=str)
@pytest.mark.parametrize("threads", [256, 64, 32, 1])
def test_a_tree_reduction_with_its_barriers_is_exact(mode, threads):
    x = torch.randint(-50, 50, (3 * threads + 5,)).float()
    with sim.running(mode):
        out = rt().block_sum(x, threads, 0)
    pad = torch.cat([x, torch.zeros(out.numel() * threads - x.numel())])
    assert torch.equal(out, pad.view(-1, threads).sum(1))


@pytest.mark.parametrize("mode", MODES, ids=str)
@pytest.mark.parametrize("variant", [1, 2], ids=["after-the-stores", "inside-the-tree"])
def test_a_missing_syncthreads_is_a_shared_memory_race(mode, variant):
    """In every order: a read of what another thread wrote (or a write over what another read)
    with no barrier between, or a read before any thread wrote the element."""
    with sim.running(mode):
        msg = fails(lambda: rt().block_sum(torch.ones(512), 256, variant), "shared-memory race|uninitialized shared memory")
    assert "block_sum_kernel" in msg and " s[" in msg


@pytest.mark.parametrize("mode", MODES, ids=str)
@pytest.mark.parametrize("variant,match", [
    (3, "two different barriers|exited without reaching|has exited: a barrier every thread"),  # half skip it
    (4, "has exited: a barrier every thread|exited without reaching"),                          # one returns first
    (5, "two different barriers"),
    (6, "two different barriers|exited without reaching|cannot go on"),                         # one loops twice
])
def test_a_barrier_not_every_thread_reaches_is_reported(mode, variant, match):
    with sim.running(mode):
        fails(lambda: rt().block_sum(torch.ones(256), 128, variant), match)


@pytest.mark.parametrize("mode", MODES, ids=str)
def test_shared_memory_handoffs_need_the_right_barrier(mode):
    with sim.running(mode):
        assert rt().block_handoff(64, 3, 9, 1) == 42   # same warp, __syncwarp()
        assert rt().block_handoff(64, 3, 40, 2) == 42  # two warps, __syncthreads()
        assert rt().block_handoff(64, 3, 3, 0) == 42   # a thread reads its own write
        fails(lambda: rt().block_handoff(64, 3, 9, 0), "race|uninitialized")      # same warp, nothing between
        fails(lambda: rt().block_handoff(64, 3, 40, 1), "race|uninitialized")    # __syncwarp() is not a block barrier
        fails(lambda: rt().block_handoff(64, 3, 40, 3), "shared-memory race")  # the second write and the read
        fails(lambda: rt().block_handoff(64, 3, 40, 4), "uninitialized shared memory")


@pytest.mark.parametrize("mode", MODES, ids=str)
def test_dynamic_shared_memory_is_the_launchs_and_bounded(mode):
    with sim.running(mode):
        out = rt().block_dynamic(96, 0)
        assert torch.equal(out, (torch.arange(96) + 1) % 96)
        fails(lambda: rt().block_dynamic(96, 1), "shared memory out of bounds: thread 0 .* at byte 384")


def expected_warp_ops(threads: int, mask: int, width: int) -> torch.Tensor:
    out = torch.full((threads, 12), -1, dtype=torch.int32)
    for t in range(threads):
        lane, base = t % 32, t - t % 32
        if mask >> lane & 1:
            v = lambda src: 1000 + base + src  # noqa: E731
            if mask == 0xFFFFFFFF:
                out[t, :4] = torch.tensor([v((lane * 7 + 3) % 32), v(lane - 3 if lane >= 3 else lane),
                                           v(lane + 5 if lane + 5 < 32 else lane), v(lane ^ 6)])
            g = lane & ~(width - 1)
            x = lane ^ 6
            out[t, 4:8] = torch.tensor([v(g + (lane * 7 + 3) % width), v(lane - 3 if lane % width >= 3 else lane),
                                        v(lane + 5 if lane % width + 5 < width else lane),
                                        v(x if x & ~(width - 1) == g else lane)])
            ballot = sum(1 << q for q in range(32) if (mask >> q & 1) and q % 3 == 0)
            out[t, 8] = ballot - (1 << 32) if ballot >= 1 << 31 else ballot
            out[t, 9] = 2 * bool(mask >> 4 & 1) + 1
        out[t, 10] = (threads + 3) // 4
        out[t, 11] = 2 + 1
    return out


@pytest.mark.parametrize("mode", MODES, ids=str)
@pytest.mark.parametrize("threads,mask,width", [(64, 0xFFFFFFFF, 8), (64, 0xFFFFFFFF, 32), (48, 0x0000FFFF, 16),
                                                (32, 0x00FF00FF, 8), (32, 0x0000000F, 4)])
def test_warp_intrinsics_give_cudas_values(mode, threads, mask, width):
    with sim.running(mode):
        assert torch.equal(rt().block_warp_ops(threads, mask, width), expected_warp_ops(threads, mask, width))


def test_warp_intrinsics_check_their_masks():
    # a full mask in a warp of 16 threads names lanes that do not exist
    fails(lambda: rt().block_warp_ops(48, 0xFFFFFFFF, 32), "names lanes past the block's last thread")
    # lanes of the mask read a lane outside it
    fails(lambda: rt().block_warp_ops(32, 0x00FF00FF, 16), "which is not in the mask")


def tile(kind, rows, cols, seed):
    g = torch.Generator().manual_seed(seed)
    t = torch.randn(rows, cols, generator=g)
    return {"half": t.half(), "bfloat16": t.bfloat16(), "tf32": t}[kind]


def tf32(t: torch.Tensor) -> torch.Tensor:
    """Round to nearest (ties away) at tf32's 10 mantissa bits, as wmma::__float_to_tf32."""
    bits = t.float().contiguous().view(torch.int32).long()
    bits = ((bits + 0x1000) & 0xFFFFE000) & 0xFFFFFFFF
    return torch.where(bits >= 1 << 31, bits - (1 << 32), bits).int().view(torch.float32)


@pytest.mark.parametrize("mode", MODES[:3], ids=str)
@pytest.mark.parametrize("kind", ["half", "bfloat16", "tf32"])
@pytest.mark.parametrize("a_col,b_col", [(False, False), (True, False), (False, True), (True, True)])
@pytest.mark.parametrize("via_shared", [False, True], ids=["global", "shared"])
def test_wmma_multiplies_as_the_tensor_cores(mode, kind, a_col, b_col, via_shared):
    k = 8 if kind == "tf32" else 16
    a, b, c = tile(kind, 16, k, 1), tile(kind, k, 16, 2), torch.randn(16, 16)
    with sim.running(mode):
        d = rt().block_wmma(kind, a.t().contiguous() if a_col else a, b.t().contiguous() if b_col else b, c,
                            a_col, b_col, via_shared, False, 32)
    ra, rb = (tf32(a), tf32(b)) if kind == "tf32" else (a.float(), b.float())
    expect = c.double() + ra.double() @ rb.double()
    torch.testing.assert_close(d.double(), expect, rtol=1e-6, atol=1e-5)


def test_wmma_catches_a_missing_barrier_and_a_partial_warp():
    a, b, c = tile("half", 16, 16, 1), tile("half", 16, 16, 2), torch.zeros(16, 16)
    fails(lambda: rt().block_wmma("half", a, b, c, False, False, True, True, 32), "race|uninitialized")
    fails(lambda: rt().block_wmma("half", a, b, c, False, False, False, False, 16), "names lanes past")


def test_float_to_tf32_rounds_to_nearest_ties_away():
    for v in [1.0, 1.0 + 2 ** -11, 1.0 + 2 ** -10 + 2 ** -11, -(1.0 + 2 ** -11), 3.14159, 1e-30, float("inf")]:
        assert rt().float_to_tf32(v) == tf32(torch.tensor([v])).item()
    assert rt().float_to_tf32(1.0 + 2 ** -11) == 1.0 + 2 ** -10  # a tie, away from zero


def test_many_blocks_of_barrier_kernels_interleave_within_their_stack_budget():
    """A grid larger than the fibers a host thread keeps alive at once (1024) still completes: new
    blocks wait while open ones finish."""
    x = torch.randint(-50, 50, (200 * 256,)).float()
    rt().peak_fiber_stacks()
    for seed in (3, 4):
        with sim.running(sim.Mode("shuffled", seed)):
            out = rt().block_sum(x, 256, 0)
        assert torch.equal(out, x.view(200, 256).sum(1))
        assert rt().peak_fiber_stacks() <= 1024 + 256  # was: most of the grid's 51200 threads at once
