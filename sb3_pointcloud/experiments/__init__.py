"""Experiments of "On the Efficacy of 3D Point Cloud Reinforcement Learning" (https://arxiv.org/abs/2306.06799).

``python -m sb3_pointcloud.experiments <name> [--seeds 3] [--timesteps N] [--jobs 2] [--out runs/<name>]``;
``python -m sb3_pointcloud.experiments list`` prints the experiments with their one-line commands.
"""

from sb3_pointcloud.experiments.configs import EXPERIMENTS, get_experiment
from sb3_pointcloud.experiments.runner import run_experiment, summarize
from sb3_pointcloud.experiments.schema import AgentConfig, ExperimentConfig

__all__ = ["EXPERIMENTS", "AgentConfig", "ExperimentConfig", "get_experiment", "run_experiment", "summarize"]
