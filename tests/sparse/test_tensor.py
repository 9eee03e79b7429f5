"""SparseTensor construction, dense round trips and the errors bad input gets."""

import pytest
import torch

import sgn.sparse as sp
from tests.sparse.conftest import random_sparse


def test_dense_round_trip(backend):
    dense, mask, x = random_sparse(3, (5, 6, 4), 3, 0.3, seed=0)
    assert torch.equal(x.dense(), dense)
    assert x.batch_size == 3 and x.spatial_shape == (5, 6, 4) and x.coords.dtype == torch.int32
    y = x.replace_features(x.features * 2)
    assert torch.equal(y.coords, x.coords) and y._cache is x._cache


@pytest.mark.parametrize("kwargs,match", [
    (dict(coords=torch.zeros(2, 4, dtype=torch.int64)), "int32"),
    (dict(coords=torch.zeros(2, 3, dtype=torch.int32)), r"\[N, 4\]"),
    (dict(features=torch.zeros(3, 2)), "3 rows but coords has 2"),
    (dict(features=torch.zeros(2, 2, dtype=torch.int64)), "floating"),
    (dict(coords=torch.tensor([[0, -1, 0, 0], [0, 0, 0, 0]], dtype=torch.int32)), "negative"),
    (dict(coords=torch.tensor([[0, 4, 0, 0], [0, 0, 0, 0]], dtype=torch.int32)), r"x has value 4 >= spatial_shape\[0\]"),
    (dict(coords=torch.tensor([[2, 0, 0, 0], [0, 0, 0, 0]], dtype=torch.int32)), "batch_size"),
    (dict(spatial_shape=(2**30, 2**30, 2**30), batch_size=8), "too large for int64"),
])
def test_bad_input_names_the_argument(kwargs, match):
    args = dict(features=torch.zeros(2, 2), coords=torch.zeros(2, 4, dtype=torch.int32), spatial_shape=(4, 4, 4),
                batch_size=2)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        sp.SparseTensor(**args)


def test_layer_errors(backend):
    dense, mask, x = random_sparse(1, (5, 5, 5), 3, 0.3, seed=0, dtype=torch.float32)
    with pytest.raises(ValueError, match="in_channels = 4"):
        sp.SubMConv3d(4, 2, 3)(x)
    with pytest.raises(ValueError, match="odd kernel_size"):
        sp.SubMConv3d(3, 2, 2)
    with pytest.raises(ValueError, match="no strided SparseConv3d with indice_key 'nope'"):
        sp.SparseInverseConv3d(3, 2, 3, indice_key="nope")(x)
    with pytest.raises(ValueError, match="kernel_size must be an int or a 3-tuple"):
        sp.SparseConv3d(3, 2, (3, 3))
    with pytest.raises(ValueError, match="float64"):
        sp.SubMConv3d(3, 2, 3).double()(x)


def test_backend_info_reports_build():
    info = sp.backend_info()
    assert info["backend"] in ("cpp", "torch") and isinstance(info["threads"], int)
    with pytest.raises(ValueError):
        sp.set_backend("spconv")
