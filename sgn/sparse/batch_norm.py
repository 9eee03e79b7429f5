"""BatchNorm (+ ReLU) over the rows of sparse features in one op.

``batch_norm_relu(x, ...)`` is ``relu(F.batch_norm(x, ...))`` (or the BatchNorm alone) for
features ``x [N, C]``, with the extension's CPU kernel ``batch_norm_relu``: one pass for the
statistics and one for the output, where torch's ``BatchNorm1d`` + ``ReLU`` take four and write
two temporaries more; its backward is one op too (``batch_norm_relu_backward``: a reduction and
the input gradient). The sums are in double, in an order fixed by the shape alone, so the result
is the same for any thread count (torch's BatchNorm weight gradient is not). Values agree with
torch's to float rounding; the running statistics are updated as torch updates them.

:func:`batch_norm_module` runs a ``torch.nn.BatchNorm1d`` (and a ReLU after it) this way, its
buffers and ``num_batches_tracked`` updated as the module's own ``forward`` would;
:func:`fuses` says when it applies: a module in training mode (where the time goes: the
statistics and the backward; in eval mode torch's modules run, so that an exported network gives
its eager bits), float32 / float64 CPU features, no autocast, no hooks, not under torch.compile /
export (which fuse torch's own ops), more than one row (torch's own errors and empty-input rules
for the rest). :func:`feature_layer` is how ``sgn.sparse.SparseSequential``
and ``sgn.compat.spconv``'s ``SparseSequential`` run their feature modules: a ``BatchNorm1d``
(followed by a ``ReLU``, which it then takes over) this way, any other module itself.
"""

from __future__ import annotations

import os

import torch
from torch import nn
from torch.nn.modules import module as _module

from sgn.sparse import ops


_enabled = os.environ.get("SGN_FUSED_BATCH_NORM", "1") != "0"


def set_enabled(on: bool) -> None:
    """Turn the fused path on or off for this process (off: torch's own modules run, their bits;
    ``SGN_FUSED_BATCH_NORM=0`` sets it off at import)."""
    global _enabled
    _enabled = bool(on)


def enabled() -> bool:
    return _enabled


class _BatchNormReluFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, weight, bias, running_mean, running_var, training, momentum, eps, relu):
        y, mean, invstd = ops.batch_norm_relu(x, weight, bias, running_mean, running_var, training, momentum, eps,
                                              relu)
        ctx.save_for_backward(x, y, weight, mean, invstd)
        ctx.flags = (training, relu)
        return y

    @staticmethod
    def backward(ctx, grad):
        x, y, weight, mean, invstd = ctx.saved_tensors
        need_x, need_w, need_b = ctx.needs_input_grad[:3]
        training, relu = ctx.flags
        dx, dw, db = ops.batch_norm_relu_backward(grad.contiguous(), x, y, weight, mean, invstd, training, relu,
                                                  need_x, need_w or need_b)
        return (dx if need_x else None, dw if need_w else None, db if need_b else None,
                None, None, None, None, None, None)


def batch_norm_relu(x: torch.Tensor, weight: torch.Tensor | None, bias: torch.Tensor | None,
                    running_mean: torch.Tensor | None, running_var: torch.Tensor | None, training: bool,
                    momentum: float, eps: float, relu: bool = True) -> torch.Tensor:
    """``relu(F.batch_norm(x, running_mean, running_var, weight, bias, training, momentum, eps))``
    (no ReLU when ``relu`` is False): x ``[N, C]`` -> ``[N, C]``; weight, bias, running_mean and
    running_var ``[C]`` or None (the running statistics are updated in place when ``training``)."""
    return _BatchNormReluFn.apply(x.contiguous(), weight, bias, running_mean, running_var, bool(training),
                                  float(momentum), float(eps), bool(relu))


def _no_hooks(m: nn.Module) -> bool:
    return not (m._forward_hooks or m._forward_pre_hooks or m._backward_hooks or m._backward_pre_hooks)


def _no_global_hooks() -> bool:
    return not (_module._global_forward_hooks or _module._global_forward_pre_hooks
                or _module._global_backward_hooks or _module._global_backward_pre_hooks)


def fuses(bn: nn.Module, x: torch.Tensor) -> bool:
    """Whether :func:`batch_norm_module` runs ``bn`` on ``x`` (else run the module itself)."""
    # training mode alone: in eval, torch's modules run, so that an exported graph (which has
    # torch's ops) gives the eager bits; traced first: a traced row count cannot be compared
    return (_enabled and bn.training and not torch.compiler.is_compiling() and type(bn) is nn.BatchNorm1d
            and x.dim() == 2
            and x.device.type == "cpu" and x.dtype in (torch.float32, torch.float64) and x.shape[0] > 1
            and all(t is None or t.dtype == x.dtype for t in (bn.weight, bn.bias, bn.running_mean, bn.running_var))
            and ops.get_backend() == "cpp" and ops.has_kernel("batch_norm_relu", "cpu")
            and not torch.is_autocast_enabled("cpu") and _no_hooks(bn) and _no_global_hooks())


def fuses_relu(act: nn.Module | None) -> bool:
    """Whether ``act`` (the module after a fused BatchNorm) is a plain ReLU the op can take over."""
    return type(act) is nn.ReLU and _no_hooks(act)


def batch_norm_module(bn: nn.BatchNorm1d, x: torch.Tensor, relu: bool) -> torch.Tensor:
    """``relu(bn(x))`` (``bn(x)`` without ``relu``) for x ``[N, C]``, as the module's own forward
    computes it and updates its buffers (momentum None: the cumulative average). Check
    :func:`fuses` first."""
    momentum = 0.0 if bn.momentum is None else bn.momentum
    if bn.training and bn.track_running_stats and bn.num_batches_tracked is not None:
        bn.num_batches_tracked.add_(1)
        if bn.momentum is None:
            momentum = 1.0 / float(bn.num_batches_tracked)
    training = bn.training or (bn.running_mean is None and bn.running_var is None)
    keep = not bn.training or bn.track_running_stats
    return batch_norm_relu(x, bn.weight, bn.bias, bn.running_mean if keep else None,
                           bn.running_var if keep else None, training, momentum, bn.eps, relu)


def feature_layer(modules: list, i: int, features: torch.Tensor) -> tuple[torch.Tensor, bool]:
    """``modules[i]`` of a sequence on ``features [N, C]``, and whether it took ``modules[i + 1]``
    too: a BatchNorm1d runs as the fused op where :func:`fuses` says so, with the ReLU after it
    (:func:`fuses_relu`), the values the modules give. The sparse Sequentials call this."""
    module = modules[i]
    if isinstance(module, nn.BatchNorm1d) and fuses(module, features):
        relu = i + 1 < len(modules) and fuses_relu(modules[i + 1])
        return batch_norm_module(module, features, relu), relu
    return module(features), False
