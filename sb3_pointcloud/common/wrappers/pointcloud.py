"""Gymnasium wrappers that turn any env able to hand out camera frames into a point-cloud env.

The protocol is one method on the env (or any wrapper of it):

.. code-block:: python

    def render_camera_frames(self) -> Sequence[CameraFrame]: ...

returning the RGB-D frames (with intrinsics, pose and optional segmentation) of the current state.
:class:`PointCloudObservation` calls it after every ``reset`` and ``step`` and runs a
:class:`~sb3_pointcloud.pointcloud.PointCloudProcessor`; :class:`PointCloudFrameStack` stacks the result.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_pointcloud.pointcloud.camera import CameraFrame
from sb3_pointcloud.pointcloud.layout import POINTS_KEY, STATE_KEY, PointCloudBox, get_layout
from sb3_pointcloud.pointcloud.processing import PointCloudProcessor, ProcessedCloud
from sb3_pointcloud.pointcloud.stacking import FrameStacker, stack_frames


@runtime_checkable
class CameraFrameSource(Protocol):
    """What an env must offer for :class:`PointCloudObservation`."""

    def render_camera_frames(self) -> list[CameraFrame]: ...


class PointCloudObservation(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Replace the observation by the processed point cloud of the env's cameras.

    The observation space is a float32 :class:`~sb3_pointcloud.pointcloud.PointCloudBox` ``(N, C)`` whose
    ``.layout`` names the channels, or, with ``include_state=True``, a ``Dict`` with ``"points"`` and
    ``"state"`` (the wrapped env's own observation, flattened to float32: its proprioception).
    ``info["point_cloud"]`` reports the per-group counts before sampling, the invalid-depth pixels dropped
    and whether the cloud was empty.

    Sampling uses the wrapper's own generator, seeded from ``reset(seed=...)``, so episodes reproduce.

    :param env: an env whose ``render_camera_frames()`` follows :class:`CameraFrameSource`.
    :param processor: the post-processing (clip, ground split, per-group targets ...).
    :param include_state: return ``Dict(points, state)`` instead of the bare cloud.
    """

    def __init__(self, env: gym.Env, processor: PointCloudProcessor, include_state: bool = False):
        # Recorded so that env.spec can rebuild a wrapped env (Gymnasium's checker, env.spec.make()).
        gym.utils.RecordConstructorArgs.__init__(self, processor=processor, include_state=include_state)
        super().__init__(env)
        self._render_frames = self._frame_source(env)
        self.processor = processor
        self.include_state = include_state
        points_space = PointCloudBox(processor.layout)
        self.layout = processor.layout
        if include_state:
            self._state_space = env.observation_space
            flat = spaces.flatten_space(env.observation_space)
            if not isinstance(flat, spaces.Box):
                raise TypeError(
                    f"include_state needs a flattenable Box/Dict observation, got {env.observation_space}"
                )
            state_space = spaces.Box(
                flat.low.astype(np.float32), flat.high.astype(np.float32), dtype=np.float32
            )
            self.observation_space = spaces.Dict({POINTS_KEY: points_space, STATE_KEY: state_space})
        else:
            self.observation_space = points_space
        self._rng: np.random.Generator | None = None
        self.last_cloud: ProcessedCloud | None = None

    @property
    def channel_names(self) -> tuple[str, ...]:
        return self.layout.channel_names

    def _frame_source(self, env: gym.Env) -> Any:
        """The env's ``render_camera_frames`` (subclasses that read their frames elsewhere override it)."""
        try:
            return env.get_wrapper_attr("render_camera_frames")
        except AttributeError as error:
            raise TypeError(
                f"{env} does not provide render_camera_frames(); see sb3_pointcloud.common.wrappers."
                "CameraFrameSource for the protocol a point-cloud env must implement, or DepthToPointCloud / "
                "RawPointCloud for envs that return depth images or points"
            ) from error

    def _process(self, frames: list[CameraFrame], info: dict) -> ProcessedCloud:
        """Post-process one instant's frames; keeps the cloud and reports its counts in ``info``."""
        assert self._rng is not None
        return self._record(self.processor(frames, self._rng), info)

    def _record(self, cloud: ProcessedCloud, info: dict) -> ProcessedCloud:
        """Keep ``cloud`` (for viewers and statistics) and report its counts in ``info``."""
        self.last_cloud = cloud  # the full ProcessedCloud (groups, counts)
        info["point_cloud"] = {
            "counts": cloud.counts,
            "num_invalid": cloud.num_invalid,
            "empty": cloud.empty,
            "origin": cloud.origin,
        }
        return cloud

    def _points(self, info: dict) -> np.ndarray:
        return self._process(self._render_frames(), info).points

    def _observe(self, obs: Any, info: dict) -> Any:
        if self._rng is None:
            self._rng = np.random.default_rng(self.env.unwrapped.np_random.integers(2**63))
        points = self._points(info)
        if not self.include_state:
            return points
        state = np.asarray(spaces.flatten(self._state_space, obs), dtype=np.float32)
        return {POINTS_KEY: points, STATE_KEY: state}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._rng = np.random.default_rng([seed, 0x9C1D])
        return self._observe(obs, info), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._observe(obs, info), reward, terminated, truncated, info


class PointCloudSequenceObservation(PointCloudObservation):
    """:class:`PointCloudObservation` for envs that show several instants in one observation (e.g. the frames
    of a moving target, :mod:`sb3_pointcloud.envs.moving_reacher3d`): the env's ``render_sequence()`` returns
    one list of camera frames per instant, oldest first, and ``frame_stack`` says how many. Each instant is
    post-processed alone, then the clouds are stacked as :class:`PointCloudFrameStack` stacks them
    (``(k * N, C + k)``, one-hot frame ids). ``info["point_cloud"]`` and ``last_cloud``: the last instant.
    """

    def __init__(self, env: gym.Env, processor: PointCloudProcessor, include_state: bool = False):
        super().__init__(env, processor, include_state=include_state)
        try:
            self._render_sequence = env.get_wrapper_attr("render_sequence")
            self.frame_stack = int(env.get_wrapper_attr("frame_stack"))
        except AttributeError as error:
            raise TypeError(f"{env} does not provide render_sequence() and frame_stack") from error
        self.layout = processor.layout.stacked(self.frame_stack) if self.frame_stack > 1 else processor.layout
        if isinstance(self.observation_space, spaces.Dict):
            self.observation_space = spaces.Dict(
                {**self.observation_space.spaces, POINTS_KEY: PointCloudBox(self.layout)}
            )
        else:
            self.observation_space = PointCloudBox(self.layout)

    def _points(self, info: dict) -> np.ndarray:
        return stack_frames([self._process(frames, info).points for frames in self._render_sequence()])


#: ``PointCloudFrameStack(stack_origin=...)``: each frame in its own origin, or all in the newest frame's
STACK_ORIGINS = ("each", "newest")


class PointCloudFrameStack(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Stack the last ``num_frames`` clouds along the points axis with one-hot frame ids
    (``(k * N, C + k)``, oldest first). Use this rather than SB3's ``VecFrameStack``, which would
    concatenate the channels of unrelated points. In a ``Dict`` observation only ``"points"`` is
    stacked; ``"state"`` stays the current proprioception.

    :param env: an env with a :class:`~sb3_pointcloud.pointcloud.PointCloudBox` observation (or Dict of it).
    :param num_frames: ``k``.
    :param stack_origin: ``"each"`` (default, the paper's code): every frame in its own coordinate origin;
        ``"newest"``: every frame in the newest frame's origin, read from ``info["point_cloud"]["origin"]``
        (:class:`PointCloudObservation` reports it). In the ``"camera_xy"`` frame of a tracking camera (DMC
        cheetah, walker) each frame's own origin follows the body, which removes most of its motion between
        the frames; one origin keeps it. Fixed cameras and the world frame are unchanged by it.
    """

    def __init__(self, env: gym.Env, num_frames: int, stack_origin: str = "each"):
        gym.utils.RecordConstructorArgs.__init__(self, num_frames=num_frames, stack_origin=stack_origin)
        super().__init__(env)
        if stack_origin not in STACK_ORIGINS:
            raise ValueError(f"stack_origin must be one of {STACK_ORIGINS}, got {stack_origin!r}")
        self.stack_origin = stack_origin
        layout = get_layout(env.observation_space)
        if layout is None:
            raise TypeError(
                f"PointCloudFrameStack needs a PointCloudBox observation (or Dict with 'points'), "
                f"got {env.observation_space}"
            )
        self.layout = layout.stacked(num_frames)
        self._stacker = FrameStacker(num_frames, common_origin=stack_origin == "newest")
        stacked_space = PointCloudBox(self.layout)
        if isinstance(env.observation_space, spaces.Dict):
            self.observation_space = spaces.Dict({**env.observation_space.spaces, POINTS_KEY: stacked_space})
        else:
            self.observation_space = stacked_space

    @property
    def channel_names(self) -> tuple[str, ...]:
        return self.layout.channel_names

    def _with_points(self, obs: Any, points: np.ndarray) -> Any:
        return {**obs, POINTS_KEY: points} if isinstance(obs, dict) else points

    @staticmethod
    def _points(obs: Any) -> np.ndarray:
        return obs[POINTS_KEY] if isinstance(obs, dict) else obs

    def _origin(self, info: dict) -> np.ndarray | None:
        if self.stack_origin == "each":
            return None
        try:
            return info["point_cloud"]["origin"]
        except KeyError:
            raise ValueError(
                "stack_origin='newest' needs each frame's origin in info['point_cloud']['origin'] (reported "
                "by PointCloudObservation); the env below does not report it"
            ) from None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        return self._with_points(obs, self._stacker.reset(self._points(obs), self._origin(info))), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return (
            self._with_points(obs, self._stacker.push(self._points(obs), self._origin(info))),
            reward,
            terminated,
            truncated,
            info,
        )
