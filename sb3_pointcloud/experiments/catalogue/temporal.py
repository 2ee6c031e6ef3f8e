"""The temporal experiments (the paper's open problem, multi-frame stacking, https://arxiv.org/abs/2306.06799):
MovingReacher3D with 1-3 frames, its chase, the temporal encoders and the true-state reference."""

from __future__ import annotations

import copy
from typing import Any

from sb3_pointcloud.envs.ids import (
    CHASE_KWARGS,
    MOVING_REACHER3D_ID,
    reacher3d_env_id,
)
from sb3_pointcloud.experiments.catalogue.common import REACHER3D_CPU_OVERRIDES, REACHER3D_TIMESTEPS
from sb3_pointcloud.experiments.catalogue.reacher3d import DRQ_POINTNET, REACHER_REPORTING, reacher3d_agent
from sb3_pointcloud.experiments.hyperparams import merge_overrides
from sb3_pointcloud.experiments.schema import AgentConfig, ExperimentConfig


def frames_label(k: int) -> str:
    """``"1 frame"``, ``"2 frames"``...: the frame count in agent labels."""
    return f"{k} frame{'s' if k > 1 else ''}"


#: The temporal encoders (:mod:`sb3_pointcloud.common.temporal`) beside the paper's one-hot early fusion
TEMPORAL_ENCODERS = {
    "PointNet one-hot": "pointnet",
    "PointNet late fusion": "pointnet_late",
    "PointNet motion": "pointnet_motion",
    "PointPatch ST": "pointpatch_st",
    "PointNet keypoints": "pointnet_keypoints",
}
#: Encoders whose kwargs are not the zoo entry's PointNet ones: the spatio-temporal point-patch transformer
#: at CPU sizes (16 patches of 16 points per frame, width 64, 2 layers; for the 64-341 points per frame of the
#: experiments)
TEMPORAL_ENCODER_KWARGS: dict[str, dict[str, Any]] = {
    "pointpatch_st": dict(num_patches=16, patch_size=16, mlp_dims=[32], width=64, layers=2),
}
TEMPORAL_FRAMES = (1, 2, 3)
#: features of the DMC entries' PointNet (drq_pc.yml), for temporal encoders with kwargs of their own
DMC_FEATURES_DIM = 50


def temporal_encoder_overrides(encoder: str, features_dim: int = 128) -> dict[str, Any]:
    """The ``policy_kwargs`` override that selects a temporal encoder; one with kwargs of its own
    (:data:`TEMPORAL_ENCODER_KWARGS`) gets them and ``features_dim`` (the zoo entry's PointNet kwargs would
    not fit it)."""
    policy_kwargs: dict[str, Any] = dict(features_extractor_class=encoder)
    if encoder in TEMPORAL_ENCODER_KWARGS:
        kwargs = dict(TEMPORAL_ENCODER_KWARGS[encoder], features_dim=features_dim)
        policy_kwargs["features_extractor_kwargs"] = kwargs
    return dict(policy_kwargs=policy_kwargs)


def state_reference_overrides(net_arch: list[int]) -> dict[str, Any]:
    """A state reference agent's overrides: DrQ's ``MlpPolicy`` with heads ``net_arch`` (a ``policy_kwargs``
    string, so that it replaces the zoo entry's encoder ``policy_kwargs`` instead of merging into them), no
    augmentation."""
    return dict(
        policy="MlpPolicy",
        augmentations=None,
        policy_kwargs=f"dict(net_arch={net_arch}, log_std_bounds=(-10.0, 2.0))",
    )


#: The temporal state reference's: the Reacher3D point agents' heads and RL settings
TEMPORAL_STATE_OVERRIDES = state_reference_overrides(REACHER3D_CPU_OVERRIDES["policy_kwargs"]["net_arch"])


def temporal_state_agent(label: str, frame_stack: int | None = None) -> AgentConfig:
    """DrQ on the true state (``k x [x0, r0, x1_t, r1]``) of MovingReacher3D (``frame_stack=k``) or of the
    static Reacher3D (``None``), with the point agents' RL settings: the learner's reference with perfect
    information (the clouds carry the state to a few centimetres, ``benchmarks/geometric_floor.py``), not a
    strict ceiling (a learned representation may train faster than the raw metres)."""
    env_kwargs: dict[str, Any] = {"obs_mode": "state"}
    if frame_stack is not None:
        env_kwargs["frame_stack"] = frame_stack
    # drq.yml's Reacher3D entry: the same RL settings as drq_pc.yml's, and no point-cloud env kwargs
    agent = reacher3d_agent(label, "rgb", augment=False, overrides=TEMPORAL_STATE_OVERRIDES)
    agent.env_kwargs = {**agent.env_kwargs, **env_kwargs}
    agent.env_id = MOVING_REACHER3D_ID if frame_stack is not None else reacher3d_env_id()
    agent.hyperparams_key = reacher3d_env_id("rgb")
    return agent


def _temporal_agents() -> list[AgentConfig]:
    """DrQ on MovingReacher3D: the RGB-D CNN (channel stacking) and each point-cloud encoder with 1 to 3
    frames, then the new encoders on the original (static, 1-frame) Reacher3D beside ``DrQ PointNet`` of the
    ``reacher3d`` experiment (its runs can be reused), to check they do not regress."""
    agents = []
    for k in TEMPORAL_FRAMES[:2]:
        agent = reacher3d_agent(f"DrQ RGB-D CNN {frames_label(k)}", "rgbd", augment=True)
        agent.env_id, agent.hyperparams_key = MOVING_REACHER3D_ID, reacher3d_env_id("rgbd")
        agent.env_kwargs = {**agent.env_kwargs, "frame_stack": k}
        agents.append(agent)
    for name, encoder in TEMPORAL_ENCODERS.items():
        overrides = temporal_encoder_overrides(encoder)
        for k in TEMPORAL_FRAMES:
            label = f"DrQ {name} {frames_label(k)}"
            agent = reacher3d_agent(label, "pointcloud", augment=True, overrides=overrides, frame_stack=k)
            agent.env_id, agent.hyperparams_key = MOVING_REACHER3D_ID, reacher3d_env_id()
            agents.append(agent)
    for k in TEMPORAL_FRAMES:
        agents.append(temporal_state_agent(f"DrQ state {frames_label(k)}", frame_stack=k))
    agents.append(DRQ_POINTNET)  # one-hot PointNet on Reacher3D, the agent of the reacher3d experiment
    agents.append(temporal_state_agent("Reacher3D DrQ state"))
    for name, encoder in list(TEMPORAL_ENCODERS.items())[1:]:
        overrides = temporal_encoder_overrides(encoder)
        agents.append(
            reacher3d_agent(f"Reacher3D DrQ {name}", "pointcloud", augment=True, overrides=overrides)
        )
    return agents


#: The multi-step velocity task at CPU sizes: MovingReacher3D's chase (10 steps per episode, the agent must
#: intercept the moving target), 64 points per frame, K = M = 1, a 10-step horizon's discount
CHASE_TIMESTEPS = 20_000
CHASE_ENV_KWARGS: dict[str, Any] = dict(CHASE_KWARGS, num_points=64)
CHASE_OVERRIDES: dict[str, Any] = dict(K=1, M=1, gamma=0.9, learning_starts=500, buffer_size=CHASE_TIMESTEPS)


def _chase_agents() -> list[AgentConfig]:
    """DrQ RGB-D CNN and one-hot PointNet with 1 and 2 frames, the temporal encoders with 2, on the chase."""
    agents = []
    for k in (1, 2):
        agent = reacher3d_agent(
            f"DrQ RGB-D CNN {frames_label(k)}", "rgbd", augment=True, overrides=CHASE_OVERRIDES, frame_stack=k
        )
        agent.env_id, agent.hyperparams_key = MOVING_REACHER3D_ID, reacher3d_env_id("rgbd")
        agent.env_kwargs = {**agent.env_kwargs, **CHASE_KWARGS}
        agents.append(agent)
    for name, encoder in TEMPORAL_ENCODERS.items():
        encoder_kwargs = temporal_encoder_overrides(encoder)
        overrides = merge_overrides(CHASE_OVERRIDES, encoder_kwargs)
        for k in (1, 2) if encoder == "pointnet" else (2,):
            label = f"DrQ {name} {frames_label(k)}"
            agent = reacher3d_agent(
                label, "pointcloud", augment=True, overrides=overrides, frame_stack=k, **CHASE_ENV_KWARGS
            )
            agent.env_id, agent.hyperparams_key = MOVING_REACHER3D_ID, reacher3d_env_id()
            agents.append(agent)
    return agents


#: The settings where the learner can reach the velocity task's goal (<= 0.5 m with 2 frames): DrQ on the true
#: state ends 0.36 ± 0.06 m there, 0.79 ± 0.02 m at the temporal experiment's (issue 45, the restated goal)
RESTATED_OVERRIDES: dict[str, Any] = dict(batch_size=16, gradient_steps=4, target_entropy=-15)
RESTATED_TIMESTEPS = 10_000
#: The temporal experiment's agents that the restated goal is measured with: 2 frames and the static task
RESTATED_AGENTS = (
    "DrQ PointPatch ST 2 frames",
    "DrQ PointNet one-hot 2 frames",
    "DrQ PointNet late fusion 2 frames",
    "DrQ PointNet keypoints 2 frames",
    "DrQ state 2 frames",
    "Reacher3D DrQ PointPatch ST",
    "Reacher3D DrQ PointNet keypoints",
    "DrQ PointNet",
    "Reacher3D DrQ state",
)


def _restated_agents() -> list[AgentConfig]:
    """The :data:`RESTATED_AGENTS` of the temporal experiment with :data:`RESTATED_OVERRIDES` merged in, as
    ``temporal --hp batch_size=16 gradient_steps=4 target_entropy=-15`` merges them (the same agent configs,
    so those runs are reused by ``--reuse``)."""
    by_label = {a.label: a for a in _temporal_agents()}
    agents = [copy.deepcopy(by_label[label]) for label in RESTATED_AGENTS]
    for agent in agents:
        agent.overrides = merge_overrides(agent.overrides, RESTATED_OVERRIDES)
    return agents


#: The reference policies of the velocity task (random, doing nothing, the best single-frame policy, the
#: oracle), run on its state env
MOVING_REACHER3D_REFERENCE: dict[str, Any] = dict(
    reference_env=MOVING_REACHER3D_ID.replace("-v0", "-state-v0"),
    reference_returns="sb3_pointcloud.envs.moving_reacher3d:reference_returns",
)


def experiments() -> list[ExperimentConfig]:
    """The paper's open problem on the CPU: MovingReacher3D, the restated goal's settings, the chase."""
    reacher = REACHER_REPORTING
    return [
        ExperimentConfig(
            name="temporal",
            description="The paper's open problem (multi-frame stacking): 1 to 3 frames of a moving target"
            " (MovingReacher3D) for the RGB-D CNN, one-hot PointNet and three new temporal "
            "encoders (late fusion, motion features, spatio-temporal point patches); the new encoders "
            "also on the static Reacher3D; DrQ on the true state of both as the learner's reference.",
            agents=_temporal_agents(),
            timesteps=REACHER3D_TIMESTEPS,
            extra=dict(MOVING_REACHER3D_REFERENCE),
            **reacher,  # type: ignore[arg-type]
        ),
        ExperimentConfig(
            name="temporal-restated",
            description="The velocity task's restated goal (issue 45): the temporal experiment's 2-frame "
            "encoders, the static task and DrQ on the true state at batch 16, 4 updates per step, target "
            "entropy -15, 10k steps (goal: <= 0.5 m with 2 frames).",
            agents=_restated_agents(),
            timesteps=RESTATED_TIMESTEPS,
            extra=dict(MOVING_REACHER3D_REFERENCE),
            **reacher,  # type: ignore[arg-type]
        ),
        ExperimentConfig(
            name="temporal-chase",
            description="A multi-step velocity task on the CPU: MovingReacher3D's chase (10 steps, intercept "
            "the moving target), the RGB-D CNN and one-hot PointNet with 1 and 2 frames, the temporal "
            "encoders with 2.",
            agents=_chase_agents(),
            timesteps=CHASE_TIMESTEPS,
            extra=dict(
                reference_env=MOVING_REACHER3D_ID.replace("-v0", "-state-v0"),
                reference_env_kwargs=CHASE_KWARGS,
                reference_returns="sb3_pointcloud.envs.moving_reacher3d:chase_reference_returns",
            ),
            **{**reacher, "eval_episodes": 50, "smoothing": 20},  # type: ignore[arg-type]
        ),
    ]
