"""sgn: camera-based 3D semantic scene completion with the Sparse Guidance Network.

Subpackages:
  sgn.sparse   hash-based sparse 3D convolution and scatter ops (C++ extension ``sgn._C``)
  sgn.models   the SGN model, its modules and losses
  sgn.data     SemanticKITTI / SSCBench-KITTI-360 readers, projections, synthetic scenes
  sgn.engine   training, evaluation, prediction, checkpoints
"""

__version__ = "0.1.0"
