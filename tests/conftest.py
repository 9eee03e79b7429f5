"""What every test shares: one intra-op thread (helpers that are not fixtures: tests.helpers)."""

from __future__ import annotations

import os

import torch

# The test tensors are small and the test machines small and shared: one thread is as fast,
# and on a runner with more busy threads than cores a 2-thread pool stalls at every barrier
# (20x slower measured). An explicit OMP_NUM_THREADS wins.
if "OMP_NUM_THREADS" not in os.environ:
    torch.set_num_threads(1)
