"""Memory-light replay buffer for point-cloud observations.

A stacked point-cloud observation ``(k * N, C)`` repeats ``k - 1`` of its frames in the next observation
and in the next ``k - 1`` transitions, and SB3's buffers store every observation twice (``obs`` and
``next_obs``) in float32. :class:`PointCloudReplayBuffer` stores each frame once, in a ring of compact
frames, and every transition keeps ``2 k`` indices into that ring (``k`` for ``obs``, ``k`` for
``next_obs``). Observations are rebuilt at sample time, so :meth:`~PointCloudReplayBuffer.sample` returns
the same tensors as SB3's ``ReplayBuffer`` / ``DictReplayBuffer`` up to the quantisation bounds below.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import DictReplayBufferSamples, ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_pointcloud.common.point_decoding import decode_runs, numba_available
from sb3_pointcloud.pointcloud.layout import POINTS_KEY, PointCloudLayout, default_layout

try:
    # Check memory used by replay buffer when possible (as SB3 does)
    import psutil
except ImportError:
    psutil = None

_INT16_MAX = 32767
_UNIT_SCALE = np.ones(1, dtype=np.float32)


def _available_memory() -> int | None:
    """Available memory in bytes: psutil as in SB3, else Linux's MemAvailable, else unknown."""
    if psutil is not None:
        return int(psutil.virtual_memory().available)
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


class PointCloudReplayBuffer(ReplayBuffer):
    """
    Replay buffer for (stacked) point-cloud observations that stores every frame once, compactly.

    Drop-in for SB3's ``ReplayBuffer`` (Box obs) and ``DictReplayBuffer`` (Dict obs with a ``"points"``
    entry): pass ``replay_buffer_class=PointCloudReplayBuffer`` to ``SAC`` (or ``DrQ``). Paper:
    https://arxiv.org/abs/2306.06799

    Storage, per frame (``N`` points); a sampled value differs from the added one by at most:

    - ``x y z``: int16 with one float32 scale per frame, ``s = max |xyz| / 32767`` over the frame's
      points, absolute error <= ``s / 2 = max |xyz| / 65534`` (+ float32 rounding): 0.15 mm for a cloud
      within 10 m; or, with ``xyz_bound=B``, the fixed scale ``B / 32767``, absolute error <= ``B / 65534``
      (values outside ``[-B, B]`` are clipped, with a warning). A frame whose step ``s`` exceeds
      ``max_xyz_step`` (default 1 mm, i.e. a point beyond 32.8 m: a far outlier coarsens the whole frame)
      gives a warning, once per buffer.
    - ``r g b`` (clipped to [0, 1]): uint8, absolute error <= 1/510 (+ float32 rounding). With xyz, 9 bytes
      per point instead of SB3's 2 x 24.
    - integer channels (``integer_channels``; by default those whose name starts with ``"seg"`` or that
      ``layout.extra["integer_channels"]`` lists): uint8 when the space bounds fit in [0, 255], else
      int16, exact; a non-integer or out-of-range value raises ``ValueError``.
    - other channels: float16 (relative error <= 2**-11).
    - one-hot frame ids and channels the observation space fixes (``low == high``): not stored, rebuilt
      at sample time (an observation outside its space is not detected there).

    Non-finite values (NaN, inf) in any stored channel or in a Dict observation's other entries
    (``"state"``), and observations of the wrong shape, raise ``ValueError`` at ``add``, before anything
    of the transition is written: nothing is stored silently wrong, and nothing stored is overwritten.

    Frame sharing: ``obs`` reuses the frames of the previous ``next_obs`` of the same env when the two
    are equal (checked exactly on the float32 arrays, so a reset, or a new ``learn()`` call, is detected
    without trusting ``done``), and ``next_obs`` reuses the ``k - 1`` newest frames of ``obs`` when they
    equal its ``k - 1`` oldest ones (point frame-stacking semantics); any other frame is stored anew
    (equal consecutive frames of one stack, as in a reset stack, once). So a sampled observation is
    always the one that was added, within the bounds above, whatever the stacking of the env; with the
    stacking of ``sb3_pointcloud`` a step stores one frame and an episode start one more. The frame
    ring starts at ``n_envs * (buffer_size // n_envs + frame_stack + 1)`` frames plus
    ``frame_headroom`` of that, and grows (by 25 %) when a frame that a live transition references would
    be overwritten (many short episodes, or stacks without frame-stacking structure).

    Sampling draws the same ``np.random.randint`` indices as SB3's buffers and returns the same
    ``ReplayBufferSamples`` / ``DictReplayBufferSamples``. Only the sampled frames are gathered
    (compact) and decoded: with torch on the buffer's device when it is not the CPU (compact data
    travels), with compiled numba loops on CPU (:mod:`sb3_pointcloud.common.point_decoding`; torch when
    numba is missing). Both decoders give bit-identical samples.

    ``optimize_memory_usage`` is accepted for signature compatibility and ignored: frames are never
    duplicated anyway, and timeouts are always supported.

    n-step returns (``n_steps > 1``, as SB3's ``NStepReplayBuffer``; DrQ-v2 uses 3): a sample of step ``t``
    returns ``r_t + gamma r_(t+1) + ... + gamma^(m-1) r_(t+m-1)`` as its reward, the next observation and
    ``done`` of step ``t+m-1`` and ``discounts = gamma^m``, where ``m <= n`` stops at the episode's end
    (termination or timeout) and at the newest transition (whose successor is not stored yet). Nothing more
    is stored: the sums are taken at sample time. ``DrQ(n_steps=n)`` passes ``n`` and its ``gamma``.

    :param buffer_size: Max number of transitions in the buffer (split over the envs, as in SB3)
    :param observation_space: a point-cloud ``Box((k * N, C))`` (ideally a ``PointCloudBox``), or a
        ``Dict`` with a ``"points"`` point-cloud entry and other ``Box`` entries (e.g. ``"state"``),
        the latter stored as in SB3 (their own dtype, ``obs`` and ``next_obs``)
    :param action_space: Action space
    :param device: PyTorch device of the sampled tensors
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: Ignored (see above)
    :param handle_timeout_termination: Handle timeout termination (due to timelimit)
        separately and treat the task as infinite horizon task.
        https://github.com/DLR-RM/stable-baselines3/issues/284
    :param xyz_bound: ``None`` for a per-frame int16 scale, else the fixed bound ``B`` of the coordinates
    :param max_xyz_step: warn when a frame's int16 coordinate step exceeds this (metres; ``None``: never)
    :param integer_channels: names of integer-valued channels (``None``: automatic, see above)
    :param frame_headroom: extra frames of the ring, as a fraction of its minimum size
    :param n_steps: steps of the n-step return (1: the one-step transition)
    :param gamma: the discount of the n-step return
    """

    observation_space: spaces.Box | spaces.Dict  # type: ignore[assignment]
    # class-level defaults, so that buffers pickled before n-step returns sample as they did
    n_steps: int = 1
    gamma: float = 0.99

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        xyz_bound: float | None = None,
        integer_channels: Sequence[str] | None = None,
        frame_headroom: float = 0.02,
        max_xyz_step: float | None = 1e-3,
        n_steps: int = 1,
        gamma: float = 0.99,
    ):
        if int(n_steps) != n_steps or n_steps < 1:
            raise ValueError(f"n_steps must be a whole number >= 1, got {n_steps}")
        self.n_steps, self.gamma = int(n_steps), float(gamma)
        # BaseBuffer only: ReplayBuffer.__init__ would allocate full float32 observation arrays
        super(ReplayBuffer, self).__init__(
            buffer_size, observation_space, action_space, device, n_envs=n_envs
        )
        self.buffer_size = max(buffer_size // n_envs, 1)
        self.optimize_memory_usage = False
        self.handle_timeout_termination = handle_timeout_termination

        self.is_dict = isinstance(observation_space, spaces.Dict)
        sub_spaces = dict(observation_space.spaces) if isinstance(observation_space, spaces.Dict) else {}
        points_space = sub_spaces.get(POINTS_KEY) if self.is_dict else observation_space
        if not isinstance(points_space, spaces.Box) or len(points_space.shape) != 2:
            raise ValueError(
                f"Expected a point-cloud Box (k * N, C) or a Dict with a '{POINTS_KEY}' Box, "
                f"got {observation_space}"
            )
        self.layout: PointCloudLayout = default_layout(observation_space)
        if tuple(points_space.shape) != self.layout.shape:
            raise ValueError(
                f"Space shape {points_space.shape} does not match its layout {self.layout.shape}"
            )
        self.points_shape = self.layout.shape
        extra_spaces = {key: space for key, space in sub_spaces.items() if key != POINTS_KEY}
        self.extra_keys = list(extra_spaces)

        if xyz_bound is not None and xyz_bound <= 0:
            raise ValueError(f"xyz_bound must be positive, got {xyz_bound}")
        self.xyz_bound = xyz_bound
        self.max_xyz_step = max_xyz_step
        self.frame_headroom = frame_headroom
        self._setup_channels(points_space, integer_channels)

        # Per-transition data, as in SB3
        self.actions = np.zeros(
            (self.buffer_size, self.n_envs, self.action_dim), dtype=self._maybe_cast_dtype(action_space.dtype)
        )
        self.rewards = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        self.dones = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        self.timeouts = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        # Non-point entries of a Dict space (e.g. proprioceptive state), stored per step
        self.extra_obs = {
            key: np.zeros((self.buffer_size, self.n_envs, *(space.shape or ())), dtype=space.dtype)
            for key, space in extra_spaces.items()
        }
        self.extra_next_obs = {key: np.zeros_like(arr) for key, arr in self.extra_obs.items()}
        self.reset()

        mem_available = _available_memory()
        if mem_available is not None and self.nbytes > mem_available:
            warnings.warn(
                "This system does not have apparently enough memory to store the complete "
                f"point-cloud replay buffer {self.nbytes / 1e9:.2f}GB > {mem_available / 1e9:.2f}GB"
            )

    # ----------------------------------------------------------------------------------------------
    # Set-up
    # ----------------------------------------------------------------------------------------------
    def _setup_channels(self, points_space: spaces.Box, integer_channels: Sequence[str] | None) -> None:
        """Split the channels into stored groups and rebuilt (constant) ones."""
        layout = self.layout
        k, n = layout.frame_stack, layout.points_per_frame
        names = layout.channel_names
        low = points_space.low.reshape(k, n, -1)
        high = points_space.high.reshape(k, n, -1)

        rebuilt = set(range(len(layout.frame_channels), layout.num_channels))  # one-hot frame ids
        for c in range(3, len(layout.frame_channels)):
            if np.all(low[..., c] == high[..., c]):
                rebuilt.add(c)
        rgb = layout.rgb_slice
        rgb_channels = [c for c in range(rgb.start, rgb.stop) if c not in rebuilt] if rgb is not None else []
        if integer_channels is None:
            auto = set(layout.extra.get("integer_channels", ()))
            integer_channels = [name for name in names if name.startswith("seg") or name in auto]
        unknown = set(integer_channels) - set(names)
        if unknown:
            raise ValueError(f"Unknown integer channels {sorted(unknown)}, channels are {names}")
        others = [
            c for c in range(3, len(layout.frame_channels)) if c not in rebuilt and c not in rgb_channels
        ]
        int_channels = [c for c in others if names[c] in integer_channels]
        fits_uint8 = bool(np.all(low[..., int_channels] >= 0) and np.all(high[..., int_channels] <= 255))

        # Stored groups: channel indices (increasing), storage dtype and decoding scale (xyz: per frame)
        self.groups: dict[str, list[int]] = {
            "xyz": [0, 1, 2],
            "rgb": rgb_channels,
            "int": int_channels,
            "f16": [c for c in others if c not in int_channels],
        }
        self.groups = {name: channels for name, channels in self.groups.items() if channels}
        self.group_dtypes: dict[str, np.dtype] = {
            "xyz": np.dtype(np.int16),
            "rgb": np.dtype(np.uint8),
            "int": np.dtype(np.uint8 if fits_uint8 else np.int16),
            "f16": np.dtype(np.float16),
        }
        # Decoded value = float32(stored) * scale; xyz has one scale per frame (`frame_scales`)
        self.group_scales = {
            name: np.array([1 / 255 if name == "rgb" else 1.0], dtype=np.float32)
            for name in self.groups
            if name != "xyz"
        }
        self.const_channels = sorted(rebuilt)
        # Values of the rebuilt channels per (frame position, point): one-hot ids and space constants
        const = np.zeros((k, n, len(self.const_channels)), dtype=np.float32)
        for j, c in enumerate(self.const_channels):
            if c >= len(layout.frame_channels):
                const[c - len(layout.frame_channels), :, j] = 1.0
            else:
                const[..., j] = low[..., c]
        self.const_values = const
        # Frame channels compared to find shared frames (frame ids differ between stack positions)
        self.num_frame_channels = len(layout.frame_channels)

        # Runs of consecutive channels decoded from one group: (group, start, stop in group, channel)
        groups = {**self.groups, "const": self.const_channels}
        owner = {c: (name, i) for name, channels in groups.items() for i, c in enumerate(channels)}
        self._runs: list[tuple[str, int, int, int]] = []
        for c in range(layout.num_channels):
            name, i = owner[c]
            if self._runs and self._runs[-1][0] == name and self._runs[-1][2] == i:
                self._runs[-1] = (name, self._runs[-1][1], i + 1, self._runs[-1][3])
            else:
                self._runs.append((name, i, i + 1, c))

    def reset(self) -> None:
        """Reset the buffer (frames and transitions)."""
        super().reset()
        k = self.layout.frame_stack
        size = self.n_envs * (self.buffer_size + k + 1)
        self._allocate_frames(size + int(np.ceil(self.frame_headroom * size)))
        # Ring counters of the k frames of obs, then the k of next_obs, per transition (cell = counter % F)
        self.frame_indices = np.zeros((self.buffer_size, self.n_envs, 2 * k), dtype=np.int64)
        self.slot_min_counter = np.zeros(self.buffer_size, dtype=np.int64)
        self.num_frames_written = 0
        # Last next_obs per env (float32) and its frame counters, to detect continuing episodes
        self._last_next_points: np.ndarray | None = None
        self._last_next_indices = np.zeros((self.n_envs, k), dtype=np.int64)
        self._clip_warned = self._step_warned = False

    def _allocate_frames(self, num_frames: int) -> None:
        n = self.layout.points_per_frame
        self.num_frame_cells = num_frames
        self.frames = {
            name: np.zeros((num_frames, n, len(channels)), dtype=self.group_dtypes[name])
            for name, channels in self.groups.items()
        }
        self.frame_scales = np.ones(num_frames, dtype=np.float32)  # xyz = int16 code * scale

    @property
    def nbytes(self) -> int:
        """Bytes of all storage arrays (frame ring at its current size included)."""
        arrays = [
            *self.frames.values(),
            self.frame_scales,
            self.frame_indices,
            self.slot_min_counter,
            self.actions,
            self.rewards,
            self.dones,
            self.timeouts,
            *self.extra_obs.values(),
            *self.extra_next_obs.values(),
        ]
        return int(sum(arr.nbytes for arr in arrays))

    @property
    def nbytes_per_transition(self) -> float:
        """Storage bytes per transition of capacity (``nbytes / (buffer_size * n_envs)``)."""
        return self.nbytes / (self.buffer_size * self.n_envs)

    # ----------------------------------------------------------------------------------------------
    # Adding
    # ----------------------------------------------------------------------------------------------
    def add(  # type: ignore[override]
        self,
        obs: np.ndarray | dict[str, np.ndarray],
        next_obs: np.ndarray | dict[str, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        k, n = self.layout.frame_stack, self.layout.points_per_frame
        cf = self.num_frame_channels
        if self.is_dict != isinstance(obs, dict) or self.is_dict != isinstance(next_obs, dict):
            raise ValueError(
                f"The buffer's observation space is {self.observation_space}, got obs of type "
                f"{type(obs).__name__} and next_obs of type {type(next_obs).__name__}"
            )
        if isinstance(obs, dict):
            assert isinstance(next_obs, dict)
            for name, value in (("obs", obs), ("next_obs", next_obs)):
                if set(value) != {POINTS_KEY, *self.extra_keys}:
                    raise ValueError(
                        f"{name} has keys {sorted(value)}, the buffer's space "
                        f"{sorted([POINTS_KEY, *self.extra_keys])}"
                    )
            points, next_points = obs[POINTS_KEY], next_obs[POINTS_KEY]
            extra = {key: self._check_extra(obs[key], key, "obs") for key in self.extra_keys}
            next_extra = {key: self._check_extra(next_obs[key], key, "next_obs") for key in self.extra_keys}
        else:
            assert not isinstance(next_obs, dict)
            points, next_points, extra, next_extra = obs, next_obs, {}, {}
        points = self._check_points(points, "obs").reshape(self.n_envs, k, n, -1)
        next_points = self._check_points(next_points, "next_obs").reshape(self.n_envs, k, n, -1)
        # Everything is checked before anything is written: a rejected transition leaves the buffer as it was
        for key in self.extra_keys:
            self.extra_obs[key][self.pos] = extra[key]
            self.extra_next_obs[key][self.pos] = next_extra[key]

        # Decide, per env and stack position, which frame counter each of the 2k frames gets:
        # an existing counter (shared frame) or a new one (frames to write, in `new_frames` order)
        new_frames: list[np.ndarray] = []
        reused: list[int] = []
        indices = np.zeros((self.n_envs, 2 * k), dtype=np.int64)
        base = self.num_frames_written

        def store_stack(stack: np.ndarray, out: np.ndarray) -> None:
            # Equal consecutive frames (a reset stack: k copies of the first frame) are stored once
            for i in range(k):
                if i > 0 and np.array_equal(stack[i, :, :cf], stack[i - 1, :, :cf]):
                    out[i] = out[i - 1]
                else:
                    out[i] = base + len(new_frames)
                    new_frames.append(stack[i, :, :cf])

        for env in range(self.n_envs):
            obs_idx, next_idx = indices[env, :k], indices[env, k:]
            last = self._last_next_points
            if last is not None and np.array_equal(points[env], last[env]):
                obs_idx[:] = self._last_next_indices[env]
                reused.extend(obs_idx.tolist())
            else:
                store_stack(points[env], obs_idx)
            if k > 1 and np.array_equal(next_points[env, :-1, :, :cf], points[env, 1:, :, :cf]):
                next_idx[:-1] = obs_idx[1:]
                next_idx[-1] = base + len(new_frames)
                new_frames.append(next_points[env, -1, :, :cf])
            else:
                store_stack(next_points[env], next_idx)

        self._ensure_capacity(len(new_frames), min(reused, default=base))
        self._write_frames(np.stack(new_frames))
        self.frame_indices[self.pos] = indices
        self.slot_min_counter[self.pos] = indices.min()
        self._last_next_points = next_points.copy()
        self._last_next_indices = indices[:, k:].copy()

        # Reshape to handle multi-dim and discrete action spaces, see GH #970 #1392
        self.actions[self.pos] = np.array(action).reshape((self.n_envs, self.action_dim))
        self.rewards[self.pos] = np.array(reward)
        self.dones[self.pos] = np.array(done)
        if self.handle_timeout_termination:
            self.timeouts[self.pos] = np.array([info.get("TimeLimit.truncated", False) for info in infos])

        self.pos += 1
        if self.pos == self.buffer_size:
            self.full = True
            self.pos = 0

    def _check_points(self, points: Any, name: str) -> np.ndarray:
        """float32 ``(n_envs, k * N, C)`` finite points, or a ValueError naming the expected shape or the
        channels holding NaN / inf."""
        points = np.asarray(points, dtype=np.float32)
        expected = (self.n_envs, *self.points_shape)
        if points.shape != expected and not (self.n_envs == 1 and points.shape == expected[1:]):
            raise ValueError(
                f"{name} point cloud has shape {points.shape}, expected {expected} "
                f"(n_envs, k * N, C) for the buffer's space {self.points_shape}"
            )
        finite = np.isfinite(points)
        if not finite.all():
            bad = [
                self.layout.channel_names[c]
                for c in np.flatnonzero(~finite.reshape(-1, finite.shape[-1]).all(0))
            ]
            raise ValueError(
                f"Point clouds must be finite to be stored in the replay buffer, got "
                f"{np.count_nonzero(~finite)} NaN/inf values in {name}'s channels {bad}"
            )
        return points

    def _check_extra(self, value: Any, key: str, name: str) -> np.ndarray:
        """One step's ``(n_envs, *shape)`` entry ``key`` of a Dict observation, finite, in the buffer's dtype;
        a ValueError naming the entry otherwise (before anything is stored)."""
        store = self.extra_obs[key]
        try:
            array = np.asarray(value).reshape(store.shape[1:])
        except (ValueError, TypeError):
            raise ValueError(
                f"{name} entry {key!r} has shape {np.shape(value)}, expected {store.shape[1:]} "
                "(n_envs, *space.shape)"
            ) from None
        non_finite = np.count_nonzero(~np.isfinite(array)) if np.issubdtype(array.dtype, np.floating) else 0
        if non_finite:
            raise ValueError(
                f"{name} entry {key!r} holds {non_finite} NaN/inf values: the env produced non-finite "
                "state; it cannot be stored in the replay buffer"
            )
        return array.astype(store.dtype, copy=False)

    def _ensure_capacity(self, num_new: int, min_reused: int) -> None:
        """Grow the frame ring if writing ``num_new`` frames would overwrite a frame still referenced."""
        # Frames referenced by a transition only get newer along the ring order of its slots, so after
        # this add the oldest referenced frame belongs to the oldest live slot (or to this add)
        min_live = min_reused
        if self.full or self.pos > 0:
            oldest = (self.pos + 1) % self.buffer_size if self.full else 0
            if oldest != self.pos:
                min_live = min(min_live, int(self.slot_min_counter[oldest]))
        needed = self.num_frames_written + num_new - min_live
        if needed <= self.num_frame_cells:
            return
        old_frames, old_scales, old_size = self.frames, self.frame_scales, self.num_frame_cells
        self._allocate_frames(max(needed, int(np.ceil(old_size * 1.25))))
        live = np.arange(min_live, self.num_frames_written)
        for name, new in self.frames.items():
            new[live % self.num_frame_cells] = old_frames[name][live % old_size]
        self.frame_scales[live % self.num_frame_cells] = old_scales[live % old_size]

    def _write_frames(self, frames: np.ndarray) -> None:
        """Encode ``(m, N, C_frame)`` float32 frames into the ring at the next ``m`` counters."""
        # (finite: checked by _check_points before anything is written)
        xyz_codes, scales = self._encode_xyz(frames[..., :3])
        encoded = {"xyz": xyz_codes}
        for name, channels in self.groups.items():
            if name == "xyz":
                continue
            values = frames[..., channels]
            if name == "rgb":
                values = np.rint(np.clip(values, 0.0, 1.0) * 255.0)
            elif name == "int":
                info = np.iinfo(self.group_dtypes["int"])  # type: ignore[call-overload]
                if not (
                    np.array_equal(values, np.rint(values))
                    and info.min <= values.min() <= values.max() <= info.max
                ):
                    raise ValueError(
                        f"Channels {[self.layout.channel_names[c] for c in channels]} are stored as "
                        f"{info.dtype} but got non-integer or out-of-range values (min {values.min()}, max "
                        f"{values.max()}); pass integer_channels=() to store them as float16"
                    )
            encoded[name] = values
        # Validated: write
        cells = (
            np.arange(self.num_frames_written, self.num_frames_written + len(frames)) % self.num_frame_cells
        )
        self.num_frames_written += len(frames)
        for name, values in encoded.items():
            self.frames[name][cells] = values
        self.frame_scales[cells] = scales

    def _encode_xyz(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """int16 codes ``(m, N, 3)`` and float32 scales ``(m,)`` of ``m`` frames' coordinates."""
        if self.xyz_bound is None:
            max_abs = np.abs(xyz).max(axis=(1, 2)) if xyz.size else np.zeros(len(xyz))
            scales = np.where(max_abs > 0, max_abs / _INT16_MAX, 1.0).astype(np.float32)
            step = float(max_abs.max(initial=0.0)) / _INT16_MAX
            if self.max_xyz_step is not None and step > self.max_xyz_step and not self._step_warned:
                warnings.warn(
                    f"A point at {max_abs.max():.4g} m from the origin makes the buffer's int16 coordinate "
                    f"step {step * 1e3:.3g} mm for its whole frame (> max_xyz_step={self.max_xyz_step} m): "
                    "crop the cloud (BoxCrop / DistanceClip) or pass xyz_bound to clip to a box"
                )
                self._step_warned = True
        else:
            if not self._clip_warned and np.any(np.abs(xyz) > self.xyz_bound):
                warnings.warn(
                    f"Point coordinates beyond xyz_bound={self.xyz_bound} are clipped in the buffer"
                )
                self._clip_warned = True
            scales = np.full(len(xyz), self.xyz_bound / _INT16_MAX, dtype=np.float32)
        # Round to the nearest code of the float32 scale used at decoding: |code * s - x| <= s / 2
        codes = np.rint(xyz / scales.astype(np.float64)[:, None, None])
        return np.clip(codes, -_INT16_MAX, _INT16_MAX), scales

    # ----------------------------------------------------------------------------------------------
    # Sampling
    # ----------------------------------------------------------------------------------------------
    def _get_samples(  # type: ignore[override]
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> ReplayBufferSamples | DictReplayBufferSamples:
        # Sample randomly the env idx (same RNG calls as SB3)
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        # the transition whose next_obs and done end the sample: its own, or the n-step return's last
        next_inds, rewards, discounts = batch_inds, None, None
        if self.n_steps > 1:
            next_inds, rewards, discounts = self._n_step_returns(batch_inds, env_indices, env)
        # (2, batch, k) cells: obs frames then next_obs frames
        k = self.layout.frame_stack
        counters = np.stack(
            [self.frame_indices[batch_inds, env_indices, :k], self.frame_indices[next_inds, env_indices, k:]]
        )
        points = self._decode(
            counters % self.num_frame_cells, self.device if env is None else th.device("cpu")
        )
        obs_points = points[0].reshape(len(batch_inds), *self.points_shape)
        next_points = points[1].reshape(len(batch_inds), *self.points_shape)

        if self.is_dict:
            obs: Any = {
                POINTS_KEY: obs_points,
                **{key: arr[batch_inds, env_indices] for key, arr in self.extra_obs.items()},
            }
            next_obs: Any = {
                POINTS_KEY: next_points,
                **{key: arr[next_inds, env_indices] for key, arr in self.extra_next_obs.items()},
            }
        else:
            obs, next_obs = obs_points, next_points
        if env is not None:
            obs, next_obs = (self._to_numpy(o) for o in (obs, next_obs))
            obs, next_obs = self._normalize_obs(obs, env), self._normalize_obs(next_obs, env)
        obs, next_obs = self._to_tensors(obs), self._to_tensors(next_obs)

        actions = self.to_torch(self.actions[batch_inds, env_indices])
        # Only use dones that are not due to timeouts
        dones = self.to_torch(
            self.dones[next_inds, env_indices] * (1 - self.timeouts[next_inds, env_indices])
        ).reshape(-1, 1)
        if rewards is None:
            rewards = self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env)
        samples = (obs, actions, next_obs, dones, self.to_torch(rewards))
        discount = None if discounts is None else self.to_torch(discounts)
        if self.is_dict:
            return DictReplayBufferSamples(*samples, discounts=discount)
        return ReplayBufferSamples(*samples, discounts=discount)

    def _n_step_returns(
        self, batch_inds: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For each sample: the slot of its last transition (the first episode end within ``n_steps``, or
        the newest transition), the discounted reward sum up to it, and ``gamma ** steps``, ``(batch, 1)``."""
        offsets = np.arange(self.n_steps)
        slots = (batch_inds[:, None] + offsets) % self.buffer_size
        envs = env_indices[:, None]
        ends = np.logical_or(self.dones[slots, envs], self.timeouts[slots, envs])
        ends |= slots == (self.pos - 1) % self.buffer_size  # its successor is not stored yet
        last = np.where(ends.any(axis=1), ends.argmax(axis=1), self.n_steps - 1)
        kept = offsets <= last[:, None]
        rewards = self._normalize_reward(self.rewards[slots, envs], env)
        powers = (self.gamma**offsets).astype(np.float32)
        returns = (rewards * powers * kept).sum(axis=1, keepdims=True, dtype=np.float32)
        discounts = (self.gamma ** (last + 1.0)).astype(np.float32).reshape(-1, 1)
        return (batch_inds + last) % self.buffer_size, returns, discounts

    def _decode(self, cells: np.ndarray, device: th.device) -> th.Tensor:
        """Gather and decode the frames of ``cells`` (shape ``(..., k)``) into float32 ``(..., k, N, C)``."""
        if device.type == "cpu" and numba_available():
            return self._decode_numba(cells)
        return self._decode_torch(cells, device)

    def _decode_numba(self, cells: np.ndarray) -> th.Tensor:
        """CPU decoding: one compiled pass writes every output row, ``float32(code) * scale`` per channel."""
        n, c = self.layout.points_per_frame, self.layout.num_channels
        flat_cells = cells.reshape(-1)
        out = np.empty((len(flat_cells), n, c), dtype=np.float32)
        # Per group: stored frames, frame index of every output frame, scales. Constant channels are per
        # stack position (frame i of the flat index is at position i % k); numba has no float16, so float16
        # channels are converted by torch first.
        everywhere = np.arange(len(flat_cells))
        sources: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {
            "const": (self.const_values, everywhere % self.layout.frame_stack, _UNIT_SCALE)
        }
        for name, frames in self.frames.items():
            if name == "f16":
                converted = th.from_numpy(frames[flat_cells]).to(th.float32).numpy()
                sources[name] = (converted, everywhere, _UNIT_SCALE)
            else:
                scales = self.frame_scales if name == "xyz" else self.group_scales[name]
                sources[name] = (frames, flat_cells, scales)
        runs = [(*sources[name], start, stop - start, channel) for name, start, stop, channel in self._runs]
        decode_runs(out, runs)
        return th.from_numpy(out.reshape(*cells.shape, n, c))

    def _decode_torch(self, cells: np.ndarray, device: th.device) -> th.Tensor:
        """Same values as :meth:`_decode_numba` with torch ops on ``device``: compact frames travel, then are
        decoded there."""
        groups = {}
        for name, arr in self.frames.items():
            scales = self.frame_scales[cells][..., None, None] if name == "xyz" else self.group_scales[name]
            decoded = th.as_tensor(arr[cells], device=device).to(th.float32)
            groups[name] = decoded.mul_(th.as_tensor(scales, device=device))
        groups["const"] = th.as_tensor(self.const_values, device=device)  # per stack position (k, N, _)
        n, c = self.layout.points_per_frame, self.layout.num_channels
        out = th.empty((*cells.shape, n, c), dtype=th.float32, device=device)
        for name, start, stop, channel in self._runs:
            out[..., channel : channel + stop - start] = groups[name][..., start:stop]
        return out

    @staticmethod
    def _to_numpy(obs: th.Tensor | np.ndarray | dict[str, Any]) -> Any:
        if isinstance(obs, dict):
            return {key: PointCloudReplayBuffer._to_numpy(val) for key, val in obs.items()}
        return obs.numpy() if isinstance(obs, th.Tensor) else obs

    def _to_tensors(self, obs: th.Tensor | np.ndarray | dict[str, Any]) -> Any:
        if isinstance(obs, dict):
            return {key: self._to_tensors(val) for key, val in obs.items()}
        # Decoded points are fresh arrays: no extra copy; other entries are copied as in SB3
        return obs.to(self.device) if isinstance(obs, th.Tensor) else self.to_torch(obs)
