import pytest
import torch

import sgn.sparse as sp
from sgn.sparse import ops

BACKENDS = ["torch"] + (["cpp"] if ops.extension_loaded() else [])


@pytest.fixture(params=BACKENDS)
def backend(request):
    prev = sp.get_backend()
    sp.set_backend(request.param)
    yield request.param
    sp.set_backend(prev)


def random_sparse(batch: int, shape, channels: int, density: float, seed: int, dtype=torch.float64):
    """A random dense volume [B, C, X, Y, Z] with ``density`` active sites and its SparseTensor."""
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand((batch,) + tuple(shape), generator=g) < density
    dense = torch.randn((batch, channels) + tuple(shape), generator=g, dtype=dtype) * mask.unsqueeze(1)
    return dense, mask, sp.SparseTensor.from_dense(dense, mask)
