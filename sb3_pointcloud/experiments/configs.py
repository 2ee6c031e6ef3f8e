"""The experiments of "On the Efficacy of 3D Point Cloud Reinforcement Learning"
(https://arxiv.org/abs/2306.06799) as agent x seed grids.

An :class:`AgentConfig` is an algorithm + env id + env kwargs + an entry of a zoo hyperparameter file
(``zoo_hyperparams/<file>``, RL Zoo format) + overrides. An :class:`ExperimentConfig` is a list of agents,
a default budget, and what to report. ``EXPERIMENTS`` holds them by name; ``python -m
sb3_pointcloud.experiments list`` prints them.

Budgets: ``timesteps`` is what fits this project's 2-core CPU machine (or a shortened run, labelled as
such); ``paper_timesteps`` is the paper's budget, given for GPU machines in ``command``.
"""

from __future__ import annotations

import copy
from typing import Any

from sb3_pointcloud.envs.ids import (
    ARENA_CROPS,
    CHASE_KWARGS,
    DMC_FRAME_STACK,
    MOVING_REACHER3D_ID,
    PLANET_TASKS,
    dmc_env_id,
    reacher3d_env_id,
)
from sb3_pointcloud.experiments.hyperparams import merge_overrides
from sb3_pointcloud.experiments.schema import AgentConfig, ExperimentConfig

PAPER_URL = "https://arxiv.org/abs/2306.06799"
#: Default Reacher3D budget (agent steps = episodes) of every Reacher3D experiment, so that their runs can be
#: shared with ``--reuse``; sized for the 2-core CPU machine (``benchmarks/experiment_speed.py``).
REACHER3D_TIMESTEPS = 3000
#: CPU-budget deviations shared by every Reacher3D agent (measured with benchmarks/experiment_speed.py: at the
#: paper's settings a DrQ RGB-D step takes ~2.9 s on one core, so 3 seeds x 6 agents cannot train here).
#: The paper's settings: ``--hp batch_size=128 "policy_kwargs={net_arch: [1024, 1024]}"``
#: ``--env-kwargs image_size=84``.
REACHER3D_CPU_OVERRIDES: dict[str, Any] = dict(batch_size=32, policy_kwargs=dict(net_arch=[256, 256]))
REACHER3D_CPU_ENV_KWARGS: dict[str, Any] = dict(image_size=42)

#: The six PlaNet tasks (domain, task) -> PlaNet action repeat, in the order of the experiments (the table is
#: :data:`sb3_pointcloud.envs.ids.PLANET_TASKS`)
PLANET_ACTION_REPEAT: dict[tuple[str, str], int] = {
    task: repeat for task, (repeat, _) in sorted(PLANET_TASKS.items())
}
#: PlaNet benchmark budget in simulator steps (DrQ's curves), i.e. ``500k / action_repeat`` agent steps.
PLANET_SIM_STEPS = 500_000


# The paper's hyperparameters (Appendix A) live in the zoo files only (sb3_pointcloud/zoo/hyperparams/, the
# same files as zoo_hyperparams/): every agent below names its file, and the overrides are this CPU's sizes.
#: SparseConvNet on Reacher3D: 128 points on two spheres of radius 1-2.5 m are ~0.5 m apart, so voxels of
#: 0.75 m give each voxel neighbours (at the DMC default of 0.05 m every point would be alone).
REACHER3D_SPARSECONV_KWARGS: dict[str, Any] = dict(features_dim=128, voxel_size=0.75)
REACHER3D_SPARSECONV: dict[str, Any] = dict(
    features_extractor_class="sparseconv", features_extractor_kwargs=REACHER3D_SPARSECONV_KWARGS
)


# ------------------------------------------------------------------------------------------- Reacher3D
def zoo_file(obs_mode: str) -> str:
    """Zoo file of the DrQ agents: ``drq_pc.yml`` for point clouds, ``drq.yml`` for images."""
    return "drq_pc.yml" if obs_mode == "pointcloud" else "drq.yml"


def augmentation_override(augment: bool) -> dict[str, Any]:
    """DrQ keeps the zoo file's augmentations; the paper's "SAC" is DrQ without augmentation."""
    return {} if augment else {"augmentations": None}


def reacher3d_agent(
    label: str, obs_mode: str, augment: bool, overrides: dict[str, Any] | None = None, **env_kwargs: Any
) -> AgentConfig:
    """A Reacher3D agent: DrQ (the zoo file's augmentations: the 3D random shift, or DrQ's image shift) or
    "SAC" (the same without augmentation), from ``drq_pc.yml`` (clouds) or ``drq.yml`` (images)."""
    return AgentConfig(
        label=label,
        algo="drq",
        env_id=reacher3d_env_id(obs_mode),
        env_kwargs={**REACHER3D_CPU_ENV_KWARGS, **env_kwargs},
        hyperparams_file=zoo_file(obs_mode),
        overrides=merge_overrides(
            merge_overrides(REACHER3D_CPU_OVERRIDES, augmentation_override(augment)), overrides or {}
        ),
    )


SAC_POINTNET = reacher3d_agent("SAC PointNet", "pointcloud", augment=False)
DRQ_POINTNET = reacher3d_agent("DrQ PointNet", "pointcloud", augment=True)
SAC_RGBD = reacher3d_agent("SAC RGB-D", "rgbd", augment=False)
DRQ_RGBD = reacher3d_agent("DrQ RGB-D", "rgbd", augment=True)
SAC_RGB = reacher3d_agent("SAC RGB", "rgb", augment=False)
DRQ_RGB = reacher3d_agent("DrQ RGB", "rgb", augment=True)
SPARSECONV = dict(policy_kwargs=REACHER3D_SPARSECONV)
SAC_SPARSECONV = reacher3d_agent("SAC SparseConv", "pointcloud", augment=False, overrides=SPARSECONV)
DRQ_SPARSECONV = reacher3d_agent("DrQ SparseConv", "pointcloud", augment=True, overrides=SPARSECONV)
#: The released code's SparseCNN (issue 26): strided convs [64, 64, 128], voxel mean; the same 0.75 m voxels
SPARSECONV_PAPER_CODE = dict(
    policy_kwargs={
        **REACHER3D_SPARSECONV,
        "features_extractor_kwargs": {**REACHER3D_SPARSECONV_KWARGS, "arch": "paper_code"},
    }
)
SAC_SPARSECONV_PAPER_CODE = reacher3d_agent(
    "SAC SparseConv paper code", "pointcloud", augment=False, overrides=SPARSECONV_PAPER_CODE
)
DRQ_SPARSECONV_PAPER_CODE = reacher3d_agent(
    "DrQ SparseConv paper code", "pointcloud", augment=True, overrides=SPARSECONV_PAPER_CODE
)
#: The paper's other 3D augmentation, a z-rotation alone (the DrQ agents above shift)
ROTATE = dict(augmentations="rotate")
DRQ_POINTNET_ROTATE = reacher3d_agent("DrQ PointNet rotate", "pointcloud", augment=True, overrides=ROTATE)
DRQ_SPARSECONV_ROTATE = reacher3d_agent(
    "DrQ SparseConv rotate", "pointcloud", augment=True, overrides={**SPARSECONV, **ROTATE}
)
#: Shifts of the robustness analyses: [Δ, Δ, Δ] m for clouds, Δ pixels for images
ROBUSTNESS_SHIFTS: dict[str, Any] = dict(
    point_shifts=[0.0, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 4.0], pixel_shifts=[0, 1, 2, 4, 8], n_observations=256
)
#: The learning-parity check of bf16 mixed precision: DrQ PointNet in fp32 (the default is bf16 on CPUs with
#: bf16 matrix units since this check) and with its encoder in bf16
DRQ_POINTNET_FP32 = reacher3d_agent(
    "DrQ PointNet fp32", "pointcloud", augment=True, overrides=dict(policy_kwargs=dict(mixed_precision=None))
)
DRQ_POINTNET_BF16 = reacher3d_agent(
    "DrQ PointNet bf16",
    "pointcloud",
    augment=True,
    overrides=dict(policy_kwargs=dict(mixed_precision="bf16")),
)
#: The paper's further point augmentations on PointNet (Sec. 4.3, Fig. moreaugs): each one alone
MORE_AUGMENTATION_AGENTS = [
    reacher3d_agent(f"DrQ PointNet {name}", "pointcloud", augment=True, overrides={"augmentations": name})
    for name in ("jitter", "color", "dropout")
]


# ---------------------------------------------------------------------------------------------- temporal
def frames_label(k: int) -> str:
    """``"1 frame"``, ``"2 frames"``...: the frame count in agent labels."""
    return f"{k} frame{'s' if k > 1 else ''}"


#: The temporal encoders (:mod:`sb3_pointcloud.common.temporal`) beside the paper's one-hot early fusion
TEMPORAL_ENCODERS = {
    "PointNet one-hot": "pointnet",
    "PointNet late fusion": "pointnet_late",
    "PointNet motion": "pointnet_motion",
    "PointPatch ST": "pointpatch_st",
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


# ----------------------------------------------------------------------------------------------- DMC
#: Where the paper finds point clouds trailing images and blames frame stacking
TEMPORAL_DMC_TASKS = (("cheetah", "run"), ("walker", "walk"))


def dmc_agent(
    label: str, domain: str, task: str, obs_mode: str, augment: bool, **env_kwargs: Any
) -> AgentConfig:
    """A PlaNet-benchmark agent with the paper's DMC hyperparameters (PointNet [64,128,256] -> 50), stacking
    ``frame_stack`` frames (default: the paper's 3)."""
    return AgentConfig(
        label=label,
        algo="drq",
        env_id=dmc_env_id(domain, task, obs_mode),
        env_kwargs={"frame_stack": DMC_FRAME_STACK, **env_kwargs},
        hyperparams_file=zoo_file(obs_mode),
        overrides=augmentation_override(augment),
    )


def _dmc_budget(domain: str, task: str) -> int:
    return PLANET_SIM_STEPS // PLANET_ACTION_REPEAT[(domain, task)]


DOWNSAMPLING_TASK = ("cheetah", "run")
DOWNSAMPLING_SHARES = (0.25, 0.5, 0.75, 1.0)
DOWNSAMPLING_POINTS = 512


def _downsampling_agents() -> list[AgentConfig]:
    agents = []
    for share in DOWNSAMPLING_SHARES:
        n_agent = round(DOWNSAMPLING_POINTS * share)
        agent = dmc_agent(
            f"SAC PointNet {n_agent} agent + {DOWNSAMPLING_POINTS - n_agent} ground",
            *DOWNSAMPLING_TASK,
            "pointcloud",
            augment=False,
        )
        agent.env_id = "sb3_pointcloud.experiments.envs:make_dmc_split"
        agent.env_kwargs = dict(
            domain=DOWNSAMPLING_TASK[0],
            task=DOWNSAMPLING_TASK[1],
            agent_points=n_agent,
            ground_points=DOWNSAMPLING_POINTS - n_agent,
            frame_stack=DMC_FRAME_STACK,
        )
        agents.append(agent)
    return agents


def _frame_stack_agents() -> list[AgentConfig]:
    agents = []
    for domain, task in (("cheetah", "run"), ("walker", "walk")):
        for obs_mode, name in (("pointcloud", "PointNet"), ("rgb", "CNN RGB")):
            for k in (1, 2):
                label = f"{domain}-{task} SAC {name} {frames_label(k)}"
                agent = dmc_agent(label, domain, task, obs_mode, augment=False, frame_stack=k)
                agent.timesteps = _dmc_budget(domain, task)
                agents.append(agent)
    return agents


#: A multi-step task whose velocities must be read from the frames (the observation is the cloud alone),
#: sized for the 2-core CPU: 20k agent steps, 64 + 21 points per frame, smaller networks and batch, and one
#: augmented copy for target and estimate (K = M = 1, as DrQ-v2); a DrQ step at batch 64, K = M = 2 takes
#: ~0.15 s here, 50 min per run
MULTISTEP_TASK = ("cartpole", "balance")
MULTISTEP_TIMESTEPS = 20_000
MULTISTEP_ENV_KWARGS: dict[str, Any] = dict(action_repeat=8, num_points=64)
MULTISTEP_CPU_OVERRIDES: dict[str, Any] = dict(
    batch_size=32,
    K=1,
    M=1,
    buffer_size=MULTISTEP_TIMESTEPS,
    policy_kwargs=dict(features_extractor_kwargs=dict(mlp_dims=[32, 64, 128]), net_arch=[256, 256]),
)


#: The CNN's share of those sizes (its encoder keeps the zoo file's)
MULTISTEP_CNN_OVERRIDES: dict[str, Any] = {
    **MULTISTEP_CPU_OVERRIDES,
    "policy_kwargs": dict(net_arch=MULTISTEP_CPU_OVERRIDES["policy_kwargs"]["net_arch"]),
}


def _multistep_agent(
    label: str, obs_mode: str, k: int, overrides: dict[str, Any], **env_kwargs: Any
) -> AgentConfig:
    """A DrQ agent on cartpole-balance with ``k`` frames, built by ``make_dmc`` (not a registered id)."""
    agent = dmc_agent(label, *MULTISTEP_TASK, obs_mode, True, frame_stack=k, **env_kwargs)
    agent.env_id, agent.hyperparams_key = "sb3_pointcloud.envs.dmc:make_dmc", "default"
    mode = {} if obs_mode == "pointcloud" else {"obs_mode": obs_mode}  # make_dmc's default: pointcloud
    agent.env_kwargs = dict(domain=MULTISTEP_TASK[0], task=MULTISTEP_TASK[1], **mode, **agent.env_kwargs)
    agent.overrides = merge_overrides(agent.overrides, overrides)
    return agent


def _multistep_agents() -> list[AgentConfig]:
    """DrQ RGB-D CNN and one-hot PointNet with 1 and 3 frames, the temporal encoders with 3, on
    cartpole-balance."""
    agents = [
        _multistep_agent(
            f"DrQ RGB-D CNN {frames_label(k)}",
            "rgbd",
            k,
            MULTISTEP_CNN_OVERRIDES,
            action_repeat=MULTISTEP_ENV_KWARGS["action_repeat"],
        )
        for k in (1, 3)
    ]
    for name, encoder in TEMPORAL_ENCODERS.items():
        overrides = merge_overrides(
            MULTISTEP_CPU_OVERRIDES, temporal_encoder_overrides(encoder, DMC_FEATURES_DIM)
        )
        for k in (1, 3) if encoder == "pointnet" else (3,):
            label = f"DrQ {name} {frames_label(k)}"
            agents.append(_multistep_agent(label, "pointcloud", k, overrides, **MULTISTEP_ENV_KWARGS))
    return agents


def _temporal_dmc_agents(domain: str, task: str) -> list[AgentConfig]:
    """DrQ RGB CNN and one-hot PointNet with 1 and 2 frames, late-fusion and motion PointNet with 2."""
    agents = []
    for k in (1, 2):
        frames = frames_label(k)
        agents.append(dmc_agent(f"DrQ CNN RGB {frames}", domain, task, "rgb", augment=True, frame_stack=k))
        agents.append(
            dmc_agent(f"DrQ PointNet one-hot {frames}", domain, task, "pointcloud", True, frame_stack=k)
        )
    for name, encoder in list(TEMPORAL_ENCODERS.items())[1:]:
        agent = dmc_agent(f"DrQ {name} 2 frames", domain, task, "pointcloud", augment=True, frame_stack=2)
        agent.overrides = merge_overrides(
            agent.overrides, temporal_encoder_overrides(encoder, DMC_FEATURES_DIM)
        )
        agents.append(agent)
    return agents


# --------------------------------------------------------------------------------------- PlaNet-100k
#: The field's small DMC budget (PlaNet-100k): 100k simulator steps per task, i.e. ``100k / action repeat``
#: agent steps, evaluated over 10 deterministic episodes every 10% of the budget.
PLANET100K_SIM_STEPS = 100_000
PLANET100K_EVAL_EVERY = 0.1
PLANET100K_EVAL_EPISODES = 10
#: The three agents of the PlaNet-100k experiment (3 frames each): the paper's one-hot stacking, the best
#: temporal encoder of the MovingReacher3D grid (late fusion) and DrQ's own RGB CNN
PLANET100K_AGENTS = {
    "DrQ PointNet one-hot": ("pointcloud", "pointnet"),
    "DrQ PointNet late fusion": ("pointcloud", "pointnet_late"),
    "DrQ CNN RGB": ("rgb", None),
}
#: Beyond the three: on cheetah-run, the task of the paper's open problem, the spatio-temporal point-patch
#: transformer (issue 25), at the temporal experiments' CPU sizes (:data:`TEMPORAL_ENCODER_KWARGS`), and the
#: CNN in bf16 (2.2x faster on a CPU with bf16 units; its learning against the fp32 CNN's is what it tests);
#: on reacher-easy, one-hot PointNet with the arena walls cropped (``ARENA_CROPS``: under the paper's ground
#: split the walls are 60% of the agent points, the arm 13%); on cartpole-swingup, late fusion in bf16 (its
#: learning against the fp32 seeds decides whether ``"auto"`` may run it in bf16, as it runs PointNet) and
#: one-hot PointNet at batch 128 (the CPU sizes' batch 32 measured against learning: DrQ on the state learns
#: the task at batch 32, the point agents do not); on ball_in_cup-catch, one-hot PointNet without
#: augmentation (the paper's "SAC"), since there the trained critic's features lose the cup's and the ball's
#: x while a supervised PointNet reads them under the same shift (``benchmarks/dmc_state_probe.py``)
PLANET100K_EXTRA_AGENTS: dict[tuple[str, str], dict[str, tuple[str, str | None]]] = {
    ("cartpole", "swingup"): {
        "DrQ PointNet late fusion bf16": ("pointcloud", "pointnet_late"),
        "DrQ PointNet one-hot batch 128": ("pointcloud", "pointnet"),
    },
    ("cheetah", "run"): {
        "DrQ PointPatch ST": ("pointcloud", "pointpatch_st"),
        "DrQ CNN RGB bf16": ("rgb", None),
    },
    ("reacher", "easy"): {"DrQ PointNet one-hot walls cropped": ("pointcloud", "pointnet")},
    ("ball_in_cup", "catch"): {"SAC PointNet one-hot": ("pointcloud", "pointnet")},
}
#: On every task, a reference beside the agents: DrQ on dm_control's *state vector* (3 stacked, no
#: augmentation, the same heads / batch / buffer / RL settings, an MLP instead of an encoder). Where it learns
#: and the point agents do not, the RL settings are not what fails, the observation or its encoder is.
PLANET100K_REFERENCE_AGENTS: dict[str, tuple[str, str | None]] = {"DrQ state": ("state", None)}
#: Overrides of an extra agent beyond its encoder's sizes
PLANET100K_EXTRA_OVERRIDES: dict[str, dict[str, Any]] = {
    "DrQ CNN RGB bf16": {"policy_kwargs": {"mixed_precision": "bf16"}},
    "DrQ PointNet late fusion bf16": {"policy_kwargs": {"mixed_precision": "bf16"}},
    "DrQ PointNet one-hot batch 128": {"batch_size": 128},
    "SAC PointNet one-hot": augmentation_override(False),
}
#: Env kwargs of an extra agent beyond the task's
PLANET100K_EXTRA_ENV_KWARGS: dict[str, dict[str, Any]] = {
    "DrQ PointNet one-hot walls cropped": {"crop": [list(c) for c in ARENA_CROPS["reacher"]]},
}
#: CPU sizes shared by the three agents (the multi-step experiment's: batch 32, K = M = 1, 256 x 256 heads,
#: PointNet [32, 64, 128]; the CNN keeps DrQ's encoder); the buffer holds the whole 100k-step run
PLANET100K_CPU_OVERRIDES: dict[str, Any] = {
    k: v for k, v in MULTISTEP_CPU_OVERRIDES.items() if k != "buffer_size"
}
PLANET100K_CNN_OVERRIDES: dict[str, Any] = {
    k: v for k, v in MULTISTEP_CNN_OVERRIDES.items() if k != "buffer_size"
}
#: The state reference's: DrQ's ``MlpPolicy`` with the shared heads (a string, so that it replaces the zoo
#: entry's CNN ``policy_kwargs`` instead of merging into them), no augmentation
PLANET100K_STATE_OVERRIDES: dict[str, Any] = {
    **{k: v for k, v in PLANET100K_CNN_OVERRIDES.items() if k != "policy_kwargs"},
    **state_reference_overrides(PLANET100K_CNN_OVERRIDES["policy_kwargs"]["net_arch"]),
}


#: The paper code's DMC preset (``dmc-paper-code`` in drq_pc.yml: gamma 0.95, the x / height shift of
#: +-0.04 m, PointNet without its first LayerNorm) beside the text's values, on one task, same CPU sizes
PLANET100K_PRESET_TASK = ("cartpole", "swingup")
PLANET100K_PRESET_AGENT = "DrQ PointNet one-hot paper code"


def planet100k_budget(domain: str, task: str) -> int:
    """Agent steps of a PlaNet-100k run: ``100k / action repeat`` (cartpole-swingup 12.5k, ...)."""
    return PLANET100K_SIM_STEPS // PLANET_ACTION_REPEAT[(domain, task)]


def task_label(domain: str, task: str) -> str:
    """``"cheetah-run"``: the task prefix of the labels of multi-task experiments."""
    return f"{domain}-{task}"


def split_task_label(label: str) -> tuple[str, str]:
    """``("cheetah-run", "DrQ CNN RGB 3 frames")`` of a multi-task experiment's agent label
    ``"cheetah-run DrQ CNN RGB 3 frames"`` (the inverse of the ``task_label`` prefix)."""
    task, _, agent = label.partition(" ")
    return task, agent


def _planet100k_agents() -> list[AgentConfig]:
    """Every PlaNet task x the three agents, labelled ``"<domain>-<task> <agent> 3 frames"``."""
    agents = []
    for domain, task in PLANET_ACTION_REPEAT:
        budget = planet100k_budget(domain, task)
        task_agents = {
            **PLANET100K_AGENTS,
            **PLANET100K_EXTRA_AGENTS.get((domain, task), {}),
            **PLANET100K_REFERENCE_AGENTS,
        }
        for name, (obs_mode, encoder) in task_agents.items():
            label = f"{task_label(domain, task)} {name} {frames_label(DMC_FRAME_STACK)}"
            agent = dmc_agent(
                label,
                domain,
                task,
                obs_mode,
                augment=True,
                frame_stack=DMC_FRAME_STACK,
                **PLANET100K_EXTRA_ENV_KWARGS.get(name, {}),
            )
            if obs_mode == "state":
                agent.hyperparams_key = "default"  # drq.yml's DMC settings (no entry for state ids) ...
                agent.env_kwargs["obs_mode"] = obs_mode  # ... whose env_kwargs say rgb
                sizes = PLANET100K_STATE_OVERRIDES
            elif encoder is None:  # the CNN keeps the zoo file's encoder, takes the shared heads, batch, K, M
                sizes = PLANET100K_CNN_OVERRIDES
            else:
                sizes = merge_overrides(
                    PLANET100K_CPU_OVERRIDES, temporal_encoder_overrides(encoder, DMC_FEATURES_DIM)
                )
            sizes = merge_overrides(sizes, PLANET100K_EXTRA_OVERRIDES.get(name, {}))
            agent.overrides = merge_overrides(agent.overrides, {**sizes, "buffer_size": budget})
            agent.timesteps = budget
            agents.append(agent)
            if (domain, task) == PLANET100K_PRESET_TASK and name == "DrQ PointNet one-hot":
                preset = copy.deepcopy(agent)
                preset.label = (
                    f"{task_label(domain, task)} {PLANET100K_PRESET_AGENT} {frames_label(DMC_FRAME_STACK)}"
                )
                preset.hyperparams_key = "dmc-paper-code"
                agents.append(preset)
    return agents


# ------------------------------------------------------------------------------------------ ManiSkill
#: The paper's ManiSkill tasks that ManiSkill3 has (PushChair and MoveBucket exist in ManiSkill2 only).
MANISKILL_TASKS = ("OpenCabinetDrawer", "OpenCabinetDoor")
#: Not in our copy of the paper (its figure axes are missing): the budget of ``maniskill_drq_pc.yml``.
MANISKILL_TIMESTEPS = 500_000


def maniskill_agent(label: str, task: str, augment: bool) -> AgentConfig:
    """A ManiSkill3 point-cloud agent (``Dict(points, state)``), PointNet [128, 128, 256] -> 128."""
    return AgentConfig(
        label=label,
        algo="drq",
        env_id=f"sb3_pointcloud/ManiSkill-{task}-pointcloud-v0",
        hyperparams_file="maniskill_drq_pc.yml",
        overrides=augmentation_override(augment),
    )


def _experiments() -> dict[str, ExperimentConfig]:
    reacher = dict(
        normalize=None,
        ylabel="episode return = -distance to target",
        eval_episodes=200,
        smoothing=50,
        info_keywords=("distance", "is_success"),
    )
    reference = dict(reference_env=reacher3d_env_id("state"))
    exps = [
        ExperimentConfig(
            name="reacher3d",
            description="Motivating example (Sec. 3.1, Fig. 1b): SAC / DrQ on point clouds vs RGB-D vs RGB.",
            agents=[SAC_POINTNET, DRQ_POINTNET, SAC_RGBD, DRQ_RGBD, SAC_RGB, DRQ_RGB],
            timesteps=REACHER3D_TIMESTEPS,
            extra=reference,
            **reacher,  # type: ignore[arg-type]
        ),
        ExperimentConfig(
            name="robustness",
            description="|ΔQ/Q| under input shifts (Sec. 4.2, Fig. deltaQ): SAC PointNet, SparseConv, CNN.",
            agents=[SAC_POINTNET, SAC_SPARSECONV, SAC_RGBD],
            timesteps=REACHER3D_TIMESTEPS,
            kind="robustness",
            extra=ROBUSTNESS_SHIFTS,
            **reacher,  # type: ignore[arg-type]
        ),
        ExperimentConfig(
            name="robustness-drq",
            description="|ΔQ/Q| under input shifts of the DrQ-trained critics (SAC SparseConv barely learns "
            "Reacher3D in the CPU budget): DrQ PointNet, SparseConv, CNN.",
            agents=[DRQ_POINTNET, DRQ_SPARSECONV, DRQ_RGBD],
            timesteps=REACHER3D_TIMESTEPS,
            kind="robustness",
            extra=ROBUSTNESS_SHIFTS,
            **reacher,  # type: ignore[arg-type]
        ),
        ExperimentConfig(
            name="augmentation",
            description="PointNet and SparseConvNet without 3D augmentation, with the random shift and "
            "with the z-rotation, each alone as in the paper (Sec. 4.2, Fig. 6); SparseConvNet also as the "
            "paper's code built it (strided convolutions).",
            agents=[
                SAC_POINTNET,
                DRQ_POINTNET,
                DRQ_POINTNET_ROTATE,
                SAC_SPARSECONV,
                DRQ_SPARSECONV,
                DRQ_SPARSECONV_ROTATE,
                SAC_SPARSECONV_PAPER_CODE,
                DRQ_SPARSECONV_PAPER_CODE,
            ],
            timesteps=REACHER3D_TIMESTEPS,
            extra=reference,
            **reacher,  # type: ignore[arg-type]
        ),
        ExperimentConfig(
            name="mixed-precision",
            description="Learning parity of bf16 mixed precision: DrQ PointNet with its encoder in bf16 vs "
            "fp32 (not in the paper).",
            agents=[DRQ_POINTNET_FP32, DRQ_POINTNET_BF16],
            timesteps=REACHER3D_TIMESTEPS,
            extra=reference,
            **reacher,  # type: ignore[arg-type]
        ),
        ExperimentConfig(
            name="more-augmentations",
            description="PointNet with random jitter, colour jitter or point dropout alone vs the random "
            "shift and none (Sec. 4.3, Fig. moreaugs).",
            agents=[SAC_POINTNET, DRQ_POINTNET, *MORE_AUGMENTATION_AGENTS],
            timesteps=REACHER3D_TIMESTEPS,
            extra=reference,
            **reacher,  # type: ignore[arg-type]
        ),
        ExperimentConfig(
            name="temporal",
            description="The paper's open problem (multi-frame stacking): 1 to 3 frames of a moving target"
            " (MovingReacher3D) for the RGB-D CNN, one-hot PointNet and three new temporal "
            "encoders (late fusion, motion features, spatio-temporal point patches); the new encoders "
            "also on the static Reacher3D; DrQ on the true state of both as the learner's reference.",
            agents=_temporal_agents(),
            timesteps=REACHER3D_TIMESTEPS,
            extra=dict(
                reference_env=MOVING_REACHER3D_ID.replace("-v0", "-state-v0"),
                reference_returns="sb3_pointcloud.envs.moving_reacher3d:reference_returns",
            ),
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
        ExperimentConfig(
            name="maxpool",
            description="Points winning >= 1 max-pool dimension of a trained PointNet (Fig. 5 right).",
            agents=[SAC_POINTNET],
            timesteps=REACHER3D_TIMESTEPS,
            seeds=1,
            kind="maxpool",
            # the env camera's viewpoint (elevation 17°, azimuth -76°) and one from above
            extra=dict(n_frames=4, views=[(17.0, -76.0), (70.0, -30.0)]),
            **reacher,  # type: ignore[arg-type]
        ),
        ExperimentConfig(
            name="point-stats",
            description="Mean ± std of agent / ground points per 84x84 frame before sampling, six DMC tasks.",
            kind="point-stats",
            seeds=1,
            extra=dict(tasks=list(PLANET_ACTION_REPEAT), frames=250, episodes=2),
        ),
        ExperimentConfig(
            name="downsampling",
            description=f"{DOWNSAMPLING_POINTS} points per frame, varying the agent share (Fig. downsample), "
            f"{'-'.join(DOWNSAMPLING_TASK)}.",
            agents=_downsampling_agents(),
            timesteps=_dmc_budget(*DOWNSAMPLING_TASK),
            paper_timesteps=_dmc_budget(*DOWNSAMPLING_TASK),
            normalize=(0.0, 1000.0),
            ylabel="normalised return (return / 1000)",
            gpu_sized=True,
        ),
        ExperimentConfig(
            name="frame-stack",
            description="1 vs 2 stacked frames, PointNet vs RGB CNN, cheetah-run, walker-walk (Fig. 9).",
            agents=_frame_stack_agents(),
            timesteps=PLANET_SIM_STEPS // 4,
            paper_timesteps=PLANET_SIM_STEPS // 4,
            normalize=(0.0, 1000.0),
            ylabel="normalised return (return / 1000)",
            gpu_sized=True,
        ),
    ]
    for (domain, task), repeat in PLANET_ACTION_REPEAT.items():
        steps = PLANET_SIM_STEPS // repeat
        exps.append(
            ExperimentConfig(
                name=f"dmc-{domain}-{task}",
                description=f"PlaNet benchmark {domain}-{task} (Fig. 3 top): SAC / DrQ PointNet vs RGB CNN.",
                agents=[
                    dmc_agent("SAC PointNet", domain, task, "pointcloud", augment=False),
                    dmc_agent("DrQ PointNet", domain, task, "pointcloud", augment=True),
                    dmc_agent("SAC CNN RGB", domain, task, "rgb", augment=False),
                    dmc_agent("DrQ CNN RGB", domain, task, "rgb", augment=True),
                ],
                timesteps=steps,
                paper_timesteps=steps,
                normalize=(0.0, 1000.0),
                ylabel="normalised return (return / 1000)",
                gpu_sized=True,
                eval_episodes=10,
            )
        )
    exps.append(
        ExperimentConfig(
            name="temporal-cartpole-balance",
            description="A multi-step velocity task on the CPU: cartpole-balance from point clouds alone, "
            "1 vs 3 frames for the RGB-D CNN and one-hot PointNet, 3 for the temporal encoders (CPU-sized "
            "networks).",
            agents=_multistep_agents(),
            timesteps=MULTISTEP_TIMESTEPS,
            normalize=(0.0, 1000.0),
            ylabel="normalised return (return / 1000)",
            eval_episodes=5,
        )
    )
    for domain, task in TEMPORAL_DMC_TASKS:
        exps.append(
            ExperimentConfig(
                name=f"temporal-{domain}-{task}",
                description=f"{domain}-{task} at the paper's budget: 1 vs 2 frames for the DrQ RGB CNN and "
                "one-hot PointNet (the paper's multi-frame comparison), the temporal encoders with 2.",
                agents=_temporal_dmc_agents(domain, task),
                timesteps=_dmc_budget(domain, task),
                paper_timesteps=_dmc_budget(domain, task),
                normalize=(0.0, 1000.0),
                ylabel="normalised return (return / 1000)",
                gpu_sized=True,
                eval_episodes=10,
            )
        )
    exps.append(
        ExperimentConfig(
            name="planet-100k",
            description="PlaNet-100k on the CPU: the six PlaNet tasks at 100k simulator steps, DrQ PointNet "
            "(one-hot, late fusion) vs DrQ's RGB CNN, 3 frames, CPU-sized networks; evaluated every 10% "
            "(select tasks with --tasks).",
            agents=_planet100k_agents(),  # each with its task's budget
            normalize=(0.0, 1000.0),
            ylabel="normalised return (return / 1000)",
            eval_episodes=PLANET100K_EVAL_EPISODES,
            eval_every=PLANET100K_EVAL_EVERY,
            extra=dict(tasks=[task_label(d, t) for d, t in PLANET_ACTION_REPEAT]),
        )
    )
    for task in MANISKILL_TASKS:
        exps.append(
            ExperimentConfig(
                name=f"maniskill-{task}",
                description=f"ManiSkill3 {task} (Fig. 3 mid): SAC / DrQ PointNet (the adapter has no RGB-D).",
                agents=[
                    maniskill_agent("SAC PointNet", task, augment=False),
                    maniskill_agent("DrQ PointNet", task, augment=True),
                ],
                timesteps=MANISKILL_TIMESTEPS,
                gpu_sized=True,
                ylabel="success rate / return",
            )
        )
    return {e.name: e for e in exps}


EXPERIMENTS: dict[str, ExperimentConfig] = _experiments()


def apply_overrides(
    exp: ExperimentConfig, hyperparams: dict[str, Any] | None = None, env_kwargs: dict[str, Any] | None = None
) -> ExperimentConfig:
    """Apply the same hyperparameter overrides and env kwargs to every agent of ``exp`` (in place)."""
    for agent in exp.agents:
        agent.overrides = merge_overrides(agent.overrides, hyperparams or {})
        agent.env_kwargs = {**agent.env_kwargs, **(env_kwargs or {})}
    return exp


def parse_assignments(items: list[str]) -> dict[str, Any]:
    """``["batch_size=64", "policy_kwargs={net_arch: [64]}"]`` -> dict, values parsed as YAML."""
    import yaml

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"Expected KEY=VALUE, got {item!r}")
        out[key.strip()] = yaml.safe_load(value)
    return out


def get_experiment(name: str) -> ExperimentConfig:
    """A deep copy of a registered experiment (so CLI changes do not leak)."""
    try:
        return copy.deepcopy(EXPERIMENTS[name])
    except KeyError:
        raise ValueError(f"Unknown experiment {name!r}, choose from {sorted(EXPERIMENTS)}") from None
