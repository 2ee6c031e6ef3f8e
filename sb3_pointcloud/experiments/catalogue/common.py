"""Shared settings of the experiment catalogue: the paper's URL, the CPU sizes of the Reacher3D family, the
PlaNet tasks and budgets (https://arxiv.org/abs/2306.06799)."""

from __future__ import annotations

from typing import Any

from sb3_pointcloud.envs.ids import (
    PLANET_TASKS,
)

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


# The paper's hyperparameters (Appendix A) live in the zoo files only (zoo_hyperparams/): every agent of the
# catalogue names its file, and the overrides are this CPU's sizes.
#: SparseConvNet on Reacher3D: 128 points on two spheres of radius 1-2.5 m are ~0.5 m apart, so voxels of
#: 0.75 m give each voxel neighbours (at the DMC default of 0.05 m every point would be alone).
REACHER3D_SPARSECONV_KWARGS: dict[str, Any] = dict(features_dim=128, voxel_size=0.75)
REACHER3D_SPARSECONV: dict[str, Any] = dict(
    features_extractor_class="sparseconv", features_extractor_kwargs=REACHER3D_SPARSECONV_KWARGS
)
