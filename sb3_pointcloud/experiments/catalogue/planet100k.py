"""PlaNet-100k on two CPU cores: the six PlaNet tasks at 100k simulator steps, the point agents, the CNN and
DrQ on the state (https://arxiv.org/abs/2306.06799, Fig. 3 at the field's small budget)."""

from __future__ import annotations

import copy
from typing import Any

from sb3_pointcloud.envs.ids import (
    ARENA_CROPS,
    DMC_FRAME_STACK,
)
from sb3_pointcloud.experiments.catalogue.common import PLANET_ACTION_REPEAT
from sb3_pointcloud.experiments.catalogue.dmc import (
    MULTISTEP_CNN_OVERRIDES,
    MULTISTEP_CPU_OVERRIDES,
    dmc_agent,
)
from sb3_pointcloud.experiments.catalogue.reacher3d import augmentation_override
from sb3_pointcloud.experiments.catalogue.temporal import (
    DMC_FEATURES_DIM,
    frames_label,
    state_reference_overrides,
    temporal_encoder_overrides,
)
from sb3_pointcloud.experiments.hyperparams import merge_overrides
from sb3_pointcloud.experiments.schema import AgentConfig, ExperimentConfig

#: The field's small DMC budget (PlaNet-100k): 100k simulator steps per task, i.e. ``100k / action repeat``
#: agent steps, evaluated over 10 deterministic episodes every 10% of the budget.
PLANET100K_SIM_STEPS = 100_000
PLANET100K_EVAL_EVERY = 0.1
PLANET100K_EVAL_EPISODES = 10
#: The four agents of the PlaNet-100k experiment (3 frames each): the paper's one-hot stacking, the best
#: temporal encoder of the MovingReacher3D grid (late fusion) and DrQ's own RGB CNN, with PyTorch's init
#: (the first runs) and with DrQ's orthogonal init (issue 44: at init its features vary 40x more across
#: states, so the CNN with PyTorch's init is weaker than DrQ's)
PLANET100K_AGENTS = {
    "DrQ PointNet one-hot": ("pointcloud", "pointnet"),
    "DrQ PointNet late fusion": ("pointcloud", "pointnet_late"),
    "DrQ CNN RGB": ("rgb", None),
    "DrQ CNN RGB DrQ init": ("rgb", None),
}
#: Beyond the four: on cheetah-run, the task of the paper's open problem, the spatio-temporal point-patch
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
#: Overrides of an agent beyond its encoder's sizes
PLANET100K_EXTRA_OVERRIDES: dict[str, dict[str, Any]] = {
    "DrQ CNN RGB bf16": {"policy_kwargs": {"mixed_precision": "bf16"}},
    "DrQ CNN RGB DrQ init": {"policy_kwargs": {"weight_init": "orthogonal"}},
    "DrQ PointNet late fusion bf16": {"policy_kwargs": {"mixed_precision": "bf16"}},
    "DrQ PointNet one-hot batch 128": {"batch_size": 128},
    "SAC PointNet one-hot": augmentation_override(False),
}
#: Env kwargs of an extra agent beyond the task's
PLANET100K_EXTRA_ENV_KWARGS: dict[str, dict[str, Any]] = {
    "DrQ PointNet one-hot walls cropped": {"crop": [list(c) for c in ARENA_CROPS["reacher"]]},
}
#: CPU sizes shared by the agents (the multi-step experiment's: batch 32, K = M = 1, 256 x 256 heads,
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
    """Every PlaNet task x the four agents, the extra ones and the reference, labelled
    ``"<domain>-<task> <agent> 3 frames"``."""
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


def experiments() -> list[ExperimentConfig]:
    """PlaNet-100k on the CPU: the six tasks at 100k simulator steps."""
    return [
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
    ]
