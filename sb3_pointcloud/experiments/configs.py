"""The experiments of "On the Efficacy of 3D Point Cloud Reinforcement Learning"
(https://arxiv.org/abs/2306.06799) as agent x seed grids.

An :class:`AgentConfig` is an algorithm + env id + env kwargs + an entry of a zoo hyperparameter file
(``zoo_hyperparams/<file>``, RL Zoo format) + overrides. An :class:`ExperimentConfig` is a list of agents,
a default budget, and what to report. ``EXPERIMENTS`` holds them by name; ``python -m
sb3_pointcloud.experiments list`` prints them.

The catalogue itself is one module per experiment family, by paper section, in
:mod:`sb3_pointcloud.experiments.catalogue`: ``reacher3d`` (Sec. 3.1, 4.2, 4.3), ``temporal`` (the open
problem), ``dmc`` (Sec. 3.2, Fig. 3, 8, 9), ``planet100k`` and ``maniskill``; this module assembles them and
re-exports the names other modules use.

Budgets: ``timesteps`` is what fits this project's 2-core CPU machine (or a shortened run, labelled as
such); ``paper_timesteps`` is the paper's budget, given for GPU machines in ``command``.
"""

from __future__ import annotations

import copy
from typing import Any

from sb3_pointcloud.experiments.catalogue import dmc, maniskill, planet100k, reacher3d, temporal
from sb3_pointcloud.experiments.catalogue.common import (
    PAPER_URL,
    PLANET_ACTION_REPEAT,
    PLANET_SIM_STEPS,
    REACHER3D_CPU_ENV_KWARGS,
    REACHER3D_CPU_OVERRIDES,
    REACHER3D_TIMESTEPS,
)
from sb3_pointcloud.experiments.catalogue.planet100k import (
    PLANET100K_AGENTS,
    PLANET100K_CPU_OVERRIDES,
    PLANET100K_EXTRA_AGENTS,
    PLANET100K_PRESET_AGENT,
    PLANET100K_REFERENCE_AGENTS,
    planet100k_budget,
    split_task_label,
    task_label,
)
from sb3_pointcloud.experiments.catalogue.reacher3d import DRQ_POINTNET, DRQ_SPARSECONV, reacher3d_agent
from sb3_pointcloud.experiments.catalogue.temporal import (
    DMC_FEATURES_DIM,
    TEMPORAL_ENCODER_KWARGS,
    frames_label,
    temporal_encoder_overrides,
)
from sb3_pointcloud.experiments.hyperparams import merge_overrides
from sb3_pointcloud.experiments.schema import AgentConfig, ExperimentConfig

__all__ = [
    "DMC_FEATURES_DIM",
    "DRQ_POINTNET",
    "DRQ_SPARSECONV",
    "EXPERIMENTS",
    "PAPER_URL",
    "PLANET100K_AGENTS",
    "PLANET100K_CPU_OVERRIDES",
    "PLANET100K_EXTRA_AGENTS",
    "PLANET100K_PRESET_AGENT",
    "PLANET100K_REFERENCE_AGENTS",
    "PLANET_ACTION_REPEAT",
    "PLANET_SIM_STEPS",
    "REACHER3D_CPU_ENV_KWARGS",
    "REACHER3D_CPU_OVERRIDES",
    "REACHER3D_TIMESTEPS",
    "TEMPORAL_ENCODER_KWARGS",
    "AgentConfig",
    "ExperimentConfig",
    "apply_overrides",
    "frames_label",
    "get_experiment",
    "parse_assignments",
    "planet100k_budget",
    "reacher3d_agent",
    "split_task_label",
    "task_label",
    "temporal_encoder_overrides",
]


def _experiments() -> dict[str, ExperimentConfig]:
    """Every experiment by name, in the order of ``list``: the Reacher3D family, the temporal ones, the
    max-pool analysis, DMC, PlaNet-100k, ManiSkill."""
    exps = [
        *reacher3d.experiments(),
        *temporal.experiments(),
        reacher3d.maxpool_experiment(),
        *dmc.experiments(),
        *planet100k.experiments(),
        *maniskill.experiments(),
    ]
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
