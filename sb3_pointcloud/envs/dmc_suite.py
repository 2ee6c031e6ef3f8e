"""Every DeepMind Control Suite task as a point-cloud env, by ``(domain, task)``.

:func:`make_dmc_suite` runs :class:`~sb3_pointcloud.envs.dmc.DMCEnv` (action repeat, 1000-step episodes
ending with ``truncated=True``) and renders its physics through
:class:`~sb3_pointcloud.envs.mujoco_scene.MujocoCameraFrames`, so any camera of the domain's model (or a
:class:`~sb3_pointcloud.envs.mujoco_scene.FreeCamera`, or several) can be used.

Defaults (:func:`dmc_suite_processor`, :func:`suite_action_repeat`):

- The six PlaNet tasks keep the paper's settings exactly (:func:`~sb3_pointcloud.envs.dmc.dmc_processor`:
  10 m clip, ground = ``z < min z + 0.008``, the task's agent target and a third of it on the ground,
  ``camera_xy`` frame; PlaNet action repeat), so ``make_dmc_suite("cheetah", "run")`` observes what
  ``sb3_pointcloud/dmc-cheetah-run-v0`` does.
- Every other task: 10 m clip (manipulator, stacker: 20 m, :data:`MAX_DISTANCE`); **ground = the points
  of upward planes and height fields** (from the segmentation, so a floor out of view, a floor below the
  lowest point or a tilted camera cannot turn agent points into ground); 256 agent points and 85 on the
  ground; ``camera_xy`` when the camera tracks the agent (hopper, humanoid, quadruped, ...), else
  ``world``; camera 0 (quadruped: camera 2) and action repeat 2, DrQ-v2's choices for every DMC task.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym

from sb3_pointcloud.envs.ids import DMC_FRAME_STACK
from sb3_pointcloud.envs.mujoco_scene import (
    DEFAULT_MAX_DISTANCE,
    CameraSpec,
    MujocoCameraFrames,
    camera_list,
    default_mujoco_processor,
    finish_observation,
    is_tracking,
    needs_segmentation,
)
from sb3_pointcloud.envs.obs_modes import check_num_points, check_obs_mode
from sb3_pointcloud.pointcloud.processing import PointCloudProcessor

#: Action repeat of the non-PlaNet tasks (DrQ-v2 uses 2 on every DMC task).
DEFAULT_ACTION_REPEAT = 2
#: Default camera per domain where it is not camera 0 (DrQ-v2's choice: quadruped's camera 0 is 17 m away).
DEFAULT_CAMERA = {"quadruped": 2}
#: Distance clip per domain where 10 m would drop everything: these cameras are 16 m away (fovy 4°).
MAX_DISTANCE = {"manipulator": 20.0, "stacker": 20.0}


def suite_tasks() -> list[tuple[str, str]]:
    """Every ``(domain, task)`` of ``dm_control.suite`` (``suite.ALL_TASKS``)."""
    from sb3_pointcloud.envs.dmc import suite

    return [tuple(t) for t in suite.ALL_TASKS]  # type: ignore[misc]


def check_suite_task(domain: str, task: str) -> None:
    """:raises ValueError: if ``(domain, task)`` is not a dm_control suite task, listing the valid ones."""
    tasks = suite_tasks()
    if (domain, task) in tasks:
        return
    of_domain = [t for d, t in tasks if d == domain]
    if of_domain:
        raise ValueError(f"dm_control domain {domain!r} has no task {task!r}; its tasks are {of_domain}")
    domains = sorted({d for d, _ in tasks})
    raise ValueError(f"Unknown dm_control domain {domain!r}; the suite's domains are {domains}")


def suite_action_repeat(domain: str, task: str) -> int:
    """PlaNet's action repeat for the PlaNet tasks, :data:`DEFAULT_ACTION_REPEAT` for the others."""
    from sb3_pointcloud.envs.ids import PLANET_TASKS

    return PLANET_TASKS.get((domain, task), (DEFAULT_ACTION_REPEAT, 0))[0]


def dmc_suite_processor(
    env: gym.Env,
    domain: str,
    task: str,
    camera: CameraSpec = 0,
    num_points: int | None = None,
    frame: str | None = None,
) -> PointCloudProcessor:
    """The default post-processing of a suite task (see the module docstring).

    :param env: the task's env (its physics gives the geom types).
    :param domain: dm_control domain.
    :param task: task of the domain.
    :param camera: the first camera (decides the default ``frame``).
    :param num_points: agent points (``None``: the paper's target on PlaNet tasks, else 256).
    :param frame: ``"world"`` or ``"camera_xy"`` (``None``: see the module docstring).
    """
    from sb3_pointcloud.envs.dmc import dmc_processor
    from sb3_pointcloud.envs.ids import PLANET_TASKS

    if (domain, task) in PLANET_TASKS:
        return dmc_processor(domain, task, frame or "camera_xy", num_points)
    model = env.unwrapped.physics.model.ptr  # type: ignore[attr-defined]
    frame = frame or ("camera_xy" if is_tracking(model, camera) else "world")
    return default_mujoco_processor(model, num_points, frame, MAX_DISTANCE.get(domain, DEFAULT_MAX_DISTANCE))


def make_dmc_suite(
    domain: str,
    task: str,
    cameras: Sequence[CameraSpec] | None = None,
    processor: PointCloudProcessor | None = None,
    *,
    obs_mode: str = "pointcloud",
    num_points: int | None = None,
    frame: str | None = None,
    frame_stack: int = DMC_FRAME_STACK,
    include_state: bool = False,
    width: int = 84,
    height: int = 84,
    segmentation: bool | None = None,
    render_kwargs: Mapping[str, Any] | None = None,
    action_repeat: int | None = None,
    **env_kwargs: Any,
) -> gym.Env:
    """Any dm_control suite task, e.g. ``make_dmc_suite("hopper", "hop")``, in any observation mode.

    :param domain: dm_control domain.
    :param task: task of the domain.
    :param cameras: cameras of the domain's model (``None``: camera 0, the PlaNet camera; quadruped: 2).
    :param processor: post-processing (``None``: :func:`dmc_suite_processor`).
    :param obs_mode: ``"pointcloud"``, ``"rgb"``, ``"rgbd"`` (first camera) or ``"state"``.
    :param num_points: agent points of the default processor.
    :param frame: coordinate frame of the default processor.
    :param frame_stack: frames to stack (default 3, as the registered DMC ids: the paper's and DrQ's stack).
    :param include_state: ``Dict(points, state)`` with the flattened dm_control observation as state.
    :param width: image width in pixels.
    :param height: image height in pixels.
    :param segmentation: render geom ids (``None``: when the processor needs them).
    :param render_kwargs: passed to every camera (``shadows``, ``reflections``, ``skybox``, ``shadow_size``).
    :param action_repeat: simulator steps per agent step (``None``: :func:`suite_action_repeat`).
    :param env_kwargs: passed to :class:`~sb3_pointcloud.envs.dmc.DMCEnv` (e.g. ``environment_kwargs``).
    """
    from sb3_pointcloud.envs.dmc import DMCEnv

    check_suite_task(domain, task)
    check_obs_mode(obs_mode)
    check_num_points(num_points, obs_mode)
    if processor is not None and (num_points is not None or frame is not None):
        raise ValueError("num_points and frame configure the default processor; set them on yours instead")
    repeat = suite_action_repeat(domain, task) if action_repeat is None else action_repeat
    env: gym.Env = DMCEnv(domain, task, obs_mode="state", action_repeat=repeat, **env_kwargs)
    cameras = camera_list(cameras, [DEFAULT_CAMERA.get(domain, 0)])
    if obs_mode == "pointcloud" and processor is None:
        processor = dmc_suite_processor(env, domain, task, cameras[0], num_points, frame)
    seg = needs_segmentation(processor) if segmentation is None else segmentation
    env = MujocoCameraFrames(env, cameras, width, height, seg, **(render_kwargs or {}))
    return finish_observation(env, obs_mode, processor, frame_stack, include_state, width, height)
