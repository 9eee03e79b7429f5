"""The CUDA simulation's fixtures: the library is built (incrementally) and loaded once per
session; every test starts on a clean simulated device in the default order."""

import os

import pytest

from tests.cuda_sim import sim

# SGN_CUDA_SIM=0 leaves the simulation out (as it leaves out the sparse tests' simulated cases):
# CI's CPU suite, whose next phase (.ci/cuda_sim.sh) runs all of it under the sanitizers
collect_ignore_glob = ["test_*.py"] if os.environ.get("SGN_CUDA_SIM", "1") == "0" else []


@pytest.fixture(scope="session", autouse=True)
def sim_library():
    sim.load()


@pytest.fixture(autouse=True)
def implicit_gemm_on_small_inputs(monkeypatch):
    """The implicit GEMM's row thresholds (csrc/conv/implicit_gemm.h) at one tile: auto takes it,
    and sorts the rows by offset mask, on the small inputs a simulation can afford."""
    monkeypatch.setenv("SGN_CUDA_IMPLICIT_MIN_ROWS", str(sim.IMPLICIT_ROWS))
    monkeypatch.setenv("SGN_CUDA_IMPLICIT_SORT_ROWS", str(sim.IMPLICIT_ROWS))


@pytest.fixture(autouse=True)
def clean_device(sim_library):
    sim.reset_device()
    sim.configure(sim.Mode())
    yield
    leftover = sim.reset_device()
    sim.configure(sim.Mode())
    assert not leftover, f"a device-side assert was left on the simulated device: {leftover}"
