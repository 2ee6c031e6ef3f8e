"""Env factories the experiments need beyond the registered ids.

:func:`make_dmc_split`: a PlaNet DMC task whose point cloud has a fixed number of agent and ground points
(the downsampling ablation of https://arxiv.org/abs/2306.06799, Fig. "downsample": 512 points per frame,
varying the share on the agent body). The registered ``make_dmc`` always samples a third of the agent
target on the ground.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from sb3_pointcloud.envs.ids import DMC_FRAME_STACK


def make_dmc_split(
    domain: str,
    task: str,
    agent_points: int,
    ground_points: int,
    frame_stack: int = DMC_FRAME_STACK,
    frame: str = "camera_xy",
    include_state: bool = False,
    **kwargs: Any,
) -> gym.Env:
    """A DMC point-cloud env with ``agent_points`` + ``ground_points`` points per frame (the paper's clip
    at 10 m and ground split at ``min z + 0.008``), xyz + rgb.

    :param domain: dm_control domain.
    :param task: task of the domain.
    :param agent_points: points sampled on the agent body (non-ground).
    :param ground_points: points sampled on the ground.
    :param frame_stack: frames to stack along the points axis (3, the DMC default of the paper and of
        :func:`~sb3_pointcloud.envs.dmc.make_dmc`).
    :param frame: ``"camera_xy"`` (paper) or ``"world"``.
    :param include_state: observe ``Dict(points, state)``.
    :param kwargs: passed to :class:`~sb3_pointcloud.envs.dmc.DMCEnv`.
    """
    from sb3_pointcloud.envs.dmc import DISTANCE_CLIP, GROUND_TOLERANCE, DMCEnv
    from sb3_pointcloud.envs.obs_modes import wrap_observation
    from sb3_pointcloud.pointcloud.processing import (
        DistanceClip,
        GroundSplit,
        GroupSampler,
        PointCloudProcessor,
    )

    processor = PointCloudProcessor(
        GroupSampler({"agent": agent_points, "ground": ground_points}),
        steps=[DistanceClip(DISTANCE_CLIP), GroundSplit(GROUND_TOLERANCE)],
        frame=frame,
    )
    env = DMCEnv(domain, task, obs_mode="state", **kwargs)
    return wrap_observation(env, "pointcloud", processor, frame_stack, include_state)
