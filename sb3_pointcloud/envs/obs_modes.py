"""Observation modes shared by the envs: ``state``, ``rgb``, ``rgbd`` and ``pointcloud``.

- ``state``: the simulator state as a flat float32 vector.
- ``rgb``: ``(H, W, 3)`` uint8, channels last. SB3's ``CnnPolicy`` accepts it as an image
  (``is_image_space``) and transposes it to channels first with ``VecTransposeImage``.
- ``rgbd``: ``(H, W, 4)`` uint8: RGB plus depth mapped linearly to ``0..255`` over the env's
  ``depth_range = (near, far)`` in metres (clipped; no return / beyond ``far`` = 255), so SB3 treats it
  as an image too (and divides by 255).
- ``pointcloud``: a :class:`~sb3_pointcloud.pointcloud.PointCloudBox` ``(N, 6)`` (xyz + rgb) built by
  :class:`~sb3_pointcloud.common.wrappers.PointCloudObservation` over the env in ``state`` mode.

Frame stacking: clouds are stacked along the points axis with one-hot frame ids
(:class:`~sb3_pointcloud.common.wrappers.PointCloudFrameStack`); images and states along their last
axis (:class:`ChannelFrameStack`, the DrQ convention: ``(H, W, 3k)``).
"""

from __future__ import annotations

from collections import deque

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_pointcloud.common.checks import as_whole_number
from sb3_pointcloud.common.wrappers.pointcloud import PointCloudFrameStack, PointCloudObservation
from sb3_pointcloud.pointcloud.camera import CameraFrame
from sb3_pointcloud.pointcloud.processing import PointCloudProcessor

OBS_MODES = ("state", "rgb", "rgbd", "pointcloud")
IMAGE_MODES = ("rgb", "rgbd")
BASE_MODES = ("state", "rgb", "rgbd")  # what the simulator envs produce themselves


def check_obs_mode(obs_mode: str, allowed: tuple[str, ...] = OBS_MODES) -> str:
    if obs_mode not in allowed:
        hint = " (point clouds: use the env's make_* factory or gym.make)" if obs_mode == "pointcloud" else ""
        raise ValueError(f"Unknown obs_mode {obs_mode!r}; expected one of {allowed}{hint}")
    return obs_mode


def check_frame_stack(frame_stack: int) -> int:
    """``frame_stack`` as an int >= 1 (a whole float such as ``3.0`` from YAML is accepted)."""
    return as_whole_number(frame_stack, "frame_stack (1: no stacking)")


def check_num_points(num_points: int | None, obs_mode: str) -> None:
    """``num_points`` sizes point clouds only: refuse it in the other modes rather than ignore it."""
    if num_points is not None and obs_mode != "pointcloud":
        raise ValueError(
            f"num_points={num_points} only applies to obs_mode='pointcloud', got obs_mode={obs_mode!r}; "
            "drop num_points (the image size is the env's image_size)"
        )


def image_space(obs_mode: str, height: int, width: int) -> spaces.Box:
    """uint8 channels-last image space of an image mode."""
    channels = {"rgb": 3, "rgbd": 4}[check_obs_mode(obs_mode, IMAGE_MODES)]
    return spaces.Box(0, 255, (height, width, channels), dtype=np.uint8)


def depth_to_uint8(depth: np.ndarray, near: float, far: float) -> np.ndarray:
    """Map depth (metres) linearly from ``[near, far]`` to ``0..255``; NaN / inf / beyond ``far`` -> 255."""
    scaled = (np.nan_to_num(depth, nan=far, posinf=far) - near) * (255.0 / (far - near))
    return np.clip(np.rint(scaled), 0, 255).astype(np.uint8)


def frame_to_image(frame: CameraFrame, obs_mode: str, depth_range: tuple[float, float]) -> np.ndarray:
    """The ``rgb`` / ``rgbd`` observation of one camera frame."""
    if check_obs_mode(obs_mode, IMAGE_MODES) == "rgb":
        return frame.rgb
    return np.concatenate([frame.rgb, depth_to_uint8(frame.depth, *depth_range)[..., None]], axis=-1)


def channel_stacked_space(space: spaces.Box, num_frames: int) -> spaces.Box:
    """``space`` repeated ``num_frames`` times along its last axis (the DrQ layout of stacked frames)."""
    return spaces.Box(
        np.concatenate([space.low] * num_frames, axis=-1),
        np.concatenate([space.high] * num_frames, axis=-1),
        dtype=space.dtype,  # type: ignore[arg-type]
    )


class ChannelFrameStack(gym.ObservationWrapper):
    """Concatenate the last ``num_frames`` observations along the last axis (oldest first); the first
    observation of an episode fills the whole stack. For ``(H, W, C)`` images this gives
    ``(H, W, k * C)``, the DrQ layout SB3's ``CnnPolicy`` expects.

    :param env: an env with a ``Box`` observation space.
    :param num_frames: ``k``.
    """

    def __init__(self, env: gym.Env, num_frames: int):
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, spaces.Box):
            raise TypeError(f"ChannelFrameStack needs a Box observation space, got {space}")
        if num_frames < 1:
            raise ValueError(f"num_frames must be >= 1, got {num_frames}")
        self.num_frames = num_frames
        self.observation_space = channel_stacked_space(space, num_frames)
        self._frames: deque[np.ndarray] = deque(maxlen=num_frames)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._frames.clear()
        self._frames.extend([obs] * self.num_frames)
        return np.concatenate(list(self._frames), axis=-1), info

    def observation(self, observation: np.ndarray) -> np.ndarray:
        self._frames.append(observation)
        return np.concatenate(list(self._frames), axis=-1)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self.observation(obs), reward, terminated, truncated, info


def wrap_observation(
    env: gym.Env,
    obs_mode: str,
    processor: PointCloudProcessor | None = None,
    frame_stack: int = 1,
    include_state: bool = False,
    stack_origin: str = "each",
) -> gym.Env:
    """Finish an env built in its base mode: add the point-cloud wrapper (``pointcloud`` mode, ``env``
    must then be in ``state`` mode) and frame stacking.

    :param env: the simulator env.
    :param obs_mode: the requested mode.
    :param processor: the point-cloud post-processing (``pointcloud`` mode only).
    :param frame_stack: number of frames to stack (1: none).
    :param include_state: ``pointcloud`` mode: observe ``Dict(points, state)``.
    :param stack_origin: ``pointcloud`` mode: ``"each"`` frame in its own coordinate origin (the paper's
        code), or all in the ``"newest"`` frame's (see :class:`PointCloudFrameStack`).
    """
    check_obs_mode(obs_mode)
    frame_stack = check_frame_stack(frame_stack)
    if obs_mode == "pointcloud":
        if processor is None:
            raise ValueError("pointcloud mode needs a PointCloudProcessor")
        env = PointCloudObservation(env, processor, include_state=include_state)
        return PointCloudFrameStack(env, frame_stack, stack_origin) if frame_stack > 1 else env
    if stack_origin != "each":
        raise ValueError("stack_origin is only meaningful for obs_mode='pointcloud'")
    if include_state:
        raise ValueError("include_state is only meaningful for obs_mode='pointcloud'")
    return ChannelFrameStack(env, frame_stack) if frame_stack > 1 else env
