"""ManiSkill3 point-cloud tasks for SB3 (paper: https://arxiv.org/abs/2306.06799, Appendix A).

Importing this package imports neither mani_skill nor SAPIEN: :func:`register_maniskill_envs` registers
entry-point strings, and ManiSkill is imported at ``gym.make`` time (after ``VK_ICD_FILENAMES`` is set).

.. code-block:: python

    import gymnasium as gym
    from sb3_pointcloud.envs.maniskill import register_maniskill_envs

    register_maniskill_envs()
    env = gym.make("sb3_pointcloud/ManiSkill-PickCube-pointcloud-v0")  # Dict(points (1200, 9), state)

See ``docs/maniskill.md``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from sb3_pointcloud.envs.maniskill.assets import ManiSkillAssetError, check_assets, missing_assets
from sb3_pointcloud.envs.maniskill.tasks import (
    MANISKILL2_ONLY,
    TASKS,
    ManiSkillTask,
    UnsupportedTaskError,
    get_task,
)
from sb3_pointcloud.envs.maniskill.vulkan import VulkanUnavailableError, ensure_vulkan_icd

ENTRY_POINT = "sb3_pointcloud.envs.maniskill.adapter:make_maniskill_pointcloud_env"
UNSUPPORTED_ENTRY_POINT = "sb3_pointcloud.envs.maniskill:make_unsupported"
REGISTERED_IDS = tuple(task.registered_id for task in TASKS.values())


def make_unsupported(task: str, **kwargs):
    """Entry point of the ManiSkill2-only ids of the paper: raises :class:`UnsupportedTaskError`."""
    get_task(task)
    raise AssertionError("unreachable")  # pragma: no cover


def batched_vec_env_kwargs(env_id: str, env_kwargs: dict[str, Any] | None) -> dict[str, Any] | None:
    """``ManiSkillPointCloudVecEnv`` keyword arguments (``task`` included, ``num_envs`` / ``seed`` not) for
    a registered ``sb3_pointcloud/ManiSkill-*`` id whose ``env_kwargs`` name a ``sim_backend``, else ``None``.

    This is how RL Zoo (``sb3_pointcloud.zoo``) trains on ManiSkill's batched GPU simulation: a YAML entry
    with ``env_kwargs: {sim_backend: physx_cuda}`` and ``n_envs: 512`` gives one VecEnv of 512 scenes.
    """
    if not env_kwargs or "sim_backend" not in env_kwargs:
        return None
    by_id = {task.registered_id: task for task in TASKS.values()}
    if env_id not in by_id:
        return None
    return {"task": by_id[env_id].name, **env_kwargs}


def register_maniskill_envs() -> list[str]:
    """Register ``sb3_pointcloud/ManiSkill-<Task>-pointcloud-v0`` for every task of
    :data:`~sb3_pointcloud.envs.maniskill.tasks.TASKS` (reward ``"normalized_dense"``, ManiSkill's episode
    lengths), and ids for PushChair / MoveBucket that fail with a clear error. Idempotent.

    :return: the registered ids (the ManiSkill3 ones).
    """
    for task in TASKS.values():
        if task.registered_id not in gym.registry:
            gym.register(
                task.registered_id,
                entry_point=ENTRY_POINT,
                max_episode_steps=task.max_episode_steps,
                kwargs={"task": task.name},
            )
    for name in MANISKILL2_ONLY:
        env_id = f"sb3_pointcloud/ManiSkill-{name}-pointcloud-v0"
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=UNSUPPORTED_ENTRY_POINT, kwargs={"task": name})
    return list(REGISTERED_IDS)


def __getattr__(name: str):
    # Heavier classes load on first use (they import torch processing code, not mani_skill).
    if name in ("ManiSkillPointCloudEnv", "make_maniskill_pointcloud_env", "make_maniskill_env"):
        from sb3_pointcloud.envs.maniskill import adapter

        return getattr(adapter, name)
    if name == "ManiSkillPointCloudVecEnv":
        from sb3_pointcloud.envs.maniskill import vec_env

        return vec_env.ManiSkillPointCloudVecEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "MANISKILL2_ONLY",
    "REGISTERED_IDS",
    "TASKS",
    "ManiSkillAssetError",
    "ManiSkillPointCloudEnv",
    "ManiSkillPointCloudVecEnv",
    "ManiSkillTask",
    "UnsupportedTaskError",
    "VulkanUnavailableError",
    "batched_vec_env_kwargs",
    "check_assets",
    "ensure_vulkan_icd",
    "get_task",
    "make_maniskill_env",
    "make_maniskill_pointcloud_env",
    "missing_assets",
    "register_maniskill_envs",
]
