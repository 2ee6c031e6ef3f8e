"""Point-cloud frame stacking (paper Sec. 3.2, "point frame stacking").

Unlike image frame stacking (channels concatenated), clouds of ``k`` time steps are concatenated along
the points axis, and every point gets a one-hot id of the frame it came from, so the network can tell
the time steps apart: ``k`` frames of ``(N, C)`` → ``(k * N, C + k)``, oldest frame first (``frame0``).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import numpy as np


def stack_frames(frames: Sequence[np.ndarray]) -> np.ndarray:
    """Stack ``k`` clouds ``(N, C)`` (oldest first) into ``(k * N, C + k)`` with one-hot frame ids.

    A single frame is returned unchanged (a one-hot id of one frame would be a constant channel).
    """
    k = len(frames)
    if k == 0:
        raise ValueError("stack_frames needs at least one frame")
    shape = frames[0].shape
    if len(shape) != 2 or any(f.shape != shape for f in frames):
        raise ValueError(f"All frames must share one (N, C) shape, got {[f.shape for f in frames]}")
    if k == 1:
        return np.asarray(frames[0], dtype=np.float32)
    n, c = shape
    out = np.zeros((k, n, c + k), dtype=np.float32)
    out[:, :, :c] = np.stack(frames)
    out[np.arange(k), :, c + np.arange(k)] = 1.0
    return out.reshape(k * n, c + k)


class FrameStacker:
    """Rolling stack of the last ``k`` clouds; :meth:`reset` fills it with copies of the first frame, so a
    stack never mixes two episodes.

    :param num_frames: ``k``.
    :param common_origin: express every stacked frame in one origin, the newest frame's, instead of each
        frame's own (each frame's xyz shifted by ``origin_i - origin_newest``; the first three channels are
        xyz). A cloud centred on a tracking camera (the ``"camera_xy"`` frame) then keeps the body's motion
        between the frames; with a fixed camera, or in the world frame, nothing changes.
    """

    def __init__(self, num_frames: int, common_origin: bool = False):
        if num_frames < 1:
            raise ValueError(f"num_frames must be >= 1, got {num_frames}")
        self.num_frames = num_frames
        self.common_origin = common_origin
        self._frames: deque[np.ndarray] = deque(maxlen=num_frames)
        self._origins: deque[np.ndarray] = deque(maxlen=num_frames)

    def reset(self, frame: np.ndarray, origin: np.ndarray | None = None) -> np.ndarray:
        self._frames.clear()
        self._origins.clear()
        self._frames.extend([frame] * self.num_frames)
        self._origins.extend([self._origin(origin)] * self.num_frames)
        return self._stack()

    def push(self, frame: np.ndarray, origin: np.ndarray | None = None) -> np.ndarray:
        if not self._frames:
            raise RuntimeError("FrameStacker.push called before reset")
        self._frames.append(frame)
        self._origins.append(self._origin(origin))
        return self._stack()

    def _origin(self, origin: np.ndarray | None) -> np.ndarray:
        if origin is None:
            if self.common_origin:
                raise ValueError("common_origin stacking needs each frame's origin")
            return np.zeros(3, dtype=np.float32)
        return np.asarray(origin, dtype=np.float32).reshape(3)

    def _stack(self) -> np.ndarray:
        frames = list(self._frames)
        if self.common_origin:
            newest = self._origins[-1]
            frames = [_shifted(f, o - newest) for f, o in zip(frames, self._origins, strict=True)]
        return stack_frames(frames)


def _shifted(frame: np.ndarray, offset: np.ndarray) -> np.ndarray:
    if not offset.any():
        return frame
    out = np.array(frame, dtype=np.float32)
    out[:, :3] += offset
    return out
