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


def generator(seed: int) -> torch.Generator:
    """A seeded generator on the default device (CUDA inside a cuda backend test)."""
    return torch.Generator(torch.get_default_device()).manual_seed(seed)


def random_sparse(batch: int, shape, channels: int, density: float, seed: int, dtype=torch.float64):
    """A random dense volume [B, C, X, Y, Z] with ``density`` active sites and its SparseTensor."""
    g = generator(seed)
    mask = torch.rand((batch,) + tuple(shape), generator=g) < density
    dense = torch.randn((batch, channels) + tuple(shape), generator=g, dtype=dtype) * mask.unsqueeze(1)
    return dense, mask, sp.SparseTensor.from_dense(dense, mask)
