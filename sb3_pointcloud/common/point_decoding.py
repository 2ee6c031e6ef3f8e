"""CPU decoding of compact point frames into SB3's float32 ``(..., N, C)`` layout, compiled with numba.

:class:`~sb3_pointcloud.common.buffers.PointCloudReplayBuffer` stores a frame's channels in a few compact
groups (int16 xyz with a per-frame scale, uint8 colours, ...). A sampled observation interleaves them
again, channels last. numpy and torch do that interleave as strided element copies, 2-3x slower than the
row copies of SB3's own buffers; a compiled loop whose channel counts are compile-time constants writes
each output row once, faster than SB3 (``benchmarks/replay_buffer.py``). Paper:
https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import numpy as np


@functools.cache
def numba_available() -> bool:
    """Whether numba can be imported (a core dependency; without it the buffer decodes with torch)."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


#: One run of channels: (stored frames ``(F, N, c)``, frame index per output frame ``(M,)``, float32
#: scales ``(F,)`` per frame or ``(1,)``, first channel in ``src``, channel count, first output channel)
Run = tuple[np.ndarray, np.ndarray, np.ndarray, int, int, int]


@functools.cache
def fused_kernel(layout: tuple[tuple[int, int, int, bool], ...]) -> Callable[..., None]:
    """A compiled ``kernel(out, srcs, cells, scales)`` that writes every output row once:

    ``out[b, p, out_start + j] = float32(srcs[r][cells[r][b], p, src_start + j]) * scale_r`` for every run
    ``r = (count, src_start, out_start, per_frame_scale)`` of ``layout`` and ``j < count``, with
    ``scale_r = scales[r][cells[r][b]]`` (per-frame scale) or ``scales[r][0]``.

    The loop body is generated with the channel offsets as literals (one statement per output channel),
    so that the compiled row loop has no inner loops or branches; it is compiled on first use of a layout
    (about a second) and cached for the process.
    """
    import numba

    lines = ["def kernel(out, srcs, cells, scales):", "    for b in range(out.shape[0]):"]
    for r, (_, _, _, per_frame) in enumerate(layout):
        lines.append(f"        cell{r} = cells[{r}][b]")
        lines.append(f"        scale{r} = scales[{r}][{f'cell{r}' if per_frame else 0}]")
    lines.append("        for p in range(out.shape[1]):")
    for r, (count, src_start, out_start, _) in enumerate(layout):
        for j in range(count):
            value = f"np.float32(srcs[{r}][cell{r}, p, {src_start + j}]) * scale{r}"
            lines.append(f"            out[b, p, {out_start + j}] = {value}")
    namespace: dict[str, Any] = {"np": np}
    exec(compile("\n".join(lines), f"<point_decoding kernel {layout}>", "exec"), namespace)
    return numba.njit(nogil=True, boundscheck=False, error_model="numpy")(namespace["kernel"])


def decode_runs(out: np.ndarray, runs: list[Run]) -> None:
    """Write every run's channels of its frames, times their scale, into the float32 ``out`` ``(M, N, C)``
    (C-contiguous; ``M`` = length of every run's frame index)."""
    layout = tuple(
        (count, src_start, out_start, scales.shape[0] > 1)
        for _, _, scales, src_start, count, out_start in runs
    )
    srcs = tuple(run[0] for run in runs)
    cells = tuple(run[1] for run in runs)
    scales = tuple(run[2] for run in runs)
    fused_kernel(layout)(out, srcs, cells, scales)
