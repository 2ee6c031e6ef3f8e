"""The Reacher3D experiments (Sec. 3.1, 4.2, 4.3 of https://arxiv.org/abs/2306.06799): point clouds against
RGB-D and RGB, critic robustness, the 3D augmentations, bf16 parity and the max-pool analysis."""

from __future__ import annotations

from typing import Any

from sb3_pointcloud.envs.ids import (
    reacher3d_env_id,
)
from sb3_pointcloud.experiments.catalogue.common import (
    REACHER3D_CPU_ENV_KWARGS,
    REACHER3D_CPU_OVERRIDES,
    REACHER3D_SPARSECONV,
    REACHER3D_SPARSECONV_KWARGS,
    REACHER3D_TIMESTEPS,
)
from sb3_pointcloud.experiments.hyperparams import merge_overrides
from sb3_pointcloud.experiments.schema import AgentConfig, ExperimentConfig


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


#: What every Reacher3D-family experiment reports: returns are minus the final distance
REACHER_REPORTING: dict[str, Any] = dict(
    normalize=None,
    ylabel="episode return = -distance to target",
    eval_episodes=200,
    smoothing=50,
    info_keywords=("distance", "is_success"),
)
#: The reference policies (random, doing nothing) run on the state env: the same scenes, no render
REACHER3D_REFERENCE: dict[str, Any] = dict(reference_env=reacher3d_env_id("state"))


def experiments() -> list[ExperimentConfig]:
    """Sec. 3.1 and 4.2-4.3: Reacher3D, robustness, augmentation, mixed precision, more augmentations."""
    reacher, reference = REACHER_REPORTING, REACHER3D_REFERENCE
    return [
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
    ]


def maxpool_experiment() -> ExperimentConfig:
    """Fig. 5 right: the points that win the max-pool of a trained PointNet."""
    reacher = REACHER_REPORTING
    return ExperimentConfig(
        name="maxpool",
        description="Points winning >= 1 max-pool dimension of a trained PointNet (Fig. 5 right).",
        agents=[SAC_POINTNET],
        timesteps=REACHER3D_TIMESTEPS,
        seeds=1,
        kind="maxpool",
        # the env camera's viewpoint (elevation 17°, azimuth -76°) and one from above
        extra=dict(n_frames=4, views=[(17.0, -76.0), (70.0, -30.0)]),
        **reacher,  # type: ignore[arg-type]
    )
