"""The DMC experiments at the paper's budgets (https://arxiv.org/abs/2306.06799, Sec. 3.2, Fig. 3, 8, 9) and
the multi-step velocity tasks on dm_control."""

from __future__ import annotations

from typing import Any

from sb3_pointcloud.envs.ids import (
    DMC_FRAME_STACK,
    dmc_env_id,
)
from sb3_pointcloud.experiments.catalogue.common import PLANET_ACTION_REPEAT, PLANET_SIM_STEPS
from sb3_pointcloud.experiments.catalogue.reacher3d import augmentation_override, zoo_file
from sb3_pointcloud.experiments.catalogue.temporal import (
    DMC_FEATURES_DIM,
    TEMPORAL_ENCODERS,
    frames_label,
    temporal_encoder_overrides,
)
from sb3_pointcloud.experiments.hyperparams import merge_overrides
from sb3_pointcloud.experiments.schema import AgentConfig, ExperimentConfig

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


def experiments() -> list[ExperimentConfig]:
    """Sec. 3.2 and Fig. 3, 8, 9: point counts, downsampling, frame stacking, the DMC grid at the paper's
    budget, and the multi-step velocity tasks."""
    exps = [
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
    return exps
