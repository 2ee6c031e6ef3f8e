"""Environments of the paper (https://arxiv.org/abs/2306.06799) and their Gymnasium registration.

:func:`register_envs` (idempotent; called on ``import sb3_pointcloud``) registers, in the
``sb3_pointcloud`` namespace:

- ``sb3_pointcloud/Reacher3D-v0``: :func:`~sb3_pointcloud.envs.reacher3d.make_reacher3d`.
- ``sb3_pointcloud/MovingReacher3D-v0``: its moving-target variant, a velocity task for multi-frame encoders
  (:func:`~sb3_pointcloud.envs.moving_reacher3d.make_moving_reacher3d`).
- ``sb3_pointcloud/dmc-<domain>-<task>-v0`` for the six PlaNet tasks: ``dmc-cartpole-swingup-v0``,
  ``dmc-reacher-easy-v0``, ``dmc-cheetah-run-v0``, ``dmc-finger-spin-v0``, ``dmc-ball_in_cup-catch-v0``,
  ``dmc-walker-walk-v0`` (:func:`~sb3_pointcloud.envs.dmc.make_dmc`).
- ``sb3_pointcloud/<Name>-v5`` for Gymnasium's MuJoCo locomotion set (``HalfCheetah``, ``Hopper``,
  ``Walker2d``, ``Ant``, ``Humanoid``, ``HumanoidStandup``, ``Swimmer``) seen from their ``track`` camera
  (:func:`~sb3_pointcloud.envs.gym_mujoco.make_gym_mujoco`). Any other MuJoCo scene:
  :func:`~sb3_pointcloud.envs.pointcloud_env.make_pointcloud_env`.

All take ``obs_mode=`` (``"state"``, ``"rgb"``, ``"rgbd"`` or ``"pointcloud"``, the default) and
``frame_stack=``, plus the keyword arguments of their factory, e.g.
``gym.make("sb3_pointcloud/dmc-cheetah-run-v0", obs_mode="rgb", frame_stack=3)``. For tools that select
settings by env id (RL Zoo hyperparameter files), every id also exists with the mode baked in:
``sb3_pointcloud/Reacher3D-rgb-v0``, ``sb3_pointcloud/dmc-cheetah-run-pointcloud-v0``, ...

Registration imports neither mujoco nor dm_control; the env modules choose a headless GL backend
(:func:`~sb3_pointcloud.envs.rendering.ensure_headless_gl`) when first imported.
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium as gym

from sb3_pointcloud.envs.ids import (
    ARENA_CROPS,
    CHASE_KWARGS,
    DMC_FRAME_STACK,
    DMC_TASKS,
    MOVING_REACHER3D_ID,
    NAMESPACE,
    PLANET_TASKS,
    REACHER3D_ID,
    dmc_env_id,
    moving_reacher3d_env_id,
    reacher3d_env_id,
)
from sb3_pointcloud.envs.obs_modes import OBS_MODES


def env_ids(with_modes: bool = False) -> list[str]:
    """All registered ids (``with_modes``: also the ids with the mode baked in)."""
    modes: tuple[str | None, ...] = (None, *OBS_MODES) if with_modes else (None,)
    return (
        [reacher3d_env_id(m) for m in modes]
        + [moving_reacher3d_env_id(m) for m in modes]
        + [dmc_env_id(d, t, m) for d, t in DMC_TASKS for m in modes]
    )


def register_envs() -> None:
    """Register every env id with Gymnasium (idempotent)."""
    from sb3_pointcloud.envs.gym_mujoco import register_gym_mujoco_envs

    register_gym_mujoco_envs()
    for mode in (None, *OBS_MODES):
        kwargs = {"obs_mode": mode} if mode else {}
        if reacher3d_env_id(mode) not in gym.registry:
            gym.register(
                reacher3d_env_id(mode),
                entry_point="sb3_pointcloud.envs.reacher3d:make_reacher3d",
                kwargs=kwargs,
            )
        if moving_reacher3d_env_id(mode) not in gym.registry:
            gym.register(
                moving_reacher3d_env_id(mode),
                entry_point="sb3_pointcloud.envs.moving_reacher3d:make_moving_reacher3d",
                kwargs=kwargs,
            )
        for domain, task in DMC_TASKS:
            if dmc_env_id(domain, task, mode) not in gym.registry:
                gym.register(
                    dmc_env_id(domain, task, mode),
                    entry_point="sb3_pointcloud.envs.dmc:make_dmc",
                    kwargs={"domain": domain, "task": task, **kwargs},
                )


# Heavy classes (they import mujoco / dm_control), loaded on first access.
_LAZY = {
    "DMCEnv": "dmc",
    "make_dmc": "dmc",
    "dmc_processor": "dmc",
    "MovingReacher3DEnv": "moving_reacher3d",
    "make_moving_reacher3d": "moving_reacher3d",
    "Reacher3DEnv": "reacher3d",
    "make_reacher3d": "reacher3d",
    "reacher3d_processor": "reacher3d",
    "MujocoCamera": "rendering",
    "ensure_headless_gl": "rendering",
    "point_statistics": "stats",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "ARENA_CROPS",
    "CHASE_KWARGS",
    "DMC_FRAME_STACK",
    "DMC_TASKS",
    "MOVING_REACHER3D_ID",
    "NAMESPACE",
    "PLANET_TASKS",
    "REACHER3D_ID",
    "DMCEnv",
    "MovingReacher3DEnv",
    "MujocoCamera",
    "Reacher3DEnv",
    "dmc_env_id",
    "dmc_processor",
    "ensure_headless_gl",
    "env_ids",
    "make_dmc",
    "make_moving_reacher3d",
    "make_reacher3d",
    "moving_reacher3d_env_id",
    "point_statistics",
    "reacher3d_env_id",
    "reacher3d_processor",
    "register_envs",
]
