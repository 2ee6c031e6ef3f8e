"""Channel layout of a point-cloud observation, discoverable from its observation space.

A point-cloud observation is a float32 array of shape ``(k * N, C_frame + k_onehot)``: ``N`` points per
frame, ``k`` stacked frames concatenated along the points axis (oldest first), each point carrying
``C_frame`` per-point channels (always ``x y z`` first, then e.g. ``r g b`` in [0, 1], then optional
segmentation channels) and, when ``k > 1``, a one-hot frame id (``frame0`` = oldest).

:class:`PointCloudBox` is a :class:`gymnasium.spaces.Box` that carries this layout, so extractors,
augmentations and replay buffers can find the xyz / rgb / frame channels without being told.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from gymnasium import spaces

XYZ = ("x", "y", "z")
RGB = ("r", "g", "b")
#: The entries of a Dict observation: the cloud and the proprioceptive state (every other entry is state)
POINTS_KEY = "points"
STATE_KEY = "state"


@dataclass(frozen=True)
class PointCloudLayout:
    """Which channel means what in a ``(frame_stack * points_per_frame, num_channels)`` cloud.

    :param frame_channels: names of the per-point channels of one frame, ``x y z`` first.
    :param points_per_frame: fixed number of points of one frame (``N``).
    :param frame_stack: number of stacked frames ``k``; a one-hot frame id is appended when ``k > 1``.
    """

    frame_channels: tuple[str, ...]
    points_per_frame: int
    frame_stack: int = 1
    extra: dict = field(default_factory=dict, compare=False, hash=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "frame_channels", tuple(self.frame_channels))
        if tuple(self.frame_channels[:3]) != XYZ:
            raise ValueError(f"The first three channels must be x, y, z, got {self.frame_channels[:3]}")
        if len(set(self.frame_channels)) != len(self.frame_channels):
            raise ValueError(f"Duplicate channel names: {self.frame_channels}")
        if self.points_per_frame <= 0:
            raise ValueError(f"points_per_frame must be positive, got {self.points_per_frame}")
        if self.frame_stack <= 0:
            raise ValueError(f"frame_stack must be positive, got {self.frame_stack}")

    @property
    def frame_id_channels(self) -> tuple[str, ...]:
        return tuple(f"frame{i}" for i in range(self.frame_stack)) if self.frame_stack > 1 else ()

    @property
    def channel_names(self) -> tuple[str, ...]:
        """All channels of the stacked observation, in order."""
        return self.frame_channels + self.frame_id_channels

    @property
    def num_channels(self) -> int:
        return len(self.channel_names)

    @property
    def num_points(self) -> int:
        """Points of the whole stacked observation (``k * N``)."""
        return self.points_per_frame * self.frame_stack

    @property
    def shape(self) -> tuple[int, int]:
        return (self.num_points, self.num_channels)

    def index(self, name: str) -> int:
        return self.channel_names.index(name)

    def slice_of(self, names: Sequence[str]) -> slice | None:
        """The contiguous slice holding ``names`` in order, or ``None`` if absent."""
        if not all(n in self.channel_names for n in names):
            return None
        start = self.index(names[0])
        if tuple(self.channel_names[start : start + len(names)]) != tuple(names):
            raise ValueError(f"Channels {names} are not contiguous in {self.channel_names}")
        return slice(start, start + len(names))

    @property
    def xyz_slice(self) -> slice:
        return slice(0, 3)

    @property
    def rgb_slice(self) -> slice | None:
        return self.slice_of(RGB)

    @property
    def frame_id_slice(self) -> slice | None:
        if self.frame_stack == 1:
            return None
        return slice(len(self.frame_channels), self.num_channels)

    def stacked(self, frame_stack: int) -> PointCloudLayout:
        """Layout after stacking ``frame_stack`` frames of this (single-frame) layout."""
        if self.frame_stack != 1:
            raise ValueError("Cannot stack an already stacked layout")
        return PointCloudLayout(self.frame_channels, self.points_per_frame, frame_stack, dict(self.extra))


class PointCloudBox(spaces.Box):
    """A float32 ``Box((k * N, C))`` that knows its :class:`PointCloudLayout` (``space.layout``)."""

    def __init__(self, layout: PointCloudLayout, low: float = -np.inf, high: float = np.inf, seed=None):
        self.layout = layout
        super().__init__(low=low, high=high, shape=layout.shape, dtype=np.float32, seed=seed)

    def __repr__(self) -> str:
        return f"PointCloudBox({self.shape}, channels={' '.join(self.layout.channel_names)})"

    def __eq__(self, other) -> bool:
        return super().__eq__(other) and getattr(other, "layout", None) == self.layout

    def __hash__(self) -> int:  # Box is unhashable through __eq__; keep parity with it
        return id(self)

    def __setstate__(self, state) -> None:
        super().__setstate__(state)


def get_layout(space: spaces.Space) -> PointCloudLayout | None:
    """The layout of a point-cloud space, or of the ``"points"`` entry of a Dict space."""
    if isinstance(space, spaces.Dict) and "points" in space.spaces:
        space = space["points"]
    return getattr(space, "layout", None)


def default_layout(space: spaces.Space) -> PointCloudLayout:
    """Layout of a plain ``Box((N, C))``: xyz first, rgb next if ``C >= 6``, single frame."""
    layout = get_layout(space)
    if layout is not None:
        return layout
    if isinstance(space, spaces.Dict):
        if "points" not in space.spaces:
            raise ValueError(f"A Dict point-cloud space needs a 'points' key, got keys {list(space.spaces)}")
        space = space["points"]
    if not isinstance(space, spaces.Box) or len(space.shape) != 2 or space.shape[1] < 3:
        raise ValueError(f"Expected a point-cloud Box of shape (N, C>=3), got {space}")
    n, c = space.shape
    names = list(XYZ) + (list(RGB) if c >= 6 else []) + [f"f{i}" for i in range(c - (6 if c >= 6 else 3))]
    return PointCloudLayout(tuple(names), n, 1)
