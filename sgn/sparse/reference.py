"""Pure-PyTorch reference backend of the sparse ops.

Runs on any device (it is the CUDA fallback until CUDA kernels exist) and is the
second implementation the C++ backend is tested against. Kernel maps are built by
sorting packed coordinate keys and ``searchsorted``; convolutions are
gather (``index_select``) - ``mm`` - scatter (``index_add``) per kernel offset.

Every function here has the same signature and semantics as its C++ twin in
``csrc/`` (registered as ``torch.ops.sgn.<name>``).
"""

from __future__ import annotations

import torch

import torch.nn.functional as F

from sgn.sparse.geometry import decode_keys, encode_keys, kernel_offsets


def _sorted_keys(keys: torch.Tensor, coords: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    sorted_keys, order = torch.sort(keys)
    if sorted_keys.numel() > 1:
        dup = (sorted_keys[1:] == sorted_keys[:-1]).nonzero()
        if dup.numel():
            rows = order[dup[0, 0]].item(), order[dup[0, 0] + 1].item()
            c = coords[rows[0]].tolist()
            raise RuntimeError(
                f"sgn: duplicate coordinate (b, x, y, z) = {tuple(c)} in coords rows {min(rows)} and {max(rows)}")
    return sorted_keys, order


def _lookup(sorted_keys: torch.Tensor, order: torch.Tensor, query: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Row index of each query key in the table, -1 where absent or not ``valid``."""
    if sorted_keys.numel() == 0:
        return torch.full_like(query, -1)
    pos = torch.searchsorted(sorted_keys, query).clamp_(max=sorted_keys.numel() - 1)
    hit = valid & (sorted_keys[pos] == query)
    return torch.where(hit, order[pos], torch.full_like(pos, -1))


def subm_map(coords: torch.Tensor, spatial_shape: list[int], batch_size: int,
             kernel_size: list[int], dilation: list[int]) -> torch.Tensor:
    """Submanifold kernel map: ``nbr [N, K] int32``, input row of site i's neighbour at offset k, or -1."""
    n = coords.shape[0]
    offsets = kernel_offsets(kernel_size, dilation, centred=True, device=coords.device)  # [K, 3]
    c = coords.long()
    keys = encode_keys(c, spatial_shape, batch_size)
    sk, order = _sorted_keys(keys, coords)
    shape = torch.tensor(spatial_shape, device=coords.device)
    nbr = torch.empty(n, offsets.shape[0], dtype=torch.long, device=coords.device)
    for k in range(offsets.shape[0]):
        q = c.clone()
        q[:, 1:] += offsets[k]
        valid = ((q[:, 1:] >= 0) & (q[:, 1:] < shape)).all(1)
        qk = encode_keys(q.clamp(min=0), spatial_shape, batch_size)
        nbr[:, k] = _lookup(sk, order, qk, valid)
    return nbr.int()


def conv_map(coords: torch.Tensor, spatial_shape: list[int], batch_size: int, kernel_size: list[int],
             stride: list[int], padding: list[int], dilation: list[int], out_shape: list[int],
             transposed: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Strided (generalized) conv map: output sites are the dense output sites whose receptive
    field holds an active input (``transposed``: every site ``i * stride - pad + k * d`` an input
    reaches). Returns ``(out_coords [M, 4] int32`` sorted by (b, x, y, z), ``nbr [M, K] int32)``."""
    device = coords.device
    offsets = kernel_offsets(kernel_size, dilation, centred=False, device=device)  # [K, 3] = k * d
    c = coords.long()
    st = torch.tensor(stride, device=device)
    pad = torch.tensor(padding, device=device)
    oshape = torch.tensor(out_shape, device=device)
    shape = torch.tensor(spatial_shape, device=device)

    def step(sites, k, forward: bool):
        """The sites reached through offset k: (reached [.., 3], reachable [..]); ``forward`` is the
        input -> output direction."""
        if forward != transposed:  # (p + pad - off) / stride where divisible
            num = sites + pad - offsets[k]
            return torch.div(num, st, rounding_mode="floor"), ((num % st) == 0).all(1)
        return sites * st - pad + offsets[k], torch.ones(sites.shape[0], dtype=torch.bool, device=device)

    cand = []
    for k in range(offsets.shape[0]):
        o, ok = step(c[:, 1:], k, True)
        ok &= ((o >= 0) & (o < oshape)).all(1)
        cand.append(torch.cat([c[ok, :1], o[ok]], 1))
    cand = torch.cat(cand, 0) if cand else c.new_zeros(0, 4)
    out_keys = torch.unique(encode_keys(cand, out_shape, batch_size))  # sorted
    out = decode_keys(out_keys, out_shape, batch_size)
    in_keys = encode_keys(c, spatial_shape, batch_size)
    sk, order = _sorted_keys(in_keys, coords)
    nbr = torch.empty(out.shape[0], offsets.shape[0], dtype=torch.long, device=device)
    for k in range(offsets.shape[0]):
        p = out.clone()
        p[:, 1:], ok = step(out[:, 1:], k, False)
        valid = ok & ((p[:, 1:] >= 0) & (p[:, 1:] < shape)).all(1)
        nbr[:, k] = _lookup(sk, order, encode_keys(p.clamp(min=0), spatial_shape, batch_size), valid)
    return out.int(), nbr.int()


def invert_map(nbr: torch.Tensor, n_in: int) -> torch.Tensor:
    """Transpose of a kernel map: ``[n_in, K]`` with the output row that reads input j at offset k."""
    out = torch.full((n_in, nbr.shape[1]), -1, dtype=torch.int32, device=nbr.device)
    rows, ks = (nbr >= 0).nonzero(as_tuple=True)
    out[nbr[rows, ks].long(), ks] = rows.int()
    return out


def conv_forward(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, nbr: torch.Tensor,
                 centre: int, algo: int = 0, reverse: bool = False, check_map: bool = True) -> torch.Tensor:
    """``out[i] = bias + sum_k x[nbr[i, k]] @ weight[k]``; x ``[N_in, Cin]``, weight ``[K, Cin, Cout]``,
    nbr ``[N_out, K]``; ``centre`` >= 0 names an offset with ``nbr[:, centre] == arange``;
    ``reverse``: offset k reads column K-1-k (a mirrored submanifold map); ``algo`` is the C++ kernel choice;
    ``check_map``: the C++ op's map check (here torch's own indexing checks every entry)."""
    if reverse:
        nbr = nbr.flip(1)
    n_out = nbr.shape[0]
    out = x.new_zeros(n_out, weight.shape[2])
    if bias is not None:
        out += bias
    for k in range(weight.shape[0]):
        if k == centre:
            out += x @ weight[k]
            continue
        rows = (nbr[:, k] >= 0).nonzero().squeeze(1)
        if rows.numel():
            out.index_add_(0, rows, x.index_select(0, nbr[rows, k].long()) @ weight[k])
    return out


def conv_weight_grad(x: torch.Tensor, grad_out: torch.Tensor, nbr: torch.Tensor, centre: int,
                     algo: int = 0, check_map: bool = True) -> torch.Tensor:
    """``dW[k] = sum_i x[nbr[i, k]]^T grad_out[i]`` -> ``[K, Cin, Cout]``."""
    k_total = nbr.shape[1]
    gw = x.new_zeros(k_total, x.shape[1], grad_out.shape[1])
    for k in range(k_total):
        if k == centre:
            gw[k] = x.t() @ grad_out
            continue
        rows = (nbr[:, k] >= 0).nonzero().squeeze(1)
        if rows.numel():
            gw[k] = x.index_select(0, nbr[rows, k].long()).t() @ grad_out.index_select(0, rows)
    return gw


def pool_forward(x: torch.Tensor, nbr: torch.Tensor, mode: int, check_map: bool = True
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Per output row, the sum (mode 0) or the max and its input row (mode 1; ties: the first
    offset) of ``x``'s rows over the active offsets; rows without any: 0 (and arg -1)."""
    if mode not in (0, 1):
        raise RuntimeError(f"sgn: pool mode must be 0 (sum) or 1 (max), got {mode}")
    n_out, K = nbr.shape
    active = nbr >= 0
    rows = x.index_select(0, nbr.clamp(min=0).reshape(-1).long()).view(n_out, K, x.shape[1])
    if mode == 0:
        out = (rows * active.unsqueeze(2)).sum(1) if K else x.new_zeros(n_out, x.shape[1])
        return out.to(x.dtype), torch.empty(0, x.shape[1], dtype=torch.long, device=x.device)
    masked = rows.masked_fill(~active.unsqueeze(2), float("-inf"))
    values, k = masked.max(1) if K else (x.new_zeros(n_out, x.shape[1]), x.new_zeros(n_out, x.shape[1]).long())
    arg = nbr.long().gather(1, k) if K else torch.full_like(k, -1)
    empty = ~active.any(1, keepdim=True).expand_as(values)
    return values.masked_fill(empty, 0), arg.masked_fill(empty, -1)


def pool_max_backward(grad: torch.Tensor, arg: torch.Tensor, nbr_t: torch.Tensor, check_map: bool = True
                      ) -> torch.Tensor:
    """The max pool's input gradient ``[N_in, C]``: each input row gets the output gradients of
    the rows whose max it was (``arg``), found through the transposed map ``nbr_t [N_in, K]``."""
    n_in, K = nbr_t.shape
    c = grad.shape[1]
    out = nbr_t.long().clamp(min=0)  # [N_in, K] output rows
    hit = (nbr_t >= 0).unsqueeze(2) & (arg[out.view(-1)].view(n_in, K, c) ==
                                         torch.arange(n_in, device=grad.device).view(n_in, 1, 1))
    g = grad[out.view(-1)].view(n_in, K, c)
    return (g * hit).sum(1).to(grad.dtype) if K else grad.new_zeros(n_in, c)


def scatter_sum(src: torch.Tensor, index: torch.Tensor, dim_size: int) -> torch.Tensor:
    out = src.new_zeros(dim_size, src.shape[1])
    return out.index_add_(0, index, src)


def scatter_count(index: torch.Tensor, dim_size: int) -> torch.Tensor:
    return torch.bincount(index, minlength=dim_size)[:dim_size]


def scatter_max(src: torch.Tensor, index: torch.Tensor, dim_size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-slot max over rows; argmax = first row attaining it; empty slots: 0 and argmax ``N``."""
    n, c = src.shape
    idx = index.unsqueeze(1).expand(n, c)
    vals = src.new_full((dim_size, c), float("-inf")).scatter_reduce(0, idx, src, "amax", include_self=True)
    rows = torch.arange(n, device=src.device).unsqueeze(1).expand(n, c)
    is_max = src == vals.gather(0, idx)
    cand = torch.where(is_max, rows, torch.full_like(rows, n))
    arg = torch.full((dim_size, c), n, dtype=torch.long, device=src.device).scatter_reduce(
        0, idx, cand, "amin", include_self=True)
    vals = torch.where(arg == n, torch.zeros_like(vals), vals)
    return vals, arg


def unique_coords(coords: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    if coords.shape[0] == 0:
        e = torch.zeros(0, dtype=torch.long, device=coords.device)
        return coords.new_zeros(0, 4), e, e.clone()
    c = coords.long()
    extent = (c.max(0).values + 1).tolist()
    keys = encode_keys(c, extent[1:], extent[0])
    uk, inverse, counts = torch.unique(keys, return_inverse=True, return_counts=True)
    return decode_keys(uk, extent[1:], extent[0]).to(coords.dtype), inverse, counts


def upsample_head(x: torch.Tensor, norm_weight: torch.Tensor, norm_bias: torch.Tensor, weight: torch.Tensor,
                  bias: torch.Tensor, eps: float) -> torch.Tensor:
    """``Linear(LayerNorm(trilinear x2, align_corners))``: x [B, X, Y, Z, C] -> [B, 2X, 2Y, 2Z, K]."""
    B, X, Y, Z, _ = x.shape
    if 0 in (X, Y, Z):  # interpolate refuses empty volumes
        return x.new_zeros(B, 2 * X, 2 * Y, 2 * Z, weight.shape[0])
    up = F.interpolate(x.permute(0, 4, 1, 2, 3), scale_factor=2, mode="trilinear", align_corners=True)
    h = F.layer_norm(up.permute(0, 2, 3, 4, 1), (x.shape[-1],), norm_weight, norm_bias, eps)
    return F.linear(h, weight, bias).contiguous()


def batch_norm_relu(x: torch.Tensor, weight: torch.Tensor | None, bias: torch.Tensor | None,
                    running_mean: torch.Tensor | None, running_var: torch.Tensor | None, training: bool,
                    momentum: float, eps: float, relu: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """BatchNorm over the rows of ``x [N, C]`` (then ReLU when ``relu``): ``(y [N, C], mean [C],
    invstd [C])``, the batch's statistics when ``training`` (the running ones updated in place with
    the unbiased variance, as torch's BatchNorm does), else the running ones."""
    if training:
        mean, var = x.mean(0), x.var(0, unbiased=False)
        if running_mean is not None and x.shape[0] > 0:
            with torch.no_grad():
                unbiased = x.var(0, unbiased=True) if x.shape[0] > 1 else torch.full_like(var, float("nan"))
                running_mean.mul_(1 - momentum).add_(momentum * mean)
                running_var.mul_(1 - momentum).add_(momentum * unbiased)
    else:
        mean, var = running_mean.clone(), running_var
    invstd = torch.rsqrt(var + eps)
    scale = invstd if weight is None else invstd * weight
    shift = -mean * scale if bias is None else bias - mean * scale
    y = x * scale + shift
    return (y.relu() if relu else y), mean, invstd


def batch_norm_relu_backward(grad: torch.Tensor, x: torch.Tensor, y: torch.Tensor, weight: torch.Tensor | None,
                             mean: torch.Tensor, invstd: torch.Tensor, training: bool, relu: bool, need_input: bool,
                             need_params: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The gradients of :func:`batch_norm_relu` for ``grad [N, C]`` of ``y``: ``(grad_x [N, C] (or
    [0] when not ``need_input``), grad_weight [C], grad_bias [C] (or [0] each when not
    ``need_params`` or without a weight))."""
    g = grad.masked_fill(y <= 0, 0) if relu else grad  # torch's threshold_backward (a NaN y passes)
    xhat = (x - mean) * invstd
    gw = (g * xhat).sum(0)
    gb = g.sum(0)
    a = invstd if weight is None else invstd * weight
    if not need_input:
        dx = x.new_empty(0)
    elif training:
        n = max(x.shape[0], 1)
        dx = (g - gb / n - xhat * (gw / n)) * a
    else:
        dx = g * a
    if not need_params or weight is None:
        gw, gb = x.new_empty(0), x.new_empty(0)
    return dx, gw, gb


def point_mlp_voxelize(points: torch.Tensor, points_batch: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor,
                       grid_size: list[int], batch_size: int, voxel_size: float, box_eps: float,
                       weight: torch.Tensor, bias: torch.Tensor, norm_weight: torch.Tensor, norm_bias: torch.Tensor,
                       eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The SVPN's point voxeliser: the points strictly inside ``(lower + box_eps, upper - box_eps)``,
    their voxels ``floor(grid_size * (p - lower) / (upper - lower))`` (clamped to the grid) as
    ``coords [N_v, 4]`` int32 sorted by (b, x, y, z), and per voxel the mean over its points of
    ``relu(layer_norm(Linear([p, p - mean of the voxel's p, p - (lower + voxel * voxel_size)])))``:
    ``[N_v, C]``."""
    dims = torch.tensor(grid_size, dtype=points.dtype, device=points.device)
    keep = ((points > lower + box_eps) & (points < upper - box_eps)).all(1)
    p = points[keep]
    b = points_batch[keep].long()
    idx = torch.floor(dims * (p - lower) / (upper - lower)).long()
    idx = torch.minimum(idx.clamp_min(0), dims.long() - 1)
    coords = torch.cat([b[:, None], idx], 1).int()
    if coords.shape[0] == 0:
        return coords.new_zeros(0, 4), points.new_zeros(0, weight.shape[0])
    uniq, inverse, count = unique_coords(coords)
    n = uniq.shape[0]
    count = count.clamp_min(1).to(p.dtype).unsqueeze(1)
    centre = scatter_sum(p, inverse, n) / count
    corner = lower + idx.to(p.dtype) * voxel_size
    h = F.relu(F.layer_norm(F.linear(torch.cat([p, p - centre[inverse], p - corner], 1), weight, bias),
                            (weight.shape[0],), norm_weight, norm_bias, eps))
    return uniq, scatter_sum(h, inverse, n) / count


def voxelize(points: torch.Tensor, voxel_size: list[float], range_min: list[float], grid_size: list[int],
             point_axes: list[int], max_voxels: int, max_points: int, empty_mean: bool = False,
             voxel_dtype: torch.dtype | None = None
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Hard voxelisation: ``points [N, C]`` (float32 / float64) into ``voxels [M, max_points, C]``,
    ``coords [M, D]`` int32 (output axis j is point column ``point_axes[j]``), ``num_points [M]``
    int32 and ``point_voxel [N]`` int64 (-1: outside the grid or past ``max_voxels``). Voxels are
    numbered by their first point and keep their points in input order; ``voxel_size`` /
    ``range_min`` are rounded to float32 and the voxel of a point is
    ``floor((p - range_min) / voxel_size)`` in the points' precision. ``empty_mean`` fills a
    voxel's unused slots with the mean of its points."""
    if points.dim() != 2 or points.dtype not in (torch.float32, torch.float64):
        raise RuntimeError(f"sgn: voxelize: points must be float32 or float64 [N, C], got {points.dtype} "
                           f"{tuple(points.shape)}")
    dev, n, c = points.device, points.shape[0], points.shape[1]
    vdtype = points.dtype if voxel_dtype is None else voxel_dtype
    f32 = dict(dtype=torch.float32, device=dev)
    size = torch.tensor(voxel_size, **f32).to(points.dtype)
    lo = torch.tensor(range_min, **f32).to(points.dtype)
    shape = torch.tensor(grid_size, dtype=torch.long, device=dev)
    q = torch.floor((points[:, list(point_axes)] - lo) / size)
    inside = ((q >= 0) & (q < shape.to(points.dtype))).all(1)
    cell = torch.where(inside[:, None], q, torch.zeros_like(q)).long()
    stride = torch.ones_like(shape)
    for j in range(len(grid_size) - 2, -1, -1):
        stride[j] = stride[j + 1] * shape[j + 1]
    keys = torch.where(inside, (cell * stride).sum(1), torch.full_like(cell[:, 0], -1))
    rows = torch.arange(n, device=dev)
    uniq, inv = torch.unique(keys, return_inverse=True)
    first = torch.full((uniq.numel(),), n, dtype=torch.long, device=dev).scatter_reduce(0, inv, rows, "amin")
    rank = torch.empty_like(first)
    rank[torch.argsort(first)] = torch.arange(uniq.numel(), device=dev)
    if uniq.numel() and uniq[0] < 0:  # the key -1 of points outside: the others' ranks move down one
        rank = torch.where(rank > rank[0], rank - 1, rank)
        rank[0] = -1
    point_voxel = rank[inv]
    point_voxel = torch.where(point_voxel < max_voxels, point_voxel, torch.full_like(point_voxel, -1))
    m = int((point_voxel.max() + 1).item()) if n else 0
    order = torch.sort(point_voxel, stable=True).indices
    counts = torch.bincount(point_voxel[point_voxel >= 0], minlength=m)
    start = torch.cumsum(counts, 0) - counts + (point_voxel < 0).sum()
    place = torch.empty_like(point_voxel)
    place[order] = rows - torch.where(point_voxel[order] >= 0, start[point_voxel[order].clamp(min=0)], rows)
    keep = (point_voxel >= 0) & (place < max_points)
    voxels = torch.zeros(m, max_points, c, dtype=vdtype, device=dev)
    voxels[point_voxel[keep], place[keep]] = points[keep].to(vdtype)
    vkeys = torch.empty(m, dtype=torch.long, device=dev)
    firsts = rows[(point_voxel >= 0) & (place == 0)]
    vkeys[point_voxel[firsts]] = keys[firsts]
    coords = ((vkeys[:, None] // stride) % shape).int()
    num = counts.clamp(max=max_points).int()
    if empty_mean:
        for v in range(m):  # in slot order, as the kernels sum
            k = int(num[v])
            if 0 < k < max_points:
                s = voxels[v, 0].clone()
                for j in range(1, k):
                    s += voxels[v, j]
                voxels[v, k:] = s / k
    return voxels, coords, num, point_voxel
