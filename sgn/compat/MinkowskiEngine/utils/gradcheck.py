"""``ME.utils.gradcheck``: ``torch.autograd.gradcheck`` of a function-like object with ``apply``
(ME's autograd functions) or of a callable."""

from __future__ import annotations

import torch


def gradcheck(func, inputs, eps=1e-6, atol=1e-5, rtol=1e-3, raise_exception=True, check_sparse_nnz=False,
              nondet_tol=0.0):
    fn = getattr(func, "apply", func)
    return torch.autograd.gradcheck(fn, inputs, eps=eps, atol=atol, rtol=rtol, raise_exception=raise_exception,
                                    masked=check_sparse_nnz, nondet_tol=nondet_tol)
