"""What of a PlaNet task's state each point encoder can read from the stacked clouds, learned supervised.

``python benchmarks/dmc_state_probe.py --task ball_in_cup-catch --samples 6000 --steps 3000``

A diagnostic for issue 24's PlaNet-100k gap. DrQ on the *state vector*, with the PlaNet-100k agents' RL
settings (batch 32, K = M = 1, 256 x 256 heads, lr 1e-3), solves ball_in_cup-catch in 25k agent steps
(docs/results.md), while the point agents stay near the random policy: so the RL settings are not what
fails, the observation or its encoder is. This probe asks which part. Random-policy episodes of the task's
PlaNet-100k env (3 stacked clouds, ``include_state=True``) are labelled with dm_control's state of the last
frame, standardised per dimension. Each encoder, with the PlaNet-100k agents' kwargs (``features_dim=50``),
plus a ReLU-MLP head (256) regresses the state from the cloud with Adam (lr 1e-3, batch 32) for ``--steps``
steps; printed is the held-out R^2 (1: read exactly, 0: no better than the mean) of each of dm_control's
observation groups (e.g. ball_in_cup: ``position`` = cup x, z, ball x, z; ``velocity`` = their rates), per
dimension. Positions need one frame, velocities the difference of two, so a low velocity R^2 beside a high
position R^2 points at the frame stacking, a low position R^2 at the cloud itself (the points it holds).

``--shift c`` (one half-width, or ``x,y,z``) trains on clouds shifted by DrQ's augmentation,
:class:`~sb3_pointcloud.common.augmentations.RandomShift3D` (the text's 0.15, the paper code's
``0.04,0,0.04``), and tests on unshifted ones, as the agent is evaluated.

The held-out set is the last sixth of the episodes (whole episodes, so no frame of it is seen in training).

``--save-encoder FILE`` (one encoder) saves the probe-trained encoder's weights (its ``state_dict``), which
``DrQ(..., policy_kwargs=dict(encoder_weights=FILE, encoder_lr_scale=0.0))`` loads, frozen: issue 44's
second bound, an agent whose encoder carries the state by construction.

``--state-policy RUN`` (a finished ``DrQ state 3 frames`` run of the task) trains the probe on episodes of
that agent's stochastic policy (a ``--random-share`` of them random) instead of the random policy's: a
random policy rarely reaches the states a solving agent lives in (cartpole's swung-up, spinning pole), so an
encoder probed and saved on them reads those states poorly.

``--model RUN`` (a run folder or its ``model.zip``) asks the same of a *trained* agent instead: a ridge
regression (linear, fitted on the training clouds) from its critic encoder's frozen features to the state,
beside the same encoder class freshly initialised (seed 0). A trained encoder that carries less of the state
than a random one has lost it in training. The clouds are then the agent's own: episodes of its stochastic
policy (what its replay buffer holds at the end of training; the buffer itself keeps no state to label them
with), in the env of its run (the run folder's ``config.json`` env kwargs); ``--random-data`` keeps the
random policy's.

Paper: https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_pointcloud.common.augmentations import RandomShift3D
from sb3_pointcloud.common.extractors import get_extractor_class
from sb3_pointcloud.envs.dmc import EPISODE_SIM_STEPS, make_dmc, task_defaults
from sb3_pointcloud.experiments.configs import (
    DMC_FEATURES_DIM,
    PLANET100K_CPU_OVERRIDES,
    temporal_encoder_overrides,
)

#: The PlaNet-100k point agents' encoders (``planet-100k`` experiment): one-hot stacking and late fusion
ENCODERS = ("pointnet", "pointnet_late")


def encoder_kwargs(name: str) -> dict:
    """The PlaNet-100k agent's ``features_extractor_kwargs`` of encoder ``name`` (without its class)."""
    sizes = PLANET100K_CPU_OVERRIDES["policy_kwargs"]["features_extractor_kwargs"]
    temporal = temporal_encoder_overrides(name, DMC_FEATURES_DIM)["policy_kwargs"]
    kwargs = {**sizes, **temporal.get("features_extractor_kwargs", {})}
    kwargs.pop("features_dim", None)
    return kwargs


def state_groups(env: Any) -> list[tuple[str, slice]]:
    """dm_control's observation keys of a DMC env and the slice of each in the flattened state, in order."""
    spec = env.unwrapped._env.observation_spec()  # the flattened state's keys, in order
    groups, start = [], 0
    for key, array in spec.items():
        size = int(np.prod(array.shape))
        groups.append((key, slice(start, start + size)))
        start += size
    return groups


def state_dataset(
    domain: str,
    task: str,
    samples: int,
    seed: int = 0,
    act: Callable[[np.ndarray], np.ndarray] | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> tuple[th.Tensor, th.Tensor, list[tuple[str, slice]], int, spaces.Space]:
    """``samples`` stacked clouds of episodes of ``act`` (cloud -> action; default: the random policy), their
    last frame's state, the state's groups (dm_control observation key, its slice), the index where the
    held-out episodes begin, the cloud space."""
    env = make_dmc(domain, task, include_state=True, **(env_kwargs or {}))
    groups = state_groups(env)
    env.action_space.seed(seed)
    clouds: list[np.ndarray] = []
    states: list[np.ndarray] = []
    episode_starts: list[int] = []
    episode = 0
    while len(clouds) < samples:
        obs, _ = env.reset(seed=seed + episode)
        episode_starts.append(len(clouds))
        done = False
        while not done and len(clouds) < samples:
            clouds.append(obs["points"])
            states.append(obs["state"])
            action = env.action_space.sample() if act is None else act(obs["points"])
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
        episode += 1
    space = env.observation_space["points"]  # type: ignore[index]
    env.close()
    # held out: the episodes that begin in the last sixth (or the last episode)
    late = [start for start in episode_starts if start >= samples * 5 // 6]
    test_start = late[0] if late else episode_starts[-1]
    if test_start == 0:
        raise ValueError(f"{samples} samples are one episode of {domain}-{task}: the probe holds one out")
    return th.as_tensor(np.array(clouds)), th.as_tensor(np.array(states)), groups, test_start, space


def state_policy_dataset(
    task: str, run: Path, samples: int, random_share: float
) -> tuple[th.Tensor, th.Tensor, list[tuple[str, slice]], int, spaces.Space]:
    """As :func:`state_dataset` (``samples`` rounded up to whole episodes), from episodes of a DrQ-state
    run's policy (``random_share`` of them random, the first ones), collected as the offline TD screen
    collects its data; every sixth episode is held out, so that both kinds are."""
    import sys

    # appended, not prepended: first on sys.path, our envs.py would shadow tests/envs.py
    sys.path.append(str(Path(__file__).resolve().parent))
    from offline_td_screen import collect

    from sb3_pointcloud.drq import DrQ

    model = run if run.suffix == ".zip" else run / "model.zip"
    if not model.exists():
        raise FileNotFoundError(f"no DrQ-state model at {model}: pass a finished 'DrQ state' run folder")
    domain, name = task.split("-", 1)
    episode_steps = -(-EPISODE_SIM_STEPS // task_defaults(domain, name)[0])  # as DMCEnv.max_episode_steps
    episodes = max(6, -(-samples // episode_steps))
    data, groups, space, _ = collect(task, [DrQ.load(model, device="cpu")], episodes, random_share)
    episode = data["episode"]
    test = episode % 6 == 5
    order = np.concatenate([np.flatnonzero(~test), np.flatnonzero(test)])
    clouds, states = th.as_tensor(data["points"][order]), th.as_tensor(data["raw"][order])
    return clouds, states, groups, int((~test).sum()), space


def standardised(states: th.Tensor, test_start: int) -> th.Tensor:
    """The states standardised per dimension by the training clouds' mean and std."""
    mean, std = states[:test_start].mean(0), states[:test_start].std(0).clamp_min(1e-6)
    return (states - mean) / std


def held_out_r2(predicted: th.Tensor, targets: th.Tensor) -> np.ndarray:
    """R^2 per dimension of ``predicted`` against the held-out ``targets``."""
    residual = (predicted - targets).square().mean(0)
    return (1 - residual / targets.var(0, unbiased=False).clamp_min(1e-12)).float().numpy()


def probe(
    name: str,
    clouds: th.Tensor,
    states: th.Tensor,
    test_start: int,
    steps: int,
    lr: float,
    space: spaces.Space,
    shift: float | list[float] | None = None,
    save_to: str | None = None,
) -> np.ndarray:
    """Held-out R^2 per state dimension of encoder ``name`` + head after ``steps`` supervised steps (on
    clouds shifted by ``RandomShift3D(c=shift)`` where ``shift`` is given); ``save_to``: a file for the
    trained encoder's ``state_dict``."""
    th.manual_seed(0)
    targets = standardised(states, test_start)
    encoder = get_extractor_class(name)(space, DMC_FEATURES_DIM, **encoder_kwargs(name))
    head = th.nn.Sequential(
        th.nn.Linear(DMC_FEATURES_DIM, 256), th.nn.ReLU(), th.nn.Linear(256, states.shape[1])
    )
    optimizer = th.optim.Adam([*encoder.parameters(), *head.parameters()], lr=lr)
    augment = th.nn.Identity() if shift is None else RandomShift3D(space, c=shift)
    generator = th.Generator().manual_seed(0)
    for _ in range(steps):
        batch = th.randint(0, test_start, (32,), generator=generator)
        loss = (head(encoder(augment(clouds[batch]))) - targets[batch]).square().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with th.no_grad():
        predicted = th.cat([head(encoder(chunk)) for chunk in clouds[test_start:].split(256)])
    if save_to is not None:
        Path(save_to).parent.mkdir(parents=True, exist_ok=True)
        th.save(encoder.state_dict(), save_to)
    return held_out_r2(predicted, targets[test_start:])


def linear_r2(features: th.Tensor, states: th.Tensor, test_start: int, ridge: float = 1e-3) -> np.ndarray:
    """Held-out R^2 per state dimension of a ridge regression from ``features`` to the standardised state."""
    x = th.cat([features, th.ones(len(features), 1)], dim=1).double()
    y = standardised(states, test_start).double()
    gram = x[:test_start].T @ x[:test_start] + ridge * th.eye(x.shape[1], dtype=x.dtype)
    weights = th.linalg.solve(gram, x[:test_start].T @ y[:test_start])
    return held_out_r2(x[test_start:] @ weights, y[test_start:])


def load_agent(path: str) -> Any:
    """A trained DrQ agent (``model.zip``, or a run folder holding one) on the CPU."""
    from sb3_pointcloud.drq import DrQ

    file = Path(path)
    if file.is_dir():
        file = file / "model.zip"
    if not file.exists():
        raise FileNotFoundError(f"No trained agent at {file}: pass a model.zip or a run folder holding one")
    return DrQ.load(file, device="cpu")


def run_env_kwargs(path: str) -> dict[str, Any]:
    """The env kwargs of the experiment run that trained ``path`` (its run folder's ``config.json``; ``{}``
    without one)."""
    folder = Path(path) if Path(path).is_dir() else Path(path).parent
    config = folder / "config.json"
    if not config.exists():
        return {}
    return dict(json.loads(config.read_text()).get("agent", {}).get("env_kwargs") or {})


def probe_model(model: Any, clouds: th.Tensor, states: th.Tensor, test_start: int) -> dict[str, np.ndarray]:
    """Linear R^2 of the state from a trained DrQ agent's critic features and from a fresh copy."""
    trained = model.policy.critic.features_extractor
    th.manual_seed(0)
    fresh = model.policy.features_extractor_class(
        model.observation_space, **model.policy.features_extractor_kwargs
    )
    out = {}
    for name, encoder in (("trained", trained), ("fresh", fresh)):
        with th.no_grad():
            features = th.cat([encoder(chunk) for chunk in clouds.split(256)])
        out[name] = linear_r2(features, states, test_start)
    return out


def cells(r2: np.ndarray, groups: list[tuple[str, slice]]) -> str:
    return "  ".join(f"{key} " + " ".join(f"{v:5.2f}" for v in r2[where]) for key, where in groups)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--task", default="ball_in_cup-catch", help="a PlaNet task, domain-task")
    parser.add_argument("--samples", type=int, default=6000)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--encoders", default=",".join(ENCODERS), help="comma-separated")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--shift", help="train on shifted clouds: a half-width, or x,y,z (RandomShift3D)")
    parser.add_argument(
        "--model", help="a trained agent's model.zip or run folder: probe its critic features (linear)"
    )
    parser.add_argument(
        "--random-data", action="store_true", help="with --model: random-policy episodes, not the agent's"
    )
    parser.add_argument(
        "--save-encoder", metavar="FILE", help="save the probe-trained encoder's state_dict (one encoder)"
    )
    parser.add_argument(
        "--state-policy",
        metavar="RUN",
        help="a DrQ-state run folder (its model.zip; the planet-100k 'DrQ state 3 frames' agent): its "
        "stochastic policy acts in the episodes beyond --random-share, so the clouds cover the states a "
        "solving agent visits (e.g. cartpole's swung-up pole, which random actions rarely reach)",
    )
    parser.add_argument(
        "--random-share",
        type=float,
        default=0.25,
        help="with --state-policy: the random episodes' share",
    )
    args = parser.parse_args(argv)
    if args.save_encoder and (args.model or "," in args.encoders):
        parser.error("--save-encoder saves one probe-trained encoder: pass one --encoders and no --model")
    if args.state_policy and args.model:
        parser.error("--state-policy chooses the probe's training episodes; --model probes an agent's own")
    th.set_num_threads(args.threads)
    widths = None if args.shift is None else [float(v) for v in args.shift.split(",")]
    shift: float | list[float] | None = widths[0] if widths is not None and len(widths) == 1 else widths
    domain, task = args.task.split("-", 1)
    start = time.perf_counter()
    model, act, env_kwargs, data = None, None, {}, "random-policy"
    if args.model:
        model = load_agent(args.model)
        env_kwargs = run_env_kwargs(args.model)
        if not args.random_data:  # the states the agent visits (its replay holds clouds, not states)
            data = "the agent's own (stochastic policy)"
            act = lambda points: model.predict(points, deterministic=False)[0]  # noqa: E731
    if args.state_policy:
        clouds, states, groups, test_start, space = state_policy_dataset(
            args.task, Path(args.state_policy), args.samples, args.random_share
        )
        data = f"state-policy ({args.random_share:g} random)"
    else:
        clouds, states, groups, test_start, space = state_dataset(
            domain, task, args.samples, act=act, env_kwargs=env_kwargs
        )
    if model is not None and model.observation_space.shape != space.shape:
        raise ValueError(
            f"{args.model} was trained on clouds {model.observation_space.shape}, the probe's env gives "
            f"{space.shape}: pass the run folder (its config.json holds the env kwargs)"
        )
    what = "linear, frozen features" if args.model else f"{args.steps} steps at lr {args.lr:g}"
    what += "" if shift is None or args.model else f", trained on clouds shifted by c={args.shift}"
    print(
        f"{args.task}: {len(clouds)} {data} stacked clouds {tuple(clouds.shape[1:])} "
        f"({time.perf_counter() - start:.0f} s), {len(clouds) - test_start} held out; "
        f"{what}; held-out R^2 per state dimension:",
        flush=True,
    )
    if args.model:
        for name, r2 in probe_model(model, clouds, states, test_start).items():
            print(f"  {name:<14} {cells(r2, groups)}", flush=True)
        return
    for name in args.encoders.split(","):
        start = time.perf_counter()
        r2 = probe(name, clouds, states, test_start, args.steps, args.lr, space, shift, args.save_encoder)
        print(f"  {name:<14} {cells(r2, groups)}   ({time.perf_counter() - start:.0f} s)", flush=True)
    if args.save_encoder:
        print(f"encoder weights: {args.save_encoder}")


if __name__ == "__main__":
    main()
