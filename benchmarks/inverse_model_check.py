"""Does a trained agent's inverse model read the dynamics, or only its own policy's action?

``python benchmarks/inverse_model_check.py RUN [--episodes 4]``

Issue 44: ``DrQPolicy(inverse_dynamics_coef=...)`` trains an inverse model ``h(f(s_t), f'(s_(t+1))) -> a_t``
on the agent's replay data, so that the encoder keeps the velocities the action changes. On that data the
action is mostly the policy's function of ``s_t``, and ``h`` can meet its loss without the dynamics. This
check scores ``h`` on random-policy transitions of the run's env (independent actions, so only the
dynamics tell them): the R^2 of the action taken, over its dimensions. Near 0 or below: ``h`` learned the
policy, not the dynamics.

``RUN``: an experiment run folder (its ``model.zip`` and ``config.json``) of an agent trained with
``inverse_dynamics_coef > 0``, e.g. the ``seed_0`` folder of a ``planet-100k`` run with
``--hp "policy_kwargs={inverse_dynamics_coef: 1.0}"``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th

# appended, not prepended: first on sys.path, our envs.py would shadow tests/envs.py
sys.path.append(str(Path(__file__).resolve().parent))
from dmc_state_probe import load_agent

import sb3_pointcloud  # noqa: F401  (registers the env ids)


def random_transitions(env: gym.Env, episodes: int, seed: int) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """``(observations, actions, next observations)`` of ``episodes`` random-policy episodes."""
    env.action_space.seed(seed)
    obs_list, actions, next_list = [], [], []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        done = False
        while not done:
            action = env.action_space.sample()
            next_obs, _, terminated, truncated, _ = env.step(action)
            obs_list.append(obs)
            actions.append(action)
            next_list.append(next_obs)
            obs, done = next_obs, terminated or truncated
    return tuple(th.as_tensor(np.stack(x)).float() for x in (obs_list, actions, next_list))  # type: ignore[return-value]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("run", help="run folder holding model.zip and config.json")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--seed", type=int, default=100)
    args = parser.parse_args(argv)
    model = load_agent(args.run)
    if getattr(model.policy, "inverse_model", None) is None:
        raise SystemExit(f"{args.run}: the agent has no inverse model (trained with inverse_dynamics_coef=0)")
    agent = json.loads((Path(args.run) / "config.json").read_text())["agent"]
    env = gym.make(agent["env_id"], **(agent.get("env_kwargs") or {}))
    obs, actions, next_obs = random_transitions(env, args.episodes, args.seed)
    with th.no_grad():
        predicted = th.cat(
            [
                model.policy.predict_action(model.policy.encode(o), model.policy.encode(n, target=True))
                for o, n in zip(obs.split(256), next_obs.split(256), strict=True)
            ]
        )
    mse = ((predicted - actions) ** 2).mean().item()
    variance = actions.var(dim=0).mean().item()
    print(
        f"{agent['env_id']}: {len(actions)} random-policy transitions: inverse-model MSE {mse:.3f}, "
        f"action variance {variance:.3f}, R^2 {1 - mse / variance:.2f}"
    )


if __name__ == "__main__":
    main()
