"""A fast screen of point-critic variants: DrQ's TD updates on fixed data of a DrQ-state run, in minutes.

``python benchmarks/offline_td_screen.py --task ball_in_cup-catch [--variants as-built,frozen,...]``

Issue 44's screen: before an RL run (an hour on the CPU) tests a fix for the PlaNet-100k point agents, ask
what it does to the critic on data where the answer is known. The data are episodes of a **DrQ-state
run** of the task (the ``planet-100k`` experiment's "DrQ state" agent, trained first if ``--state-run`` has
no finished run), acted by the run's saved policies (its checkpoints and final model, stochastic, as its
replay holds them; ``--random-share`` of the episodes by the random policy, as its first steps) in the
point agents' env, so every transition has the stacked clouds *and* dm_control's state. The replay buffer
of the run itself cannot be used: it holds the state vectors, from which not every task's scene can be
rendered again. The transitions are saved beside the state run; ``--reuse-data`` screens more variants on
the same ones.

Each variant is the PlaNet-100k point agent (``DrQ PointNet one-hot 3 frames`` at the CPU sizes, its zoo
entry) with the variant's overrides, its replay buffer filled with the training episodes, trained by
``DrQ.train`` alone (critic, actor, temperature, targets: the whole update, no new data) for ``--updates``
updates. After each fifth it reports, on the held-out episodes (the last sixth):

- ``TD``: the RMS TD error of the critic, ``Q1(s, a) - (r + gamma (min Q'(s', a') - alpha log pi(a'|s')))``,
  its target as in training;
- ``R2 pos`` / ``R2 vel``: the linear (ridge) R^2 of dm_control's position / velocity from the critic
  encoder's features, as ``benchmarks/dmc_state_probe.py --model`` computes it (the state gap of issue 44:
  the trained critics keep less of the state than a random encoder);
- ``|dQ/df| / |dQ/da|``: how much more Q responds to its features than to the action (the diagnostics'
  ratio; a Q that is mostly a function of the action has it small).

The reference row ``state`` is DrQ on the state vector trained the same way on the same transitions: the
TD error a critic that sees the state reaches on this data. Variants are names of :data:`VARIANTS` or
``label=YAML mapping`` overrides, ``;``-separated (e.g.
``"as-built;lr={policy_kwargs: {encoder_lr_scale: 0.1}}"``).

Paper: https://arxiv.org/abs/2306.06799; DrQ: https://arxiv.org/abs/2004.13649
"""

from __future__ import annotations

import argparse
import copy
import subprocess
import sys
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
import yaml
from stable_baselines3.common.logger import configure

# appended, not prepended: first on sys.path, our envs.py would shadow tests/envs.py
sys.path.append(str(Path(__file__).resolve().parent))
from dmc_state_probe import linear_r2, state_groups

from sb3_pointcloud.drq import DrQ
from sb3_pointcloud.envs.dmc import make_dmc
from sb3_pointcloud.experiments.configs import get_experiment
from sb3_pointcloud.experiments.hyperparams import agent_hyperparams, merge_overrides
from sb3_pointcloud.experiments.runner import slug

POINT_AGENT, STATE_AGENT = "DrQ PointNet one-hot 3 frames", "DrQ state 3 frames"
#: Named variants: overrides of the PlaNet-100k point agent (issue 44's candidate fixes that exist)
VARIANTS: dict[str, dict[str, Any]] = {
    "as-built": {},
    "frozen": {"policy_kwargs": {"encoder_lr_scale": 0.0}},
    "encoder-lr-0.1": {"policy_kwargs": {"encoder_lr_scale": 0.1}},
    "orthogonal": {"policy_kwargs": {"weight_init": "orthogonal"}},
    "paper-shift-gamma": {"gamma": 0.95, "augmentations": {"shift": {"c": [0.04, 0.0, 0.04]}}},
    "n-step-3": {"n_steps": 3},
    "keypoints": {
        "policy_kwargs": {
            "features_extractor_class": "pointnet_keypoints",
            "features_extractor_kwargs": {"features_dim": 50, "mlp_dims": [32, 64, 128]},
        }
    },
}


def planet_agent(task: str, name: str) -> Any:
    """The ``planet-100k`` experiment's agent ``name`` on ``task`` (``domain-task``)."""
    label = f"{task} {name}"
    for agent in get_experiment("planet-100k").agents:
        if agent.label == label:
            return agent
    raise ValueError(f"planet-100k has no agent {label!r}")


def state_run(task: str, folder: Path, steps: int | None) -> Path:
    """The DrQ-state run folder of ``task`` under ``folder``, trained by the experiment runner unless done."""
    run = folder / slug(f"{task} {STATE_AGENT}") / "seed_0"
    if not (run / "model.zip").exists():
        cmd = [sys.executable, "-m", "sb3_pointcloud.experiments", "planet-100k", "--tasks", task]
        cmd += ["--agents", STATE_AGENT, "--seeds", "1", "--jobs", "1", "--out", str(folder)]
        cmd += [] if steps is None else ["--timesteps", str(steps)]
        print(f"[screen] training the behaviour: {' '.join(cmd)}", flush=True)
        subprocess.run(cmd, check=True)
    if not (run / "model.zip").exists():
        raise FileNotFoundError(f"The DrQ-state run left no model at {run / 'model.zip'}")
    return run


def behaviour_policies(run: Path) -> list[Any]:
    """The run's saved policies, oldest first: its checkpoints' (those an unfinished run keeps), then its
    final model."""
    files = [*sorted(run.glob("checkpoints/step_*/model.zip")), run / "model.zip"]
    return [DrQ.load(f, device="cpu") for f in files]


def collect(
    task: str, policies: list[Any], episodes: int, random_share: float, seed: int = 0
) -> tuple[dict[str, np.ndarray], list[tuple[str, slice]], Any, Any]:
    """Transitions of ``episodes`` episodes (a ``random_share`` of them random, the rest spread over
    ``policies`` in order) with clouds, stacked states and dm_control's state, plus the state groups and
    the two observation spaces (clouds, stacked state)."""
    domain, name = task.split("-", 1)
    env = make_dmc(domain, name, include_state=True)
    groups = state_groups(env)
    size = groups[-1][1].stop
    state_space = policies[-1].observation_space
    frames = state_space.shape[0] // size
    if frames * size != state_space.shape[0]:
        raise ValueError(f"The state agent sees {state_space.shape}, not stacks of the {size} state numbers")
    data: dict[str, list] = {k: [] for k in ("points", "next_points", "state", "next_state", "raw")}
    data.update(actions=[], rewards=[], dones=[], episode=[])
    n_random = round(episodes * random_share)
    env.action_space.seed(seed)
    for episode in range(episodes):
        policy = (
            None
            if episode < n_random
            else policies[(episode - n_random) * len(policies) // (episodes - n_random)]
        )
        obs, _ = env.reset(seed=seed + episode)
        stack = deque([obs["state"]] * frames, maxlen=frames)  # as the state env stacks (ChannelFrameStack)
        done = False
        while not done:
            state = np.concatenate(stack)
            action = (
                env.action_space.sample() if policy is None else policy.predict(state, deterministic=False)[0]
            )
            next_obs, reward, terminated, truncated, _ = env.step(action)
            stack.append(next_obs["state"])
            for key, value in (
                ("points", obs["points"]),
                ("next_points", next_obs["points"]),
                ("state", state),
                ("next_state", np.concatenate(stack)),
                ("raw", obs["state"]),
                ("actions", action),
                ("rewards", reward),
                ("dones", terminated),  # a time limit is not an end (SB3's timeout handling)
                ("episode", episode),
            ):
                data[key].append(value)
            obs, done = next_obs, terminated or truncated
    space = env.observation_space["points"]  # type: ignore[index]
    env.close()
    arrays = {k: np.asarray(v, dtype=np.float32 if k != "episode" else np.int64) for k, v in data.items()}
    return arrays, groups, space, state_space


def load_data(path: Path, task: str, policies: list[Any]) -> tuple[dict[str, np.ndarray], list, Any, Any]:
    """Transitions saved by an earlier screen (``--reuse-data``), with the spaces and groups of the task."""
    domain, name = task.split("-", 1)
    env = make_dmc(domain, name, include_state=True)
    groups, space = state_groups(env), env.observation_space["points"]  # type: ignore[index]
    env.close()
    with np.load(path) as saved:
        data = {key: saved[key] for key in saved.files}
    return data, groups, space, policies[-1].observation_space


def build(variant: dict[str, Any], task: str, point_space: Any, state_space: Any, seed: int) -> DrQ:
    """The point agent with ``variant``'s overrides (or the state agent for ``{"state": True}``), on a
    stand-in env of the right spaces (it never steps)."""
    agent = copy.deepcopy(planet_agent(task, STATE_AGENT if variant.get("state") else POINT_AGENT))
    overrides = {k: v for k, v in variant.items() if k != "state"}
    agent.overrides = merge_overrides(agent.overrides, overrides)
    hp, _, _ = agent_hyperparams(agent)
    policy = hp.pop("policy")
    domain, name = task.split("-", 1)
    env = make_dmc(domain, name, obs_mode="state" if variant.get("state") else "pointcloud")
    expected = state_space if variant.get("state") else point_space
    if env.observation_space.shape != expected.shape:
        raise ValueError(
            f"{task}: the agent's env gives {env.observation_space.shape}, the data {expected.shape}"
        )
    return DrQ(policy, env, seed=seed, device="cpu", verbose=0, **hp)


def fill(model: DrQ, data: dict[str, np.ndarray], rows: np.ndarray, obs_key: str) -> None:
    """Add the transitions ``rows`` to the model's replay buffer (a buffer large enough for all)."""
    if model.replay_buffer.buffer_size < len(rows):
        raise ValueError(
            f"The buffer holds {model.replay_buffer.buffer_size} transitions, the data {len(rows)}"
        )
    for i in rows:
        model.replay_buffer.add(
            data[obs_key][i][None],
            data[f"next_{obs_key}"][i][None],
            data["actions"][i][None],
            data["rewards"][i : i + 1],
            data["dones"][i : i + 1],
            [{}],
        )


def held_out_metrics(
    model: DrQ, data: dict[str, np.ndarray], rows: np.ndarray, train: np.ndarray, obs_key: str, groups: list
) -> dict[str, float]:
    """RMS TD error on ``rows``, the state R^2 of the critic features (ridge fitted on ``train`` rows) and
    the ratio of Q's gradients with respect to its features and to the action."""
    policy = model.policy
    policy.set_training_mode(False)
    as_tensor = lambda key, index: th.as_tensor(data[key][index])  # noqa: E731
    with th.no_grad():
        obs, next_obs = as_tensor(obs_key, rows), as_tensor(f"next_{obs_key}", rows)
        actions = as_tensor("actions", rows)
        rewards, dones = as_tensor("rewards", rows)[:, None], as_tensor("dones", rows)[:, None]
        target = model.compute_target(next_obs, rewards, dones, model.gamma, model._current_ent_coef())
        q = model.critic(obs, actions)[0]
        td = float((q - target).square().mean().sqrt())
        every = np.concatenate([train, rows])
        features = th.cat([model.critic.features_extractor(c) for c in as_tensor(obs_key, every).split(256)])
    r2 = linear_r2(features, th.as_tensor(data["raw"][every]), len(train))
    out = {"TD": td, **{f"R2 {key[:3]}": float(np.mean(r2[where])) for key, where in groups[:2]}}
    # |dQ/dfeatures| against |dQ/daction| on the held-out batch
    feats = features[len(train) :].clone().requires_grad_(True)
    acts = actions.clone().requires_grad_(True)
    q_net = model.critic.q_networks[0]
    q_net(th.cat([feats, acts], dim=1)).sum().backward()
    out["dQ ratio"] = float(feats.grad.norm(dim=1).mean() / acts.grad.norm(dim=1).mean().clamp_min(1e-12))
    return out


def screen(
    label: str,
    variant: dict[str, Any],
    task: str,
    data: dict[str, np.ndarray],
    groups: list,
    spaces_: tuple[Any, Any],
    updates: int,
    seed: int,
) -> list[dict[str, float]]:
    """Train variant ``label`` on the training episodes and return its held-out metrics after each fifth."""
    th.manual_seed(seed)
    model = build(variant, task, *spaces_, seed)
    model.set_logger(configure(None, [""]))
    obs_key = "state" if variant.get("state") else "points"
    test_start = int(np.searchsorted(data["episode"], data["episode"].max() * 5 // 6 + 1))
    train, test = np.arange(test_start), np.arange(test_start, len(data["episode"]))
    if len(test) == 0 or test_start == 0:
        raise ValueError("The data are one episode: the screen holds whole episodes out")
    fill(model, data, train, obs_key)
    held = test[:: max(1, len(test) // 512)]  # at most ~512 held-out transitions per measurement
    curve = []
    for part in range(5):
        model.train(
            gradient_steps=(updates * (part + 1)) // 5 - (updates * part) // 5, batch_size=model.batch_size
        )
        curve.append(
            held_out_metrics(model, data, held, train[:: max(1, len(train) // 2048)], obs_key, groups)
        )
    return curve


def parse_variants(text: str) -> dict[str, dict[str, Any]]:
    """``"as-built;lr={policy_kwargs: {encoder_lr_scale: 0.1}}"`` -> label -> overrides (``;``-separated
    where a variant gives its overrides, else ``,`` will do)."""
    out: dict[str, dict[str, Any]] = {}
    for item in filter(None, (v.strip() for v in text.split(";" if "=" in text else ","))):
        label, sep, overrides = item.partition("=")
        if sep:
            value = yaml.safe_load(overrides)
            if not isinstance(value, dict):
                raise ValueError(
                    f"Variant {label!r}: expected a YAML mapping of overrides, got {overrides!r}"
                )
            out[label] = value
        elif label in VARIANTS:
            out[label] = VARIANTS[label]
        else:
            raise ValueError(f"Unknown variant {label!r}: one of {sorted(VARIANTS)} or label=YAML overrides")
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--task", default="ball_in_cup-catch", help="a PlaNet task, domain-task")
    parser.add_argument("--variants", default="as-built,frozen,orthogonal", help="comma- (or ;-) separated")
    parser.add_argument("--updates", type=int, default=3000, help="DrQ updates per variant")
    parser.add_argument("--episodes", type=int, default=12, help="episodes of data (the last sixth held out)")
    parser.add_argument("--random-share", type=float, default=0.25)
    parser.add_argument("--state-run", default="runs/offline-td", help="folder of the DrQ-state runs")
    parser.add_argument(
        "--state-steps", type=int, default=None, help="its agent steps (default: PlaNet-100k's)"
    )
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--no-state-reference", action="store_true")
    parser.add_argument(
        "--reuse-data", action="store_true", help="the episodes an earlier screen saved in --state-run"
    )
    args = parser.parse_args(argv)
    th.set_num_threads(args.threads)
    variants = parse_variants(args.variants)
    if not args.no_state_reference:
        variants["state"] = {"state": True}
    start = time.perf_counter()
    policies = behaviour_policies(state_run(args.task, Path(args.state_run), args.state_steps))
    cache = Path(args.state_run) / f"{args.task}-screen-data-{args.episodes}-{args.random_share:g}.npz"
    if args.reuse_data and cache.exists():  # the same episodes again (collecting them renders every step)
        data, groups, point_space, state_space = load_data(cache, args.task, policies)
    else:
        data, groups, point_space, state_space = collect(
            args.task, policies, args.episodes, args.random_share
        )
        np.savez_compressed(cache, **data)
    print(
        f"{args.task}: {len(data['episode'])} transitions of {args.episodes} episodes "
        f"({args.random_share:.0%} random, the rest by {len(policies)} saved DrQ-state policies; "
        f"{time.perf_counter() - start:.0f} s), "
        f"{args.updates} DrQ updates per variant; held out: the RMS TD error after each fifth, and at "
        f"the end the R^2 of {groups[0][0]} / of {groups[1][0]} from the critic features and "
        "|dQ/df| / |dQ/da|",
        flush=True,
    )
    for label, variant in variants.items():
        for seed in range(args.seeds):
            start = time.perf_counter()
            curve = screen(
                label, variant, args.task, data, groups, (point_space, state_space), args.updates, seed
            )
            td = " ".join(f"{point['TD']:.3f}" for point in curve)
            last = " / ".join(f"{v:.2f}" for k, v in curve[-1].items() if k != "TD")
            wall = time.perf_counter() - start
            print(f"  {label:<18} seed {seed}   TD {td}   end: {last}   ({wall:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
