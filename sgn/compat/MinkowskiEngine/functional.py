"""``MinkowskiEngine.MinkowskiFunctional``: ``torch.nn.functional``'s element-wise functions over the
features of a SparseTensor or TensorField (``MEF.relu(x)``, ...), returning the same type, and its
losses of the features against a target tensor (``MEF.cross_entropy(x, labels)``)."""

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


_LOSSES = ("binary_cross_entropy", "binary_cross_entropy_with_logits", "poisson_nll_loss", "cross_entropy",
           "hinge_embedding_loss", "kl_div", "l1_loss", "mse_loss", "multilabel_margin_loss",
           "multilabel_soft_margin_loss", "multi_margin_loss", "nll_loss", "smooth_l1_loss", "soft_margin_loss")


def _loss(name: str):
    fn = getattr(F, name)

    def loss(input, target, *args, **kwargs):
        return fn(input.F, target, *args, **kwargs)

    loss.__name__ = loss.__qualname__ = name
    loss.__doc__ = f"``torch.nn.functional.{name}(input.F, target, ...)``."
    return loss


for _name in _NAMES:
    globals()[_name] = _wrap(_name)
for _name in _LOSSES:
    globals()[_name] = _loss(_name)

__all__ = list(_NAMES + _LOSSES)
