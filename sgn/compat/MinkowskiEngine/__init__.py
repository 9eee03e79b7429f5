"""MinkowskiEngine 0.5.4 over sgn.sparse: ``import sgn.compat.MinkowskiEngine as ME`` in place of
``import MinkowskiEngine as ME``; ``sgn.compat.install()`` makes ``import MinkowskiEngine`` (and
``MinkowskiEngine.utils``, ``.modules.resnet_block``, ``.MinkowskiFunctional``, ...) resolve here
for code you cannot edit.

ME's semantics are kept here and nowhere else: integer coordinates at the input's resolution, a
tensor stride per tensor, a coordinate manager whose maps strided layers land on and transposed
layers return to, kernels ``[K, Cin, Cout]`` in ME's offset order (so ME checkpoints give ME's
outputs). What ME has and this does not (custom kernel regions, ...) raises NotImplementedError
naming it; docs/sparse.md, "Coming from MinkowskiEngine", lists both.
"""

from sgn.compat.MinkowskiEngine.broadcast import (MinkowskiBroadcast, MinkowskiBroadcastAddition,
                                                  MinkowskiBroadcastConcatenation, MinkowskiBroadcastFunction,
                                                  MinkowskiBroadcastMultiplication)
from sgn.compat.MinkowskiEngine.channelwise_convolution import MinkowskiChannelwiseConvolution
from sgn.compat.MinkowskiEngine.common import MinkowskiModuleBase, convert_to_int_list, convert_to_int_tensor
from sgn.compat.MinkowskiEngine.constants import (BroadcastMode, ConvolutionMode, CoordinateMapType,
                                                  CUDAKernelMapMode, GPUMemoryAllocatorType, MinkowskiAlgorithm,
                                                  PoolingMode, RegionType, cuda_version, cudart_version,
                                                  get_gpu_memory_info, is_cuda_available)
from sgn.compat.MinkowskiEngine.convolution import (MinkowskiConvolution, MinkowskiConvolutionFunction,
                                                    MinkowskiConvolutionTranspose,
                                                    MinkowskiConvolutionTransposeFunction,
                                                    MinkowskiGenerativeConvolutionTranspose)
from sgn.compat.MinkowskiEngine.coordinate_manager import (CoordinateManager, CoordsManager,
                                                           set_coordinate_map_type, set_gpu_allocator,
                                                           set_memory_manager_backend)
from sgn.compat.MinkowskiEngine.coordinate_map_key import CoordinateMapKey
from sgn.compat.MinkowskiEngine.errors import refused as _refused
from sgn.compat.MinkowskiEngine.interpolation import MinkowskiInterpolation, MinkowskiInterpolationFunction
from sgn.compat.MinkowskiEngine.kernel_generator import (KernelGenerator, KernelRegion, convert_region_type,
                                                         get_kernel_volume)
from sgn.compat.MinkowskiEngine.network import MinkowskiNetwork
from sgn.compat.MinkowskiEngine.nonlinearity import (MinkowskiAdaptiveLogSoftmaxWithLoss, MinkowskiAlphaDropout,
                                                     MinkowskiCELU, MinkowskiDropout, MinkowskiELU, MinkowskiGELU,
                                                     MinkowskiHardshrink, MinkowskiHardsigmoid, MinkowskiHardswish,
                                                     MinkowskiHardtanh, MinkowskiLeakyReLU, MinkowskiLogSigmoid,
                                                     MinkowskiLogSoftmax, MinkowskiPReLU, MinkowskiReLU,
                                                     MinkowskiReLU6, MinkowskiRReLU, MinkowskiSELU, MinkowskiSigmoid,
                                                     MinkowskiSiLU, MinkowskiSinusoidal, MinkowskiSoftmax,
                                                     MinkowskiSoftmin, MinkowskiSoftplus, MinkowskiSoftshrink,
                                                     MinkowskiSoftsign, MinkowskiTanh, MinkowskiTanhshrink,
                                                     MinkowskiThreshold)
from sgn.compat.MinkowskiEngine.normalization import (MinkowskiBatchNorm, MinkowskiInstanceNorm,
                                                      MinkowskiInstanceNormFunction, MinkowskiStableInstanceNorm,
                                                      MinkowskiSyncBatchNorm)
from sgn.compat.MinkowskiEngine.ops import (MinkowskiLinear, MinkowskiStackCat, MinkowskiStackMean,
                                            MinkowskiStackSum, MinkowskiStackVar, MinkowskiToDenseTensor,
                                            MinkowskiToFeature, MinkowskiToSparseTensor, cat, dense_coordinates,
                                            mean, to_sparse, to_sparse_all, var)
from sgn.compat.MinkowskiEngine.ops import _sum as sum  # noqa: A001  (ME's name)
from sgn.compat.MinkowskiEngine.pooling import (MinkowskiAvgPooling, MinkowskiDirectMaxPoolingFunction,
                                                MinkowskiGlobalAvgPooling, MinkowskiGlobalMaxPooling,
                                                MinkowskiGlobalPooling, MinkowskiGlobalPoolingFunction,
                                                MinkowskiGlobalSumPooling, MinkowskiLocalPoolingFunction,
                                                MinkowskiLocalPoolingTransposeFunction, MinkowskiMaxPooling,
                                                MinkowskiPoolingTranspose, MinkowskiSumPooling)
from sgn.compat.MinkowskiEngine.pruning import MinkowskiPruning, MinkowskiPruningFunction
from sgn.compat.MinkowskiEngine.sparse_tensor import SparseTensor
from sgn.compat.MinkowskiEngine.spmm import MinkowskiSPMMAverageFunction, MinkowskiSPMMFunction, spmm
from sgn.compat.MinkowskiEngine.tensor import (SparseTensorOperationMode, SparseTensorQuantizationMode,
                                               clear_global_coordinate_manager, global_coordinate_manager,
                                               set_global_coordinate_manager, set_sparse_tensor_operation_mode,
                                               sparse_tensor_operation_mode)
from sgn.compat.MinkowskiEngine.tensor_field import TensorField
from sgn.compat.MinkowskiEngine.union import MinkowskiUnion, MinkowskiUnionFunction

# ME's module names, for ``ME.MinkowskiFunctional.relu`` and ``import MinkowskiEngine.X``
from sgn.compat.MinkowskiEngine import functional as MinkowskiFunctional  # noqa: E402
from sgn.compat.MinkowskiEngine import ops as MinkowskiOps  # noqa: E402
from sgn.compat.MinkowskiEngine import modules, utils  # noqa: E402

__version__ = "0.5.4"  # the MinkowskiEngine release whose API this follows

print_diagnostics = _refused("print_diagnostics", "ME's build report; sgn.sparse.backend_info() is sgn's")

__all__ = [name for name in dir() if not name.startswith("_")] + ["__version__"]
