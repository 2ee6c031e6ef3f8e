"""Submanifold sparse 3D convolution in pure PyTorch (CPU and CUDA), with an optional spconv backend.

Used by :class:`~sb3_pointcloud.common.torch_layers.SparseConvExtractor`, the SparseConvNet backbone of
"On the Efficacy of 3D Point Cloud Reinforcement Learning" (https://arxiv.org/abs/2306.06799).

How the pure-PyTorch version works:

1. :func:`voxelize` turns per-point integer voxel coordinates into unique voxels. Each voxel gets one
   int64 *key* in which the batch index is folded with the (shifted, non-negative) coordinates, so a
   single sorted key array covers the whole batch and neighbours of different samples never meet.
   Point features are pooled per voxel with a max, which repeated (padding) points cannot shift.
2. :func:`build_kernel_map` finds, for every kernel offset ``d``, the pairs ``(in, out)`` of voxels with
   ``key(in) = key(out) + key(d)``, by ``torch.searchsorted`` on the sorted keys, for half of the offsets
   (the pairs of ``-d`` are those of ``d`` swapped). Submanifold layers keep the sites, so one map serves
   every layer at that resolution; :class:`VoxelGridCache` also shares it between encoders that see the
   same tensor (DrQ's online and target encoders on the next observations).
3. :class:`SparseConv3dFunction` computes ``out[o] = sum_d feat[in_d(o)] @ W_d``: a dense matmul for the
   centre offset, then steps of one gather, one GEMM and one ``index_add_`` per offset, in cache-sized
   chunks on CPU, with a hand-written backward; the GEMMs run in bf16 under bf16 autocast.

Where the time goes, and what each piece saves: ``docs/sparse_conv.md``.
"""

from __future__ import annotations

import itertools
import math
import warnings
import weakref
from dataclasses import dataclass
from typing import Any

import torch as th
from torch import nn

from sb3_pointcloud.common.sparse_conv_kernels import FUSED_BLOCK_ROWS, cpu_kernels_or_none, load_cpu_kernels


@dataclass
class VoxelGrid:
    """Unique voxels of a batch of clouds (paper: https://arxiv.org/abs/2306.06799, SparseConvNet).

    :param keys: sorted unique int64 keys, one per voxel, shape ``(V,)``.
    :param coords: integer coordinates ``(V, 3)`` (shifted to be >= 1), for backends that need them.
    :param batch_index: sample index of every voxel, ``(V,)``.
    :param point_to_voxel: voxel index of every input point, ``(P,)``.
    :param strides: key strides ``(s_x, s_y, s_z)``: ``key = b * s_b + x * s_x + y * s_y + z * s_z``.
    :param batch_size: number of samples.
    :param first_point: the first input point of every voxel, ``(V,)``.
    :param other_points: the input points that are not the first of their voxel, ``(P - V,)``.
    :param origin: the integer coordinates that ``coords`` are shifted by, ``(3,)``: the input coordinates
        of a voxel are ``coords + origin`` (strided layers downsample those, not the shifted ones).
    """

    keys: th.Tensor
    coords: th.Tensor
    batch_index: th.Tensor
    point_to_voxel: th.Tensor
    strides: tuple[int, int, int]
    batch_size: int
    first_point: th.Tensor
    other_points: th.Tensor
    origin: th.Tensor

    @property
    def num_voxels(self) -> int:
        return self.keys.shape[0]


@dataclass
class KernelMap:
    """Neighbour pairs of the kernel offsets, grouped by offset:
    ``out[out_idx[p]] += feat[in_idx[p]] @ W[offset of p]``. In a submanifold map the centre offset (every
    voxel to itself) has no pairs and is a dense matmul; a strided map (:func:`build_strided_kernel_map`)
    has no centre. Paper: https://arxiv.org/abs/2306.06799 (SparseConvNet).

    :param in_idx: input voxel of every pair, ``(P,)``, grouped by offset in kernel order.
    :param out_idx: output voxel of every pair, ``(P,)``.
    :param counts: pairs per offset (27 entries for kernel 3; 0 for the centre).
    :param centre: index of the centre offset, or ``None`` (strided maps).
    :param num_voxels: number of output voxels (the input voxels too in a submanifold map).
    """

    in_idx: th.Tensor
    out_idx: th.Tensor
    counts: list[int]
    centre: int | None
    num_voxels: int

    def segments(self) -> list[tuple[int, int, int]]:
        """``(offset, start, stop)`` of the non-empty pair groups."""
        out, start = [], 0
        for k, c in enumerate(self.counts):
            if c > 0:
                out.append((k, start, start + c))
            start += c
        return out


def voxelize(coords: th.Tensor, batch_index: th.Tensor, batch_size: int) -> VoxelGrid:
    """Unique voxels of integer point coordinates.

    :param coords: integer voxel coordinates of the points, ``(P, 3)`` (any sign).
    :param batch_index: sample index of every point, ``(P,)``.
    :param batch_size: number of samples.
    :return: the :class:`VoxelGrid`.
    """
    coords = coords.long()
    low, high = coords.min(dim=0).values, coords.max(dim=0).values
    # The key layout in Python ints first (no int64 overflow for far-apart or huge coordinates):
    # coordinates shifted to >= 1, so that every neighbour (+-1) stays inside [0, extent): no wrap-around.
    e = [int(h) - int(lo) + 3 for h, lo in zip(high.tolist(), low.tolist(), strict=True)]
    s_z, s_y, s_x = 1, e[2], e[2] * e[1]
    s_b = s_x * e[0]
    if batch_size * s_b >= 2**62:
        raise ValueError(
            f"Voxel grid too large for int64 keys (extent {e} voxels); increase voxel_size or crop the cloud"
        )
    origin = low - 1
    coords = coords - origin
    keys = batch_index.long() * s_b + coords[:, 0] * s_x + coords[:, 1] * s_y + coords[:, 2] * s_z
    unique_keys, point_to_voxel = th.unique(keys, sorted=True, return_inverse=True)
    # Decode coordinates and batch index of each unique voxel from its key.
    b, rem = unique_keys // s_b, unique_keys % s_b
    x, rem = rem // s_x, rem % s_x
    y, z = rem // s_y, rem % s_y
    n_points = point_to_voxel.shape[0]
    point_ids = th.arange(n_points, device=keys.device)
    first = th.full_like(unique_keys, n_points).scatter_reduce_(0, point_to_voxel, point_ids, "amin")
    is_first = th.zeros(n_points, dtype=th.bool, device=keys.device)
    is_first[first] = True
    return VoxelGrid(
        keys=unique_keys,
        coords=th.stack([x, y, z], dim=1),
        batch_index=b,
        point_to_voxel=point_to_voxel,
        strides=(s_x, s_y, s_z),
        batch_size=batch_size,
        first_point=first,
        other_points=(~is_first).nonzero().squeeze(1),
        origin=origin,
    )


def kernel_offsets(kernel_size: int = 3) -> list[tuple[int, int, int]]:
    """Kernel offsets in ``itertools.product`` order (x slowest), e.g. 27 for ``kernel_size=3``. The list is
    symmetric: offset ``len - 1 - k`` is minus offset ``k``."""
    if kernel_size % 2 != 1:
        raise ValueError(f"Submanifold convolution needs an odd kernel size, got {kernel_size}")
    r = kernel_size // 2
    return [(dx, dy, dz) for dx, dy, dz in itertools.product(range(-r, r + 1), repeat=3)]


def build_kernel_map(grid: VoxelGrid, kernel_size: int = 3) -> KernelMap:
    """Neighbour pairs of every kernel offset, by one binary search of the ``key + key(offset)`` queries of
    half the offsets in the sorted voxel keys.

    Submanifold neighbourhoods are symmetric: ``in`` is ``out``'s neighbour at offset ``d`` exactly when
    ``out`` is ``in``'s at ``-d``, so the pairs of ``-d`` are those of ``d`` swapped and only the offsets
    after the centre are searched. Within an offset both index arrays are increasing (keys are sorted), so
    the gathers and scatters of :class:`SparseConv3dFunction` walk memory forwards.
    """
    if kernel_size // 2 > 1:
        raise ValueError("The key layout leaves a margin of one voxel: kernel_size must be 1 or 3")
    s_x, s_y, s_z = grid.strides
    keys, n = grid.keys, grid.num_voxels
    offsets = kernel_offsets(kernel_size)
    centre = offsets.index((0, 0, 0))
    n_offsets = len(offsets)
    half = offsets[centre + 1 :]  # the mirrors of offsets[:centre], in reverse order
    if n == 0 or not half:
        empty = th.zeros(0, dtype=th.long, device=keys.device)
        return KernelMap(empty, empty, [0] * n_offsets, centre, n)
    deltas = th.tensor([dx * s_x + dy * s_y + dz * s_z for dx, dy, dz in half], device=keys.device)
    query = keys[None, :] + deltas[:, None]  # (n_half, V)
    pos = th.searchsorted(keys, query.reshape(-1)).clamp_(max=n - 1).reshape(query.shape)
    found = keys[pos] == query
    counts_half = found.sum(dim=1).tolist()
    # pairs of offset centre + 1 + j: out = the voxel, in = its neighbour (both increasing within j)
    out_half = th.arange(n, device=keys.device).expand_as(pos)[found].split(counts_half)
    in_half = pos[found].split(counts_half)
    # offsets[centre - 1 - j] = -offsets[centre + 1 + j]: the same pairs with in and out swapped
    in_idx = th.cat([*reversed(out_half), *in_half])
    out_idx = th.cat([*reversed(in_half), *out_half])
    counts = [*reversed(counts_half), 0, *counts_half]
    return KernelMap(in_idx, out_idx, counts, centre, n)


def strided_offsets(kernel_size: int = 4) -> list[tuple[int, int, int]]:
    """Offsets of a strided kernel in ``itertools.product`` order (x slowest), as torchsparse lays them out:
    ``range(-(k // 2) + 1, k // 2 + 1)`` per axis, e.g. ``-1, 0, 1, 2`` for ``k = 4`` (64 offsets)."""
    if kernel_size < 1:
        raise ValueError(f"kernel_size must be positive, got {kernel_size}")
    axis = range(-(kernel_size // 2) + 1, kernel_size // 2 + 1)
    return [(dx, dy, dz) for dx, dy, dz in itertools.product(axis, repeat=3)]


def downsample(grid: VoxelGrid, stride: int = 2) -> VoxelGrid:
    """The coarser grid of a strided layer: one voxel per occupied cell ``floor(c / stride)`` of the input
    voxels' coordinates ``c`` (``grid.coords + grid.origin``). Its ``point_to_voxel`` maps each input voxel
    to its cell."""
    if stride < 1:
        raise ValueError(f"stride must be positive, got {stride}")
    return voxelize(
        th.div(grid.coords + grid.origin, stride, rounding_mode="floor"), grid.batch_index, grid.batch_size
    )


def build_strided_kernel_map(
    fine: VoxelGrid, coarse: VoxelGrid, kernel_size: int = 4, stride: int = 2
) -> KernelMap:
    """Pairs of a strided convolution from the voxels of ``fine`` to those of ``coarse`` (:func:`downsample`):
    output ``j`` reads the input voxels ``c = stride * j + d`` for the offsets ``d`` of
    :func:`strided_offsets`, i.e. a dense ``conv3d(stride=stride, padding=kernel_size // 2 - 1)`` evaluated
    at the occupied coarse cells (for ``k = 4, s = 2``: inputs ``2j - 1 ... 2j + 2``, as torchsparse reads
    them).

    Each input voxel is tried only against the offsets of its residue ``r = c mod stride`` per axis (8 of
    the 64 for ``k = 4, s = 2``): such an offset ``d`` puts it in the cell ``floor(c / stride) + e`` with
    ``e = (r - d) / stride`` in ``{-1, 0, 1}``, so the candidate cells' keys are the key of ``floor(c /
    stride)`` plus a step from a small table per residue pattern (the coarse grid's one-voxel margin keeps
    them from wrapping into other rows), looked up by one binary search in the coarse keys. Within an
    offset, inputs and outputs occur at most once and increase, as in :func:`build_kernel_map`."""
    device = fine.keys.device
    axis = [d for d, _, _ in strided_offsets(kernel_size)[:: kernel_size**2]]
    # per residue r = c mod stride: the offsets d = r (mod stride) and the cell steps e = (r - d) / stride,
    # so that the input c = stride * j + d has j = floor(c / stride) + e
    per_residue = [[d for d in axis if (d - r) % stride == 0] for r in range(stride)]
    width = max(len(ds) for ds in per_residue)
    steps = [[(r - d) // stride for d in ds] for r, ds in enumerate(per_residue)]
    if max(abs(e) for es in steps for e in es) > 1:
        raise ValueError(f"kernel_size {kernel_size} reaches more than one cell beyond stride {stride}")
    s_x, s_y, s_z = coarse.strides
    strides = (s_x, s_y, s_z)
    # tables over (residue pattern, combination of one candidate per axis): key step, offset id, validity
    delta, offset, valid = [], [], []
    for residues in itertools.product(range(stride), repeat=3):
        row_delta, row_offset, row_valid = [], [], []
        for combo in itertools.product(range(width), repeat=3):
            ok = all(w < len(per_residue[r]) for r, w in zip(residues, combo, strict=True))
            ds = [per_residue[r][w] if ok else axis[0] for r, w in zip(residues, combo, strict=True)]
            es = [steps[r][w] if ok else 0 for r, w in zip(residues, combo, strict=True)]
            row_delta.append(sum(e * s for e, s in zip(es, strides, strict=True)))
            ix = [d - axis[0] for d in ds]
            row_offset.append((ix[0] * kernel_size + ix[1]) * kernel_size + ix[2])
            row_valid.append(ok)
        delta.append(row_delta)
        offset.append(row_offset)
        valid.append(row_valid)
    delta_t = th.tensor(delta, device=device)
    offset_t = th.tensor(offset, device=device)
    valid_t = th.tensor(valid, device=device)
    c = fine.coords + fine.origin
    q = th.div(c, stride, rounding_mode="floor")
    r = c - stride * q
    pattern = (r[:, 0] * stride + r[:, 1]) * stride + r[:, 2]
    qs = q - coarse.origin
    s_b = s_x * (int(coarse.coords[:, 0].max()) + 2)
    key_q = fine.batch_index * s_b + qs[:, 0] * s_x + qs[:, 1] * s_y + qs[:, 2] * s_z
    query = key_q[:, None] + delta_t[pattern]  # (V, width^3)
    pos = th.searchsorted(coarse.keys, query).clamp_(max=coarse.num_voxels - 1)
    found = ((coarse.keys[pos] == query) & valid_t[pattern]).flatten().nonzero().squeeze(1)
    offset_id = offset_t[pattern].flatten()[found]
    order = th.argsort(offset_id, stable=True)
    found, offset_id = found[order], offset_id[order]
    in_idx = th.div(found, query.shape[1], rounding_mode="floor")
    out_idx = pos.flatten()[found]
    counts = th.bincount(offset_id, minlength=len(axis) ** 3).tolist()
    return KernelMap(in_idx, out_idx, counts, None, coarse.num_voxels)


#: Pairs per gather / GEMM / scatter step on CPU: the gathered rows of one step stay small (a few MB, in
#: cache and below glibc's mmap threshold, so no fresh pages per step). ``None`` on accelerators.
CPU_CHUNK_PAIRS = 8192

#: On CPU, low-precision GEMMs get row counts that are multiples of this: oneDNN builds (JIT-compiles) a
#: kernel per GEMM shape, ~1.5 ms each, and every training batch has new pair counts; with row counts
#: rounded up, the few shapes that occur are built once (tests/test_sparse_conv.py checks the shapes).
CPU_GEMM_ROW_QUANTUM = 256


def _pair_chunks(kmap: KernelMap, device: th.device) -> list[tuple[int, int, int]]:
    """``(offset, start, stop)`` steps over the pairs: whole offsets on accelerators, at most
    :data:`CPU_CHUNK_PAIRS` pairs each on CPU."""
    step = CPU_CHUNK_PAIRS if device.type == "cpu" else None
    return [
        (k, i, min(i + step, b) if step else b)
        for k, a, b in kmap.segments()
        for i in (range(a, b, step) if step else (a,))
    ]


def _window(start: int, stop: int, quantum: int) -> tuple[int, int]:
    """``(s, pad)``: the GEMM rows for ``[start, stop)`` are ``[s, stop)`` plus ``pad`` zero rows, a multiple
    of ``quantum``. The window reaches back over earlier rows (whose results are dropped) where there are
    enough, else zero rows are appended."""
    rows = -(-(stop - start) // quantum) * quantum
    return (stop - rows, 0) if stop >= rows else (start, rows - (stop - start))


def _pad_rows(x: th.Tensor, pad: int) -> th.Tensor:
    return x if pad == 0 else th.cat([x, x.new_zeros(pad, *x.shape[1:])])


def _quantum(x: th.Tensor) -> int:
    """Row quantum of the GEMMs of ``x``: :data:`CPU_GEMM_ROW_QUANTUM` on CPU in bf16 or fp16, else 1."""
    return CPU_GEMM_ROW_QUANTUM if x.device.type == "cpu" and x.dtype in (th.bfloat16, th.float16) else 1


def _row_blocks(n: int, quantum: int) -> list[tuple[int, int]]:
    """Row blocks ``(start, stop)`` of ``n`` rows: one block if ``quantum`` is 1, else blocks of at most
    :data:`CPU_CHUNK_PAIRS` rows."""
    if quantum == 1:
        return [(0, n)]
    return [(a, min(a + CPU_CHUNK_PAIRS, n)) for a in range(0, n, CPU_CHUNK_PAIRS)]


def _dense_mm(x: th.Tensor, w: th.Tensor, out_dtype: th.dtype) -> th.Tensor:
    """``x @ w`` in ``out_dtype``, by row blocks of quantised shapes on low-precision CPU tensors."""
    q = _quantum(x)
    if q == 1:
        return (x @ w).to(out_dtype)
    out = x.new_empty(x.shape[0], w.shape[1], dtype=out_dtype)
    for a, b in _row_blocks(x.shape[0], q):
        s, pad = _window(a, b, q)
        out[a:b] = (_pad_rows(x[s:b], pad) @ w)[a - s : b - s]
    return out


def _dense_t_mm(x: th.Tensor, g: th.Tensor) -> th.Tensor:
    """``x^T @ g``, the sum over rows, by row blocks of quantised shapes on low-precision CPU tensors (the
    extra rows of a window get zero ``g``)."""
    q = _quantum(x)
    if q == 1:
        return x.t() @ g
    total = x.new_zeros(x.shape[1], g.shape[1], dtype=th.promote_types(x.dtype, th.float32))
    for a, b in _row_blocks(x.shape[0], q):
        s, pad = _window(a, b, q)
        g_block = _pad_rows(th.cat([g.new_zeros(a - s, g.shape[1]), g[a:b]]) if s < a else g[a:b], pad)
        total += _pad_rows(x[s:b], pad).t() @ g_block
    return total


def _flat_segments(kmap: KernelMap) -> list[int]:
    """The ``(offset, start, stop)`` pair groups of ``kmap`` as one flat list, for the compiled kernels."""
    return [v for segment in kmap.segments() for v in segment]


def _fused_kernels(f: th.Tensor, feature_dtype: th.dtype, weight_dtype: th.dtype, fused: bool | None) -> Any:
    """The compiled CPU kernels (:mod:`~sb3_pointcloud.common.sparse_conv_kernels`) if they apply: CPU,
    fp32 features and weights, fp32 or bf16 GEMMs. ``fused``: ``None`` uses them where they build (one
    warning where they do not), ``True`` requires them (raises naming what is missing), ``False`` never."""
    if fused is False or f.device.type != "cpu" or f.dtype not in (th.float32, th.bfloat16):
        return None
    if feature_dtype != th.float32 or weight_dtype != th.float32:
        return None
    return load_cpu_kernels() if fused else cpu_kernels_or_none()


def conv_compute_dtype(features: th.Tensor) -> th.dtype:
    """The dtype the GEMMs of :class:`SubMConv3d` run in: autocast's low-precision dtype when autocast is on
    for the features' device (e.g. bf16 from the extractor's ``mixed_precision="bf16"``), else the
    features' own dtype."""
    device_type = features.device.type
    if features.is_floating_point() and th.is_autocast_enabled(device_type):
        return th.get_autocast_dtype(device_type)
    return features.dtype


class SparseConv3dFunction(th.autograd.Function):
    """``out[o] = sum_k feat[in_k] @ weight[k]`` over the pairs of a :class:`KernelMap` (no bias).

    The centre offset of a submanifold map (every voxel to itself) is one dense matmul; the other pairs are
    processed in steps of one gather, one GEMM with that step's offset weight and one ``index_add_`` into
    the output, so no ``(pairs, channels)`` array is ever materialised. The backward does the same with the
    transposed weights (gradient of the features) and accumulates ``feat[in]^T grad[out]`` per offset
    (gradient of the weights). On CPU in bf16, every GEMM's row count is a multiple of
    :data:`CPU_GEMM_ROW_QUANTUM` (a step's window reaches back over earlier pairs, whose products are
    dropped).

    ``compute_dtype`` (e.g. ``th.bfloat16``) is the dtype of the GEMM operands; outputs, accumulation and
    gradients stay in the dtype of ``features`` (fp32 master weights). ``None``: the features' dtype, which
    agrees exactly with a dense ``conv3d`` (tests/test_sparse_conv.py).

    Paper: https://arxiv.org/abs/2306.06799 (SparseConvNet backbone)
    """

    @staticmethod
    def forward(
        ctx: Any,
        features: th.Tensor,
        weight: th.Tensor,
        kmap: KernelMap,
        compute_dtype: th.dtype | None = None,
        fused_kernel: bool | None = None,
    ) -> th.Tensor:
        dtype = features.dtype if compute_dtype is None else compute_dtype
        with th.autocast(features.device.type, enabled=False):  # dtypes are chosen here, not by autocast
            f, w = features.to(dtype).contiguous(), weight.to(dtype).contiguous()
            kernels = _fused_kernels(f, features.dtype, weight.dtype, fused_kernel)
            if kmap.centre is None:
                out = features.new_zeros(kmap.num_voxels, w.shape[2])
            else:
                out = _dense_mm(f, w[kmap.centre], features.dtype)
            if kernels is not None:
                kernels.gather_gemm_scatter(
                    f, w, kmap.in_idx, kmap.out_idx, _flat_segments(kmap), out, FUSED_BLOCK_ROWS
                )
            else:
                q = _quantum(f)
                for k, a, b in _pair_chunks(kmap, features.device):
                    s, pad = _window(a, b, q)
                    rows = _pad_rows(f.index_select(0, kmap.in_idx[s:b]), pad) @ w[k]
                    out.index_add_(0, kmap.out_idx[a:b], rows[a - s : b - s].to(out.dtype))
        ctx.save_for_backward(f, w)
        ctx.kmap, ctx.dtypes, ctx.kernels = kmap, (features.dtype, weight.dtype), kernels
        return out

    @staticmethod
    def backward(
        ctx: Any, grad_out: th.Tensor
    ) -> tuple[th.Tensor | None, th.Tensor | None, None, None, None]:
        f, w = ctx.saved_tensors
        kmap: KernelMap = ctx.kmap
        feature_dtype, weight_dtype = ctx.dtypes
        need_f, need_w = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        grad_f = grad_w = None
        with th.autocast(f.device.type, enabled=False):
            g = grad_out.contiguous().to(f.dtype)
            q = _quantum(g)
            w_t = w.transpose(1, 2).contiguous()
            if need_f:
                grad_f = (
                    f.new_zeros(f.shape, dtype=feature_dtype)
                    if kmap.centre is None
                    else _dense_mm(g, w_t[kmap.centre], feature_dtype)
                )
            if need_w:
                grad_w = th.zeros(w.shape, dtype=weight_dtype, device=w.device)
                if kmap.centre is not None:
                    grad_w[kmap.centre] = _dense_t_mm(f, g)
            if ctx.kernels is not None:  # the same pairs, read the other way round
                segments = _flat_segments(kmap)
                if need_f:
                    ctx.kernels.gather_gemm_scatter(
                        g, w_t, kmap.out_idx, kmap.in_idx, segments, grad_f, FUSED_BLOCK_ROWS
                    )
                if need_w:
                    ctx.kernels.weight_grad(
                        f, g, kmap.in_idx, kmap.out_idx, segments, grad_w, FUSED_BLOCK_ROWS
                    )
                return grad_f, grad_w, None, None, None
            for k, a, b in _pair_chunks(kmap, f.device):
                s, pad = _window(a, b, q)
                g_rows = _pad_rows(g.index_select(0, kmap.out_idx[s:b]), pad)
                if need_f:
                    assert grad_f is not None
                    g_f = (g_rows @ w_t[k])[a - s : b - s]
                    grad_f.index_add_(0, kmap.in_idx[a:b], g_f.to(feature_dtype))
                if need_w:
                    assert grad_w is not None
                    g_rows[: a - s] = 0  # the window's rows before the step belong to other pairs
                    grad_w[k] += _pad_rows(f.index_select(0, kmap.in_idx[s:b]), pad).t() @ g_rows
        return grad_f, grad_w, None, None, None


class VoxelMaxFunction(th.autograd.Function):
    """Per-voxel max of point features, the result of ``scatter_reduce(..., "amax")`` with its gradient
    (split evenly between tied points), but cheaper: most voxels hold one point, so the first point of
    every voxel is gathered and only the other points are reduced into it.

    Paper: https://arxiv.org/abs/2306.06799 (SparseConvNet: one feature per voxel)
    """

    @staticmethod
    def forward(ctx: Any, feats: th.Tensor, grid: VoxelGrid) -> th.Tensor:
        first, rest = grid.first_point, grid.other_points
        out = feats.index_select(0, first)
        rest_voxel = grid.point_to_voxel.index_select(0, rest)
        if rest.numel() > 0:
            with warnings.catch_warnings():  # index_reduce is marked beta; only amax of plain rows is used
                warnings.filterwarnings("ignore", message="index_reduce")
                out.index_reduce_(0, rest_voxel, feats.index_select(0, rest), "amax")
        ctx.save_for_backward(feats, out)
        ctx.grid = grid
        return out

    @staticmethod
    def backward(ctx: Any, grad_out: th.Tensor) -> tuple[th.Tensor, None]:
        feats, out = ctx.saved_tensors
        grid: VoxelGrid = ctx.grid
        first, rest = grid.first_point, grid.other_points
        rest_voxel = grid.point_to_voxel.index_select(0, rest)
        first_wins = feats.index_select(0, first) == out
        rest_wins = feats.index_select(0, rest) == out.index_select(0, rest_voxel)
        ties = first_wins.to(grad_out.dtype).index_add_(0, rest_voxel, rest_wins.to(grad_out.dtype))
        share = grad_out / ties
        grad = th.zeros_like(feats)
        grad[first] = share * first_wins
        grad[rest] = share.index_select(0, rest_voxel) * rest_wins
        return grad, None


def voxel_max(feats: th.Tensor, grid: VoxelGrid) -> th.Tensor:
    """Max of the point features ``(P, C)`` per voxel of ``grid``, ``(V, C)`` (repeated points cannot move
    it); gradient as ``scatter_reduce(..., "amax")``'s."""
    return VoxelMaxFunction.apply(feats, grid)


def sample_max(voxel_feats: th.Tensor, grid: VoxelGrid) -> th.Tensor:
    """Global max-pool of voxel features ``(V, C)`` per sample, ``(B, C)``. The voxels of a sample are
    contiguous (the batch index leads the sorted keys), so they are laid out as a padded
    ``(B, max voxels, C)`` block and reduced with ``max(dim=1)``, whose gradient goes to the winning voxel
    only (no ``(V, C)`` comparison in the backward). Every sample has at least one voxel."""
    counts = th.bincount(grid.batch_index, minlength=grid.batch_size)
    starts = counts.cumsum(0) - counts
    rank = th.arange(grid.num_voxels, device=voxel_feats.device) - starts[grid.batch_index]
    width = int(counts.max()) if grid.num_voxels else 0
    dense = voxel_feats.new_full((grid.batch_size, max(width, 1), voxel_feats.shape[1]), -th.inf)
    dense = dense.index_put((grid.batch_index, rank), voxel_feats)
    return dense.max(dim=1).values


class SubMConv3d(nn.Module):
    """Submanifold sparse 3D convolution (stride 1): output sites are the input voxels.

    Paper: https://arxiv.org/abs/2306.06799 (SparseConvNet backbone, Appendix A).

    :param in_channels: input feature channels.
    :param out_channels: output feature channels.
    :param kernel_size: 1 or 3.
    :param bias: whether to add a learned bias.
    :param fused_kernel: on CPU, run the off-centre pairs with the compiled gather-GEMM-scatter kernel
        (:mod:`~sb3_pointcloud.common.sparse_conv_kernels`): ``None`` where it builds (else one warning and
        the pure-PyTorch steps), ``True`` always (an error names what is missing), ``False`` never. Same
        outputs either way, up to the order of float additions.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 3,
        bias: bool = True,
        fused_kernel: bool | None = None,
    ):
        super().__init__()
        self.kernel_size = kernel_size
        self.fused_kernel = fused_kernel
        n_offsets = len(kernel_offsets(kernel_size))
        self.weight = nn.Parameter(th.empty(n_offsets, in_channels, out_channels))
        self.bias = nn.Parameter(th.zeros(out_channels)) if bias else None
        # Same fan-in scaling as nn.Conv3d's default init.
        bound = 1.0 / math.sqrt(in_channels * n_offsets)
        nn.init.uniform_(self.weight, -bound, bound)

    def forward(self, features: th.Tensor, kmap: KernelMap) -> th.Tensor:
        """Output features ``(V, out_channels)`` at the input voxels; the GEMMs run in
        :func:`conv_compute_dtype` (bf16 under bf16 autocast), the output is in the features' dtype."""
        out = SparseConv3dFunction.apply(
            features, self.weight, kmap, conv_compute_dtype(features), self.fused_kernel
        )
        return out if self.bias is None else out + self.bias


class StridedConv3d(nn.Module):
    """Regular (not submanifold) sparse 3D convolution with a stride, as torchsparse's ``spnn.Conv3d(c_in,
    c_out, kernel_size=4, stride=2)`` in the paper's released SparseCNN: each layer halves the grid
    (:func:`downsample`), and output ``j`` sums ``feat[c] @ W[d]`` over the input voxels ``c = 2j + d``
    (:func:`build_strided_kernel_map`). No bias by default, as torchsparse's.

    Output sites: the cells that hold an input voxel (``floor(c / 2)``, MinkowskiEngine's and torchsparse's
    rule when kernel = stride). torchsparse 1.x, for a kernel larger than the stride, also creates the cells
    one step beyond on the far side that the kernel's footprint touches, some of which read no input; those
    are not made here.

    Paper: https://arxiv.org/abs/2306.06799 (SparseConvNet; the released code's ``SparseCNN``).

    :param in_channels: input feature channels.
    :param out_channels: output feature channels.
    :param kernel_size: kernel edge (4 in the paper's code).
    :param stride: grid downsampling factor (2).
    :param bias: whether to add a learned bias.
    :param fused_kernel: as :class:`SubMConv3d`'s.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 4,
        stride: int = 2,
        bias: bool = False,
        fused_kernel: bool | None = None,
    ):
        super().__init__()
        self.kernel_size, self.stride, self.fused_kernel = kernel_size, stride, fused_kernel
        n_offsets = len(strided_offsets(kernel_size))
        self.weight = nn.Parameter(th.empty(n_offsets, in_channels, out_channels))
        self.bias = nn.Parameter(th.zeros(out_channels)) if bias else None
        bound = 1.0 / math.sqrt(in_channels * n_offsets)  # nn.Conv3d's default fan-in scaling
        nn.init.uniform_(self.weight, -bound, bound)

    def forward(self, features: th.Tensor, kmap: KernelMap) -> th.Tensor:
        """Output features ``(V_coarse, out_channels)`` at the voxels of the coarse grid of ``kmap``."""
        out = SparseConv3dFunction.apply(
            features, self.weight, kmap, conv_compute_dtype(features), self.fused_kernel
        )
        return out if self.bias is None else out + self.bias


def spconv_available() -> bool:
    """Whether ``spconv.pytorch`` can be imported (the optional CUDA backend)."""
    try:
        import spconv.pytorch  # noqa: F401
    except ImportError:
        return False
    return True


def require_spconv() -> Any:
    """Import ``spconv.pytorch`` or raise a clear error."""
    try:
        import spconv.pytorch as spconv
    except ImportError as e:
        raise ImportError(
            "backend='spconv' needs spconv (e.g. `pip install spconv-cu120`, matching your CUDA); "
            "use backend='torch' for the pure-PyTorch sparse convolution"
        ) from e
    return spconv


def spconv_tensor(features: th.Tensor, grid: VoxelGrid) -> Any:
    """Wrap voxel features into a ``spconv.pytorch.SparseConvTensor`` (CUDA only)."""
    spconv = require_spconv()
    if features.device.type != "cuda":
        raise RuntimeError("backend='spconv' runs on CUDA only; use backend='torch' on CPU")
    indices = th.cat([grid.batch_index[:, None], grid.coords], dim=1).int()
    spatial_shape = (grid.coords.max(dim=0).values + 2).tolist()
    return spconv.SparseConvTensor(features, indices, spatial_shape, grid.batch_size)


class VoxelGridCache:
    """The voxel grids and kernel maps of the last few point tensors, so that encoders which see the same
    points build them once: DrQ encodes the next observations with the online and the target encoder, and
    re-encodes the first rows of the augmented observations for the actor.

    A grid depends on the xyz coordinates only. An entry is a candidate for the *same* tensor object (held by
    a weak reference) or for a leading slice of it (same storage, start and strides), which gets the chunks
    lying wholly inside the slice; a candidate is used only if its stored copy of the coordinates equals the
    tensor's (``torch.equal``), so in-place changes, even through shared numpy memory, are never missed.

    :param size: number of tensors remembered.
    """

    def __init__(self, size: int = 4):
        self.size = size
        self._entries: list[tuple[weakref.ref, tuple, th.Tensor, list[Any]]] = []

    def lookup(self, points: th.Tensor, params: tuple) -> list[Any]:
        """Cached chunk entries (tuples whose first item is the ``slice`` of sample rows they cover, in
        order from row 0) for the ``(B, N, C)`` ``points``; ``[]`` if none."""
        self._entries = [e for e in self._entries if e[0]() is not None]
        for ref, key, xyz, chunks in self._entries:
            base = ref()
            if base is None or key != params:
                continue
            if base is not points and not (
                points.data_ptr() == base.data_ptr()
                and points.device == base.device
                and points.dtype == base.dtype
                and points.stride() == base.stride()
                and points.shape[1:] == base.shape[1:]
                and points.shape[0] <= base.shape[0]
            ):
                continue
            inside = [c for c in chunks if c[0].stop <= points.shape[0]]
            rows = inside[-1][0].stop if inside else 0
            if rows and th.equal(xyz[:rows], points[:rows, :, :3]):
                return inside
        return []

    def store(self, points: th.Tensor, params: tuple, chunks: list[Any]) -> None:
        """Remember the chunk entries of ``points`` (see :meth:`lookup`)."""
        entry = (weakref.ref(points), params, points[..., :3].detach().clone(), chunks)
        self._entries = [entry, *self._entries][: self.size]

    def clear(self) -> None:
        self._entries = []


#: Shared by every :class:`~sb3_pointcloud.common.torch_layers.SparseConvExtractor` of the process.
VOXEL_GRID_CACHE = VoxelGridCache()
