"""``MinkowskiEngine.utils``: voxelisation, batching, initialisation, gradcheck."""

from sgn.compat.MinkowskiEngine.errors import refused
from sgn.compat.MinkowskiEngine.utils import collation, gradcheck, init, quantization
from sgn.compat.MinkowskiEngine.utils.collation import (SparseCollation, batch_sparse_collate, batched_coordinates,
                                                        sparse_collate)
from sgn.compat.MinkowskiEngine.utils.init import kaiming_normal_
from sgn.compat.MinkowskiEngine.utils.quantization import (fnv_hash_vec, quantize, quantize_label, ravel_hash_vec,
                                                           sparse_quantize, unique_coordinate_map)

summary = refused("MinkowskiEngine.utils.summary", "print the model with print(net) and count parameters with "
                                                   "sum(p.numel() for p in net.parameters())")

__all__ = ["sparse_quantize", "ravel_hash_vec", "fnv_hash_vec", "unique_coordinate_map", "quantize",
           "quantize_label", "SparseCollation", "batched_coordinates", "sparse_collate", "batch_sparse_collate",
           "kaiming_normal_", "summary", "gradcheck", "collation", "init", "quantization"]
