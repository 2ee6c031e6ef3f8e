"""The ManiSkill3 experiments (https://arxiv.org/abs/2306.06799, Fig. 3 mid): GPU-sized, and their tasks
need PartNet-Mobility assets."""

from __future__ import annotations

from sb3_pointcloud.experiments.catalogue.reacher3d import augmentation_override
from sb3_pointcloud.experiments.schema import AgentConfig, ExperimentConfig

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


def experiments() -> list[ExperimentConfig]:
    """Fig. 3 mid: the ManiSkill3 tasks with PartNet-Mobility assets (GPU-sized)."""
    return [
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
        for task in MANISKILL_TASKS
    ]
