"""Any MuJoCo scene as a point-cloud env in one call: a Gymnasium MuJoCo id or env
(:mod:`sb3_pointcloud.envs.mujoco_scene`) or a dm_control suite task (:mod:`sb3_pointcloud.envs.dmc_suite`).

Paper: "On the Efficacy of 3D Point Cloud Reinforcement Learning", https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym

from sb3_pointcloud.envs.dmc_suite import make_dmc_suite
from sb3_pointcloud.envs.ids import DMC_FRAME_STACK
from sb3_pointcloud.envs.mujoco_scene import (
    CameraSpec,
    MujocoCameraFrames,
    camera_list,
    default_cameras,
    default_mujoco_processor,
    finish_observation,
    is_tracking,
    mujoco_model_data,
    needs_segmentation,
)
from sb3_pointcloud.envs.obs_modes import OBS_MODES, check_num_points, check_obs_mode
from sb3_pointcloud.pointcloud.processing import PointCloudProcessor


def make_pointcloud_env(
    env: str | gym.Env | tuple[str, str],
    cameras: Sequence[CameraSpec] | None = None,
    processor: PointCloudProcessor | None = None,
    *,
    obs_mode: str = "pointcloud",
    num_points: int | None = None,
    frame: str | None = None,
    frame_stack: int | None = None,
    include_state: bool = False,
    width: int = 84,
    height: int = 84,
    segmentation: bool | None = None,
    render_kwargs: Mapping[str, Any] | None = None,
    **env_kwargs: Any,
) -> gym.Env:
    """Any MuJoCo scene as a point-cloud env, in one call.

    .. code-block:: python

        env = make_pointcloud_env("HalfCheetah-v5")                    # Gymnasium MuJoCo id
        env = make_pointcloud_env(("hopper", "hop"), cameras=["cam0"])  # any dm_control suite task
        env = make_pointcloud_env(my_mujoco_env, cameras=[FreeCamera(distance=2), "side"])

    :param env: a Gymnasium id (made with ``gym.make(env, **env_kwargs)``), a ``(domain, task)`` of the
        dm_control suite (:func:`~sb3_pointcloud.envs.dmc_suite.make_dmc_suite`) or a MuJoCo env.
    :param cameras: :data:`~sb3_pointcloud.envs.mujoco_scene.CameraSpec` list (``None``:
        :func:`~sb3_pointcloud.envs.mujoco_scene.default_cameras`; dm_control: see
        :func:`~sb3_pointcloud.envs.dmc_suite.make_dmc_suite`).
    :param processor: the post-processing (``None``:
        :func:`~sb3_pointcloud.envs.mujoco_scene.default_mujoco_processor`; dm_control: see
        :func:`~sb3_pointcloud.envs.dmc_suite.dmc_suite_processor`).
    :param obs_mode: ``"pointcloud"``, ``"rgb"`` / ``"rgbd"`` (first camera) or ``"state"`` (the env's
        own observation; ``render_camera_frames()`` still works).
    :param num_points: agent points of the default processor (``None``: 256).
    :param frame: coordinate frame of the default processor (``None``: ``"camera_xy"`` when the first
        camera tracks the agent, else ``"world"``).
    :param frame_stack: frames to stack (``None``: 3 for a dm_control task, as the registered DMC ids,
        else 1).
    :param include_state: ``Dict(points, state)`` observations with the env's own observation as state.
    :param width: image width in pixels.
    :param height: image height in pixels.
    :param segmentation: render geom ids (``None``: when the processor has a ``SegmentationGroups`` step).
    :param render_kwargs: passed to every camera (``shadows``, ``reflections``, ``skybox``, ``shadow_size``).
    :param env_kwargs: passed to ``gym.make`` (or to the dm_control factory).
    """
    if isinstance(env, tuple):
        domain, task = env
        if frame_stack is None:
            frame_stack = DMC_FRAME_STACK
        return make_dmc_suite(
            domain,
            task,
            cameras=cameras,
            processor=processor,
            obs_mode=obs_mode,
            num_points=num_points,
            frame=frame,
            frame_stack=frame_stack,
            include_state=include_state,
            width=width,
            height=height,
            segmentation=segmentation,
            render_kwargs=render_kwargs,
            **env_kwargs,
        )
    frame_stack = 1 if frame_stack is None else frame_stack
    check_obs_mode(obs_mode, OBS_MODES)
    check_num_points(num_points, obs_mode)
    if processor is not None and (num_points is not None or frame is not None):
        raise ValueError("num_points and frame configure the default processor; set them on yours instead")
    if isinstance(env, str):
        env = gym.make(env, **env_kwargs)
        try:
            model, _ = mujoco_model_data(env)
        except ValueError:
            env.close()  # made here: not the caller's to close
            raise
    elif env_kwargs:
        raise ValueError(f"env_kwargs {sorted(env_kwargs)} need an env id, not an env instance")
    else:
        model, _ = mujoco_model_data(env)
    cameras = camera_list(cameras, default_cameras(model))
    if obs_mode == "pointcloud" and processor is None:
        frame = frame or ("camera_xy" if is_tracking(model, cameras[0]) else "world")
        processor = default_mujoco_processor(model, num_points, frame)
    seg = needs_segmentation(processor) if segmentation is None else segmentation
    env = MujocoCameraFrames(env, cameras, width, height, seg, **(render_kwargs or {}))
    return finish_observation(env, obs_mode, processor, frame_stack, include_state, width, height)
