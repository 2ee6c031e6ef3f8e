"""Steps per second of an experiment's agents, to size its budget: env-only steps and training steps.

``python benchmarks/experiment_speed.py reacher3d --steps 30 [--hp batch_size=64]``

Each agent runs ``learning_starts = --warmup`` env steps (acting + rendering only), then ``--steps`` steps
with one gradient update each (or as many as fit in ``--seconds`` of wall time), in this process with
``--threads`` torch threads (default 1: what each of the runner's ``--jobs`` processes gets on a 2-core
machine) on ``--device``. Prints both rates and the estimated minutes for ``--budget`` steps.
``benchmarks/gpu_check.sh`` runs ``dmc-cheetah-run --agents "DrQ PointNet" --device cuda --seconds 300``.

Paper: https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

import argparse
import time

import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_pointcloud.experiments.configs import apply_overrides, get_experiment, parse_assignments
from sb3_pointcloud.experiments.hyperparams import agent_hyperparams
from sb3_pointcloud.experiments.runner import get_algo
from sb3_pointcloud.registry import make_env


class _Clock(BaseCallback):
    """Notes the time at step ``mark`` (the end of the warm-up) and stops training ``seconds`` after it."""

    def __init__(self, mark: int, seconds: float | None = None):
        super().__init__()
        self.mark, self.t_mark, self.seconds = mark, 0.0, seconds

    def _on_step(self) -> bool:
        if self.num_timesteps == self.mark:
            self.t_mark = time.perf_counter()
        if self.seconds is None or self.num_timesteps <= self.mark:
            return True
        return time.perf_counter() - self.t_mark < self.seconds


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("experiment")
    parser.add_argument("--agents", default=None, help="comma-separated labels (default: all)")
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--budget", type=int, default=3000, help="steps of a full run, for the estimate")
    parser.add_argument("--hp", nargs="*", default=[])
    parser.add_argument("--env-kwargs", nargs="*", default=[])
    parser.add_argument("--device", default="cpu", help="torch device of the model (e.g. cuda)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument(
        "--seconds", type=float, default=None, help="train for this wall time after the warm-up instead"
    )
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    exp = apply_overrides(
        get_experiment(args.experiment), parse_assignments(args.hp), parse_assignments(args.env_kwargs)
    )
    labels = args.agents.split(",") if args.agents else [a.label for a in exp.agents]
    total_min = 0.0
    for agent in exp.agents:
        if agent.label not in labels:
            continue
        hp, settings, _ = agent_hyperparams(agent)
        learning_starts = hp.get("learning_starts", 100)
        hp["learning_starts"] = args.warmup
        env = make_env(agent.env_id, settings["env_kwargs"], settings["env_wrapper"])
        model = get_algo(agent.algo)(hp.pop("policy"), env, seed=0, device=args.device, **hp)
        clock = _Clock(args.warmup, args.seconds)
        start = time.perf_counter()
        steps = args.steps if args.seconds is None else 10**9
        model.learn(args.warmup + steps, callback=clock)
        end = time.perf_counter()
        env_rate = args.warmup / (clock.t_mark - start)
        train_rate = (model.num_timesteps - args.warmup) / (end - clock.t_mark)
        minutes = (learning_starts / env_rate + max(0, args.budget - learning_starts) / train_rate) / 60
        total_min += minutes
        print(
            f"{agent.label:<16} env-only {env_rate:7.1f} steps/s | training {train_rate:6.2f} steps/s "
            f"| ~{minutes:5.1f} min for {args.budget} steps",
            flush=True,
        )
        env.close()
    print(f"total ~{total_min:.1f} single-thread minutes per seed for {args.budget} steps")


if __name__ == "__main__":
    main()
