"""The ``backend`` fixture: every sparse-op test on each backend and device."""

import pytest
import torch

import sgn.sparse as sp
from sgn.sparse import ops

# (backend, device): every backend test runs on the CPU and, where there is one, on a GPU.
# On CUDA the test's tensors and modules are made there (torch.set_default_device), and
# its oracle (dense conv3d, torch scatter) runs there too.
BACKENDS = [("torch", "cpu")] + ([("cpp", "cpu")] if ops.extension_loaded() else []) + \
    [("torch", "cuda")] + ([("cpp", "cuda")] if ops.extension_loaded() else [])


@pytest.fixture(params=BACKENDS, ids=[f"{b}-{d}" for b, d in BACKENDS])
def backend(request):
    name, device = request.param
    if device == "cuda" and not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    prev = sp.get_backend()
    sp.set_backend(name)
    torch.set_default_device(device)
    try:
        yield name
    finally:
        torch.set_default_device("cpu")
        sp.set_backend(prev)
