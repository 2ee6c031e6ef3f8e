"""What an experiment is: :class:`AgentConfig` (algorithm, env, zoo entry, overrides) and
:class:`ExperimentConfig` (agents x seeds, budget, what to report). The catalogue is
:mod:`sb3_pointcloud.experiments.configs`.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any


@dataclass
class AgentConfig:
    """One agent of an experiment.

    :param label: name in plots and tables (also the run folder name).
    :param algo: ``"drq"`` (:class:`sb3_pointcloud.drq.DrQ`; with ``augmentations: null`` it is the paper's
        "SAC": DrQ's code path without augmentation) or ``"sac"`` (stock SB3 SAC).
    :param env_id: Gymnasium id (or ``"module:callable"`` entry point).
    :param env_kwargs: keyword arguments of ``gym.make``; override the zoo entry's ``env_kwargs``.
    :param hyperparams_file: zoo hyperparameter file (in ``zoo_hyperparams/`` unless a path).
    :param hyperparams_key: entry of that file (default: ``env_id``; RL Zoo also falls back to ``default``).
    :param overrides: hyperparameters applied on top of the zoo entry (``policy_kwargs`` merged key-wise).
    :param fallback_hyperparams: used when the file or its entry does not exist (the paper's values).
    :param timesteps: this agent's budget when it differs from the experiment's (e.g. another action repeat).
    """

    label: str
    algo: str
    env_id: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    hyperparams_file: str | None = None
    hyperparams_key: str | None = None
    overrides: dict[str, Any] = field(default_factory=dict)
    fallback_hyperparams: dict[str, Any] = field(default_factory=dict)
    timesteps: int | None = None

    def to_dict(self) -> dict[str, Any]:
        return copy.deepcopy(self.__dict__)


@dataclass
class ExperimentConfig:
    """An experiment: agents x seeds, or an analysis (``kind``) of trained agents.

    :param name: CLI name.
    :param description: one line: what the paper shows and what is run.
    :param agents: trained agents.
    :param timesteps: default budget per run here (agent steps).
    :param seeds: default number of seeds.
    :param kind: ``"train"``, ``"robustness"``, ``"maxpool"``, ``"point-stats"``.
    :param normalize: ``(low, high)``: plot ``(return - low) / (high - low)``; ``None``: raw return.
    :param smoothing: moving-average window (episodes) of the learning curves.
    :param eval_episodes: deterministic evaluation episodes at the end of each run (0: none).
    :param eval_every: also evaluate every this fraction of the budget (``evaluations.npz`` in the run
        folder, as SB3's ``EvalCallback`` writes it; 0: only at the end).
    :param final_window: fraction of the last training episodes averaged as "final return".
    :param paper_timesteps: the paper's budget (agent steps), for the GPU command.
    :param gpu_sized: the paper's budget does not fit the CPU machine.
    :param ylabel: learning-curve y label.
    :param info_keywords: ``info`` entries the Monitor records at episode end (also averaged in evaluation).
    :param extra: kind-specific settings.
    """

    name: str
    description: str
    agents: list[AgentConfig] = field(default_factory=list)
    timesteps: int = 0
    seeds: int = 3
    kind: str = "train"
    normalize: tuple[float, float] | None = None
    smoothing: int = 10
    eval_episodes: int = 0
    eval_every: float = 0.0
    final_window: float = 0.1
    paper_timesteps: int | None = None
    gpu_sized: bool = False
    ylabel: str = "episode return"
    info_keywords: tuple[str, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def command(self) -> str:
        """One-line command at the paper's budget (or this default if the paper gives none)."""
        steps = self.paper_timesteps or self.timesteps
        budget = f" --timesteps {steps}" if steps else ""
        module = "python -m sb3_pointcloud.experiments"
        return f"{module} {self.name} --seeds {self.seeds}{budget} --out runs/{self.name}"
