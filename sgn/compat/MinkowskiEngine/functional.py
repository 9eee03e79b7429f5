"""``MinkowskiEngine.MinkowskiFunctional``: ``torch.nn.functional``'s element-wise functions over the
features of a SparseTensor or TensorField (``MEF.relu(x)``, ...), returning the same type."""

from __future__ import annotations

import torch.nn.functional as F

_NAMES = ("threshold", "relu", "hardtanh", "hardswish", "relu6", "elu", "selu", "celu", "leaky_relu", "prelu",
          "rrelu", "glu", "gelu", "logsigmoid", "hardshrink", "tanhshrink", "softsign", "softplus", "softmin",
          "softmax", "softshrink", "gumbel_softmax", "log_softmax", "tanh", "sigmoid", "hardsigmoid", "silu",
          "batch_norm", "normalize", "linear", "dropout", "alpha_dropout")


def _wrap(name: str):
    fn = getattr(F, name)

    def apply(input, *args, **kwargs):
        return input._with_features(fn(input.F, *args, **kwargs))

    apply.__name__ = apply.__qualname__ = name
    apply.__doc__ = f"``torch.nn.functional.{name}`` over ``input.F``."
    return apply


for _name in _NAMES:
    globals()[_name] = _wrap(_name)

__all__ = list(_NAMES)
