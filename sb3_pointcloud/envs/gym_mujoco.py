"""Gymnasium's MuJoCo v5 locomotion envs in point-cloud mode, registered as ``sb3_pointcloud/<Name>-v5``.

``gym.make("sb3_pointcloud/HalfCheetah-v5")`` is ``gym.make("HalfCheetah-v5")`` (same dynamics, rewards,
terminations and 1000-step time limit) observed as a cloud:
:func:`~sb3_pointcloud.envs.pointcloud_env.make_pointcloud_env` with the env's ``"track"`` camera (it follows
the centre of mass, so the cloud is in the ``camera_xy`` frame: world orientation and height, origin
under the camera), 84x84 pixels, exact depth, and
:func:`~sb3_pointcloud.envs.mujoco_scene.default_mujoco_processor` (10 m clip, ground = the floor geom by
segmentation, the agent target of :data:`GYM_MUJOCO_TASKS` and a third of it on the ground, xyz + rgb).

The agent targets sit a little below the mean number of robot points a random-policy frame has (as the
paper's DMC targets do; ``python -m sb3_pointcloud.envs.stats --env sb3_pointcloud/Hopper-v5``), so the
robot is downsampled in most frames and padded by repeats in the others. Every id takes ``obs_mode``
(``pointcloud``, ``rgb``, ``rgbd``, ``state``), ``frame_stack``, ``num_points``, ``include_state``,
``cameras`` ... and the Gymnasium env's own keyword arguments, e.g.
``gym.make("sb3_pointcloud/Ant-v5", frame_stack=3, ctrl_cost_weight=0.1)``; ids with the mode baked in
(``sb3_pointcloud/Ant-pointcloud-v5``) exist for RL Zoo hyperparameter files.

Registering imports neither mujoco nor Gymnasium's MuJoCo envs.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym

from sb3_pointcloud.envs.ids import NAMESPACE
from sb3_pointcloud.envs.mujoco_scene import CameraSpec
from sb3_pointcloud.envs.obs_modes import OBS_MODES
from sb3_pointcloud.envs.pointcloud_env import make_pointcloud_env

#: Gymnasium id -> agent points of the default processor (mean robot points per frame before sampling,
#: 2 random-policy episodes of 200 steps, ``track`` camera at 84x84: HalfCheetah 296, Hopper 215,
#: Walker2d 229, Ant 737, Humanoid 175, HumanoidStandup 297, Swimmer 340).
GYM_MUJOCO_TASKS: dict[str, int] = {
    "HalfCheetah-v5": 256,
    "Hopper-v5": 192,
    "Walker2d-v5": 192,
    "Ant-v5": 512,
    "Humanoid-v5": 128,
    "HumanoidStandup-v5": 256,
    "Swimmer-v5": 256,
}


def gym_mujoco_env_id(gym_id: str, obs_mode: str | None = None) -> str:
    """Our id of a Gymnasium MuJoCo env (``"HalfCheetah-v5"`` -> ``"sb3_pointcloud/HalfCheetah-v5"``),
    optionally with ``obs_mode`` baked in (``sb3_pointcloud/HalfCheetah-pointcloud-v5``)."""
    name, version = gym_id.rsplit("-", 1)
    return f"{NAMESPACE}/{name}{f'-{obs_mode}' if obs_mode else ''}-{version}"


def gym_mujoco_env_ids(with_modes: bool = False) -> list[str]:
    """Every registered id of :data:`GYM_MUJOCO_TASKS` (``with_modes``: also the baked-mode ids)."""
    modes: tuple[str | None, ...] = (None, *OBS_MODES) if with_modes else (None,)
    return [gym_mujoco_env_id(g, m) for g in GYM_MUJOCO_TASKS for m in modes]


def make_gym_mujoco(
    gym_id: str,
    obs_mode: str = "pointcloud",
    num_points: int | None = None,
    cameras: Sequence[CameraSpec] | None = None,
    frame_stack: int = 1,
    include_state: bool = False,
    **kwargs: Any,
) -> gym.Env:
    """A Gymnasium MuJoCo env of :data:`GYM_MUJOCO_TASKS` with this module's defaults (the entry point of
    ``sb3_pointcloud/<Name>-v5``).

    :param gym_id: Gymnasium id, e.g. ``"HalfCheetah-v5"``.
    :param obs_mode: ``"pointcloud"``, ``"rgb"``, ``"rgbd"`` or ``"state"``.
    :param num_points: agent points (``None``: the table's); point-cloud mode only.
    :param cameras: cameras (``None``: ``["track"]``).
    :param frame_stack: frames to stack.
    :param include_state: ``Dict(points, state)`` with Gymnasium's observation as the state.
    :param kwargs: :func:`~sb3_pointcloud.envs.pointcloud_env.make_pointcloud_env` keyword arguments
        (``width``, ``height``, ``render_kwargs`` ...) and the Gymnasium env's own.
    """
    if gym_id not in GYM_MUJOCO_TASKS:
        raise ValueError(f"{gym_id!r} is not one of {list(GYM_MUJOCO_TASKS)}; use make_pointcloud_env")
    if obs_mode == "pointcloud" and num_points is None and "processor" not in kwargs:
        num_points = GYM_MUJOCO_TASKS[gym_id]
    return make_pointcloud_env(
        gym_id,
        ["track"] if cameras is None else cameras,
        obs_mode=obs_mode,
        num_points=num_points,
        frame_stack=frame_stack,
        include_state=include_state,
        **kwargs,
    )


def _default_num_points(env_kwargs: dict[str, Any]) -> int:
    return GYM_MUJOCO_TASKS[env_kwargs["gym_id"]]


#: What ``num_points=None`` resolves to (read by the Optuna sampler, :mod:`sb3_pointcloud.zoo`).
make_gym_mujoco.default_num_points = _default_num_points  # type: ignore[attr-defined]


def register_gym_mujoco_envs() -> None:
    """Register ``sb3_pointcloud/<Name>-v5`` (and the baked-mode ids) for :data:`GYM_MUJOCO_TASKS`
    (idempotent)."""
    for gym_id in GYM_MUJOCO_TASKS:
        for mode in (None, *OBS_MODES):
            env_id = gym_mujoco_env_id(gym_id, mode)
            if env_id not in gym.registry:
                kwargs: dict[str, Any] = {"gym_id": gym_id, **({"obs_mode": mode} if mode else {})}
                gym.register(
                    env_id, entry_point="sb3_pointcloud.envs.gym_mujoco:make_gym_mujoco", kwargs=kwargs
                )
