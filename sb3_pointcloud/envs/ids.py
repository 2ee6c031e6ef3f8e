"""The package's env ids and the facts they stand for, written once: the namespace, the registered ids,
the chase task's kwargs, the DMC frame stack and the PlaNet task table. Imports nothing heavy (no mujoco,
no dm_control), so registration, zoo files and experiment catalogues can use it.
"""

from __future__ import annotations

from typing import Any

NAMESPACE = "sb3_pointcloud"
REACHER3D_ID = f"{NAMESPACE}/Reacher3D-v0"
MOVING_REACHER3D_ID = f"{NAMESPACE}/MovingReacher3D-v0"
#: MovingReacher3D's multi-step chase task: 10 steps per episode, at most 8 m per axis per step, so the agent
#: must intercept the moving target (``gym.make(MOVING_REACHER3D_ID, **CHASE_KWARGS)``)
CHASE_KWARGS: dict[str, Any] = dict(episode_steps=10, action_scale=8.0)
#: Frames the DMC envs stack by default: the paper's code and DrQ stack 3 in every DMC experiment (clouds
#: along the points axis with one-hot frame ids, images and states along channels).
DMC_FRAME_STACK = 3
#: The PlaNet benchmark's six DMC tasks (paper, Sec. 5.1 and Appendix A.1): (domain, task) -> (PlaNet action
#: repeat, the paper's target number of agent points)
PLANET_TASKS: dict[tuple[str, str], tuple[int, int]] = {
    ("cartpole", "swingup"): (8, 256),
    ("reacher", "easy"): (4, 256),
    ("cheetah", "run"): (4, 256),
    ("finger", "spin"): (2, 384),
    ("ball_in_cup", "catch"): (4, 128),
    ("walker", "walk"): (2, 384),
}
DMC_TASKS: tuple[tuple[str, str], ...] = tuple(PLANET_TASKS)
#: ``crop`` boxes that drop static arena scenery above the floor, which the paper's ground split counts as
#: agent points: reacher's four walls (planes at |x|, |y| = 0.3, 4 cm high) are 60% of its ~550 agent
#: points per frame (target 27%, arm + hand + finger 13%), so the paper's 256 agent samples hold ~33 arm
#: points. Opt-in, not the paper's settings:
#: ``gym.make(dmc_env_id("reacher", "easy"), crop=ARENA_CROPS["reacher"])``.
ARENA_CROPS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "reacher": ((-0.29, -0.29, -1.0), (0.29, 0.29, 1.0)),
}


def dmc_env_id(domain: str, task: str, obs_mode: str | None = None) -> str:
    """Registered id of a PlaNet task, optionally with ``obs_mode`` baked in."""
    mode = f"-{obs_mode}" if obs_mode else ""
    return f"{NAMESPACE}/dmc-{domain}-{task}{mode}-v0"


def reacher3d_env_id(obs_mode: str | None = None) -> str:
    """Registered id of 3D Reacher, optionally with ``obs_mode`` baked in."""
    return f"{NAMESPACE}/Reacher3D{f'-{obs_mode}' if obs_mode else ''}-v0"


def moving_reacher3d_env_id(obs_mode: str | None = None) -> str:
    """Registered id of the moving-target 3D Reacher, optionally with ``obs_mode`` baked in."""
    return f"{NAMESPACE}/MovingReacher3D{f'-{obs_mode}' if obs_mode else ''}-v0"
