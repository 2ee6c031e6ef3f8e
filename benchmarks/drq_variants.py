"""Which of DrQ's update details matter for the SparseConv agent on Reacher3D (docs/results.md, section 3).

Trains DrQ SparseConv with the experiment's shortened Reacher3D settings (batch 32, 256-unit heads, 0.75 m
voxels, 42x42 camera, 3000 steps, shift + rotation) in one of three variants, and prints the evaluated
distance to the target (random policy: 21.4 m):

- ``drq``: the package's DrQ (DrQ's and the paper's code: actor / temperature on features re-encoded after
  the critic step, DrQ's temperature loss ``alpha (-log pi - H)`` with Adam betas (0.5, 0.999));
- ``critic-features``: the same with ``actor_on_critic_features=True`` (the critic step's features);
- ``sb3-temperature``: DrQ with SB3's temperature loss ``-log alpha (log pi + H)`` and default Adam betas.

Usage: ``python benchmarks/drq_variants.py critic-features --seed 0`` (about 6 min on one core).
Paper: https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import torch as th

import sb3_pointcloud  # noqa: F401  (envs, aliases)
from sb3_pointcloud.drq import DrQ
from sb3_pointcloud.experiments.configs import DRQ_SPARSECONV
from sb3_pointcloud.experiments.hyperparams import agent_hyperparams, merge_overrides
from sb3_pointcloud.main import evaluate_distance


class SB3TemperatureDrQ(DrQ):
    """DrQ with SB3's temperature loss and Adam defaults (what ``DrQ`` used before issue 13)."""

    def _setup_model(self) -> None:
        super()._setup_model()
        if self.log_ent_coef is not None:
            self.ent_coef_optimizer = th.optim.Adam([self.log_ent_coef], lr=self.lr_schedule(1))

    def ent_coef_loss(self, log_prob: th.Tensor) -> th.Tensor:
        assert self.log_ent_coef is not None and isinstance(self.target_entropy, float)
        return -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("variant", choices=["drq", "critic-features", "sb3-temperature"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timesteps", type=int, default=3000)
    parser.add_argument("--augmentations", default="shift+rotate")
    args = parser.parse_args()
    th.set_num_threads(1)

    hyperparams, settings, _ = agent_hyperparams(DRQ_SPARSECONV)
    hyperparams = merge_overrides(hyperparams, {"augmentations": args.augmentations})
    hyperparams.pop("policy", None)
    cls = SB3TemperatureDrQ if args.variant == "sb3-temperature" else DrQ
    if args.variant == "critic-features":
        hyperparams["actor_on_critic_features"] = True
    env_kwargs = settings["env_kwargs"]
    model = cls(
        "PointCloudPolicy", gym.make(DRQ_SPARSECONV.env_id, **env_kwargs), seed=args.seed, **hyperparams
    )
    start = time.perf_counter()
    model.learn(args.timesteps, progress_bar=True)
    distance = evaluate_distance(model, gym.make(DRQ_SPARSECONV.env_id, **env_kwargs), 200, seed=10_000)
    print(
        f"{args.variant} seed {args.seed}: eval distance {distance:.2f} m "
        f"(alpha {model._current_ent_coef().item():.3f}, {time.perf_counter() - start:.0f} s)"
    )


if __name__ == "__main__":
    main()
