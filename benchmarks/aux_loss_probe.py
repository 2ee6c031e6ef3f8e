"""Do the auxiliary losses alone teach the point encoder the velocities? An offline probe, in minutes.

``python benchmarks/aux_loss_probe.py --task ball_in_cup-catch [--episodes 12] [--updates 2000]``

Issue 44: every trained critic loses the x velocities that a probe-trained PointNet reads (R² 0.89-0.97), and
neither auxiliary loss tried in RL kept them. This probe asks each loss alone, with no critic loss, on
random-policy episodes: the PlaNet-100k point agent (its zoo entry, with the loss's coefficient set) has its
replay buffer filled with the training episodes, and only the auxiliary loss trains its encoder (the critic
optimizer, DrQ's augmentation and target encoder EMA), for ``--updates`` updates at the agent's batch size.
Then a linear (ridge) probe of the encoder's features on held-out episodes gives the R² of dm_control's
positions and velocities, as ``benchmarks/dmc_state_probe.py --model`` does for a trained agent.

Random actions are independent of the state, so here the inverse model cannot meet its loss by learning the
policy (what ``benchmarks/inverse_model_check.py`` found it does on an agent's own replay): a loss that
teaches no velocity even here is a dead end; one that does points at its shortcut in RL.

Variants: ``fresh`` (the encoder at its init, no updates), ``inverse`` (``inverse_dynamics_coef=1``),
``predictive`` (``self_predictive_coef=1``), ``both``, ``reward`` (``reward_prediction_coef=1``),
``predictive+reward``.

Paper: https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.logger import configure
from stable_baselines3.common.utils import polyak_update

# appended, not prepended: first on sys.path, our envs.py would shadow tests/envs.py
sys.path.append(str(Path(__file__).resolve().parent))
from dmc_state_probe import cells, linear_r2
from offline_td_screen import build, collect, fill

from sb3_pointcloud.drq import DrQ
from sb3_pointcloud.envs.dmc import make_dmc

#: the auxiliary losses' coefficients (policy_kwargs) per variant
VARIANTS: dict[str, dict[str, float]] = {
    "fresh": {},
    "inverse": {"inverse_dynamics_coef": 1.0},
    "predictive": {"self_predictive_coef": 1.0},
    "both": {"inverse_dynamics_coef": 1.0, "self_predictive_coef": 1.0},
    "reward": {"reward_prediction_coef": 1.0},
    "predictive+reward": {"self_predictive_coef": 1.0, "reward_prediction_coef": 1.0},
}


def auxiliary_loss(model: DrQ, batch_size: int) -> th.Tensor:
    """The policy's auxiliary losses on one replay batch, weighted as in ``DrQ.train``."""
    data = model.replay_buffer.sample(batch_size)  # type: ignore[union-attr]
    features = model.policy.encode(model.augment_copies(data.observations, 1))
    losses = model.auxiliary_losses(features, data.actions, data.next_observations, data.rewards).values()
    return sum((coef * loss for coef, loss in losses), th.zeros(()))


def train_encoder(model: DrQ, updates: int) -> float:
    """``updates`` steps of the auxiliary losses alone; returns the mean loss of the last tenth."""
    losses = []
    for step in range(updates):
        loss = auxiliary_loss(model, model.batch_size)
        model.critic.optimizer.zero_grad()
        loss.backward()
        model.critic.optimizer.step()
        losses.append(loss.item())
        if step % model.target_update_interval == 0:
            polyak_update(
                model.policy.encoder.parameters(), model.policy.target_encoder.parameters(), model.encoder_tau
            )
    return float(np.mean(losses[-max(1, updates // 10) :]))


def main(argv: list[str] | None = None) -> dict[str, np.ndarray]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--task", default="ball_in_cup-catch", help="a PlaNet task, domain-task")
    parser.add_argument(
        "--episodes", type=int, default=12, help="random-policy episodes (the last sixth held out)"
    )
    parser.add_argument("--updates", type=int, default=2000)
    parser.add_argument(
        "--variants", default=",".join(VARIANTS), help=f"comma-separated, of {list(VARIANTS)}"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    unknown = set(args.variants.split(",")) - set(VARIANTS)
    if unknown:
        parser.error(f"unknown variants {sorted(unknown)}: choose from {list(VARIANTS)}")
    th.set_num_threads(args.threads)
    domain, name = args.task.split("-", 1)
    state_space = make_dmc(domain, name, obs_mode="state", frame_stack=3).observation_space
    start = time.perf_counter()
    # random_share=1: every episode random (the state space only sizes the stacked states collect keeps)
    data, groups, point_space, _ = collect(
        args.task, [SimpleNamespace(observation_space=state_space)], args.episodes, 1.0, args.seed
    )
    test_start = int(np.searchsorted(data["episode"], data["episode"].max() * 5 // 6 + 1))
    train, probed = np.arange(test_start), np.arange(len(data["episode"]))
    print(
        f"{args.task}: {len(probed)} random-policy transitions of {args.episodes} episodes "
        f"({time.perf_counter() - start:.0f} s), {len(probed) - test_start} held out; the auxiliary losses "
        f"alone for {args.updates} updates, then a linear probe of the features, held-out R^2:",
        flush=True,
    )
    out: dict[str, np.ndarray] = {}
    for label in args.variants.split(","):
        start = time.perf_counter()
        th.manual_seed(args.seed)
        variant: dict[str, Any] = {"policy_kwargs": VARIANTS[label]}
        model = build(variant, args.task, point_space, state_space, args.seed)
        model.set_logger(configure(None, [""]))
        fill(model, data, train, "points")
        loss = train_encoder(model, args.updates) if VARIANTS[label] else float("nan")
        with th.no_grad():
            clouds = th.as_tensor(data["points"][probed])
            features = th.cat([model.policy.encoder(chunk) for chunk in clouds.split(256)])
        out[label] = linear_r2(features, th.as_tensor(data["raw"][probed]), test_start)
        print(
            f"  {label:<11} {cells(out[label], groups)}   loss {loss:.3f} "
            f"({time.perf_counter() - start:.0f} s)",
            flush=True,
        )
    return out


if __name__ == "__main__":
    main()
