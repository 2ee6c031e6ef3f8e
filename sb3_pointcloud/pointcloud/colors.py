"""Point colours shared by the viewer and the TensorBoard callback (numpy only, no matplotlib).

- Groups: :data:`GROUP_COLORS`, ground grey ``(0.6, 0.6, 0.6)``, agent orange, object blue, robot green,
  target red, points of unknown group near-black; other groups take :data:`EXTRA_COLORS` in order.
- Frames of a stacked cloud and heights: ``viridis`` (oldest frame / lowest point dark purple, newest /
  highest yellow).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

UNKNOWN_GROUP = "unknown"
GROUP_COLORS: dict[str, tuple[float, float, float]] = {
    "ground": (0.6, 0.6, 0.6),
    "agent": (1.0, 0.5, 0.05),
    "object": (0.12, 0.47, 0.71),
    "robot": (0.17, 0.63, 0.17),
    "target": (0.84, 0.15, 0.16),
    UNKNOWN_GROUP: (0.1, 0.1, 0.1),
}
# matplotlib's tab10 purple, brown, pink, olive, cyan: for groups not in GROUP_COLORS.
EXTRA_COLORS: tuple[tuple[float, float, float], ...] = (
    (0.58, 0.40, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.47, 0.76),
    (0.74, 0.74, 0.13),
    (0.09, 0.75, 0.81),
)
# viridis at 0, 1/4, 1/2, 3/4, 1 (linear interpolation in between is close to matplotlib's).
_VIRIDIS = np.array(
    [
        [0.267, 0.005, 0.329],
        [0.229, 0.322, 0.546],
        [0.128, 0.567, 0.551],
        [0.369, 0.789, 0.383],
        [0.993, 0.906, 0.144],
    ]
)


def viridis(t: np.ndarray) -> np.ndarray:
    """``(P, 3)`` viridis colours of values ``t`` in [0, 1]."""
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0) * (len(_VIRIDIS) - 1)
    low = np.minimum(t.astype(np.int64), len(_VIRIDIS) - 2)
    frac = (t - low)[:, None]
    return ((1 - frac) * _VIRIDIS[low] + frac * _VIRIDIS[low + 1]).astype(np.float32)


def group_color(name: str, names: Sequence[str] = ()) -> tuple[float, float, float]:
    """The colour of group ``name``: :data:`GROUP_COLORS`, else an extra colour chosen by the group's rank
    among the unlisted names of ``names``."""
    if name in GROUP_COLORS:
        return GROUP_COLORS[name]
    others = [n for n in names if n not in GROUP_COLORS]
    rank = others.index(name) if name in others else len(others)
    return EXTRA_COLORS[rank % len(EXTRA_COLORS)]


def group_colors(groups: np.ndarray, group_names: Sequence[str]) -> np.ndarray:
    """``(P, 3)`` colours of points with group indices ``groups`` into ``group_names`` (``-1``: unknown)."""
    table = np.array(
        [group_color(n, group_names) for n in group_names] + [GROUP_COLORS[UNKNOWN_GROUP]], dtype=np.float32
    )
    groups = np.asarray(groups)
    return table[np.where((groups >= 0) & (groups < len(group_names)), groups, len(group_names))]


def frame_colors(frame_ids: np.ndarray, num_frames: int) -> np.ndarray:
    """``(P, 3)`` colours of points by frame id (oldest dark purple, newest yellow)."""
    ids = np.clip(np.asarray(frame_ids), 0, max(num_frames - 1, 0))
    return viridis(ids / max(num_frames - 1, 1))


def height_colors(xyz: np.ndarray) -> np.ndarray:
    """``(P, 3)`` colours by height ``z`` (for clouds without colour channels)."""
    z = np.asarray(xyz)[:, 2] if len(xyz) else np.zeros(0)
    span = float(np.ptp(z)) if len(z) else 0.0
    return viridis((z - z.min()) / span if span > 0 else np.full(len(z), 0.5))
