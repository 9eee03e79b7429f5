"""Other libraries' APIs over sgn.sparse, for code written against them.

- :mod:`sgn.compat.spconv`: spconv 2.x (``import sgn.compat.spconv as spconv`` in place of
  ``import spconv.pytorch as spconv``);
- :mod:`sgn.compat.torch_scatter`: torch_scatter 2.1 (``import sgn.compat.torch_scatter as
  torch_scatter``);
- :mod:`sgn.compat.MinkowskiEngine`: MinkowskiEngine 0.5.4 (``import sgn.compat.MinkowskiEngine as ME``).

For code that cannot be edited, :func:`install` makes ``import spconv`` / ``import torch_scatter``
/ ``import MinkowskiEngine`` (and their submodules) resolve to these in this process, and ``from cumm
import tensorview`` to :mod:`sgn.compat.cumm` where the real cumm is not installed. It is opt-in:
``import sgn`` never does it.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys

# name -> module of ours, for everything that spconv / torch_scatter code imports
_SPCONV = {
    "spconv": "sgn.compat.spconv",
    "spconv.core": "sgn.compat.spconv.core",
    "spconv.constants": "sgn.compat.spconv.constants",
    "spconv.utils": "sgn.compat.spconv.utils",
    "spconv.pytorch": "sgn.compat.spconv.pytorch",
    "spconv.pytorch.conv": "sgn.compat.spconv.pytorch.conv",
    "spconv.pytorch.cppcore": "sgn.compat.spconv.pytorch.cppcore",
    "spconv.pytorch.core": "sgn.compat.spconv.pytorch.core",
    "spconv.pytorch.functional": "sgn.compat.spconv.pytorch.functional",
    "spconv.pytorch.modules": "sgn.compat.spconv.pytorch.modules",
    "spconv.pytorch.ops": "sgn.compat.spconv.pytorch.ops",
    "spconv.pytorch.pool": "sgn.compat.spconv.pytorch.pool",
    "spconv.pytorch.tables": "sgn.compat.spconv.pytorch.tables",
    "spconv.pytorch.utils": "sgn.compat.spconv.pytorch.utils",
}
# cumm.tensorview, which spconv's point-to-voxel callers use: ours only where the real cumm is absent
_CUMM = {"cumm": "sgn.compat.cumm", "cumm.tensorview": "sgn.compat.cumm.tensorview"}
# MinkowskiEngine's package, its subpackages and its Minkowski* modules (``import MinkowskiEngine.X``)
_ME = "sgn.compat.MinkowskiEngine"
_MINKOWSKI = {"MinkowskiEngine": _ME, **{f"MinkowskiEngine.{name}": f"{_ME}.{ours}" for name, ours in (
    ("modules", "modules"), ("modules.resnet_block", "modules.resnet_block"),
    ("modules.senet_block", "modules.senet_block"), ("utils", "utils"),
    ("utils.quantization", "utils.quantization"), ("utils.collation", "utils.collation"), ("utils.init", "utils.init"),
    ("utils.gradcheck", "utils.gradcheck"), ("MinkowskiSparseTensor", "sparse_tensor"),
    ("MinkowskiTensorField", "tensor_field"), ("MinkowskiTensor", "tensor"),
    ("MinkowskiCoordinateManager", "coordinate_manager"), ("MinkowskiKernelGenerator", "kernel_generator"),
    ("MinkowskiConvolution", "convolution"), ("MinkowskiChannelwiseConvolution", "channelwise_convolution"),
    ("MinkowskiPooling", "pooling"), ("MinkowskiNormalization", "normalization"),
    ("MinkowskiNonlinearity", "nonlinearity"), ("MinkowskiBroadcast", "broadcast"), ("MinkowskiPruning", "pruning"),
    ("MinkowskiUnion", "union"), ("MinkowskiInterpolation", "interpolation"), ("MinkowskiOps", "ops"),
    ("MinkowskiFunctional", "functional"), ("MinkowskiNetwork", "network"), ("MinkowskiCommon", "common"),
    ("sparse_matrix_functions", "spmm"))},
    "MinkowskiEngineBackend": f"{_ME}.backend", "MinkowskiEngineBackend._C": f"{_ME}.backend"}
_TORCH_SCATTER = {name: "sgn.compat.torch_scatter" for name in (
    "torch_scatter", "torch_scatter.scatter", "torch_scatter.segment_csr", "torch_scatter.segment_coo",
    "torch_scatter.composite", "torch_scatter.utils")}


def _check_free(names: dict[str, str], package: str) -> None:
    for name, ours in names.items():
        mod = sys.modules.get(name)
        if mod is not None and getattr(mod, "__name__", None) != ours:
            raise RuntimeError(
                f"sgn.compat.install(): the real {package} is already imported in this process "
                f"({name} from {getattr(mod, '__file__', '?')}); call install() before anything imports "
                f"{package}, or use the real one")


def install(spconv: bool = True, torch_scatter: bool = True, minkowski_engine: bool = True) -> None:
    """Make ``import spconv`` / ``import torch_scatter`` / ``import MinkowskiEngine`` (and their
    submodules) give sgn's compat modules in this process. Refuses when the real package is already
    imported; calling it again is harmless."""
    wanted = {**(_SPCONV if spconv else {}), **(_TORCH_SCATTER if torch_scatter else {}),
              **(_MINKOWSKI if minkowski_engine else {})}
    if spconv:
        _check_free(_SPCONV, "spconv")
    if torch_scatter:
        _check_free(_TORCH_SCATTER, "torch_scatter")
    if minkowski_engine:
        _check_free(_MINKOWSKI, "MinkowskiEngine")
    if spconv and _cumm_absent():
        wanted.update(_CUMM)
    for name, ours in wanted.items():
        sys.modules[name] = importlib.import_module(ours)


def _cumm_absent() -> bool:
    """No real cumm in this environment (ours may be installed already)."""
    mod = sys.modules.get("cumm")
    if mod is not None:
        return getattr(mod, "__name__", None) == _CUMM["cumm"]
    return importlib.util.find_spec("cumm") is None


def uninstall() -> None:
    """Undo :func:`install` (for tests): the names no longer resolve to sgn's modules."""
    for name, ours in {**_SPCONV, **_CUMM, **_TORCH_SCATTER, **_MINKOWSKI}.items():
        mod = sys.modules.get(name)
        if mod is not None and getattr(mod, "__name__", None) == ours:
            del sys.modules[name]
