"""The main job: train a point-cloud DrQ agent on Reacher3D, plot its learning curve, compare it with
doing nothing and with a random policy.

``python -m sb3_pointcloud.main`` (what ``bash scripts/main.sh`` runs) trains DrQ with a PointNet
encoder on the paper's 3D Reacher bandit (https://arxiv.org/abs/2306.06799, Sec. 3.1) from 128-point
clouds, with a progress bar and TensorBoard logs, then saves the model, a PNG learning curve and prints
the final mean distance to the target next to doing nothing's (the zero action: the mean start distance,
about 10.7 m) and a random policy's (about 22 m: random moves of up to 20 m overshoot, so doing nothing is
the reference to beat).

Budget and sizes (chosen by measurement, docs/results/main_job.md): 3000 steps at the experiments' CPU
sizes (batch 32, 256 x 256 actor / critic MLPs, a 42 x 42 camera; the paper's PointNet [32, 64, 128] ->
128, warm-up 300, buffer 10k, lr 1e-3, K = M = 2 and the 3D shift). ``--paper-sizes`` trains at the
paper's sizes instead (batch 128, 1024 x 1024 MLPs, 84 x 84), which learn less per minute on a CPU.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor

import sb3_pointcloud  # noqa: F401  (registers envs and policies)
from sb3_pointcloud.common.checkpoints import (
    CheckpointCallback,
    CheckpointError,
    ResumableEnv,
    RunCheckpoint,
    default_checkpoint_every,
)
from sb3_pointcloud.common.plotting import plot_learning_curves
from sb3_pointcloud.common.reference_policies import ZERO_ACTION_REFERENCE, RandomPolicy, ZeroActionPolicy
from sb3_pointcloud.drq import DrQ
from sb3_pointcloud.envs.ids import REACHER3D_ID, reacher3d_env_id
from sb3_pointcloud.experiments.hyperparams import zoo_entry, zoo_eval

#: Agent per obs mode: (label, policy, zoo file, its entry). The hyperparameters are the paper's motivating
#: example (Appendix A.3: PointNet [32, 64, 128] -> 128, DrQ CNN -> 128), read from the zoo file shipped with
#: the package, the one source of the paper's values
REACHER3D_AGENTS = {
    "pointcloud": ("DrQ-PointNet", "PointCloudPolicy", "drq_pc.yml", REACHER3D_ID),
    "rgbd": ("DrQ-CNN (RGB-D)", "CnnPolicy", "drq.yml", reacher3d_env_id("rgbd")),
    "rgb": ("DrQ-CNN (RGB)", "CnnPolicy", "drq.yml", reacher3d_env_id("rgb")),
    "state": ("DrQ-MLP (state)", "MlpPolicy", "drq_pc.yml", REACHER3D_ID),
}
#: The SAC / DrQ values taken from the entry (its actor / critic sizes, augmentations and K, M are DrQ's
#: defaults, and its env kwargs the env's)
ALGORITHM_KEYS = (
    "learning_rate",
    "buffer_size",
    "learning_starts",
    "batch_size",
    "gamma",
    "tau",
    "encoder_tau",
    "ent_coef",
    "actor_update_interval",
    "target_update_interval",
)


def reacher3d_hyperparams(obs_mode: str) -> tuple[str, str, dict[str, Any]]:
    """``(label, policy, DrQ kwargs)`` of the main job's agent for ``obs_mode``, from the shipped zoo file."""
    label, policy, file, key = REACHER3D_AGENTS[obs_mode]
    entry, source = zoo_entry(file, key)
    if entry is None:
        raise FileNotFoundError(f"The main job's hyperparameters are missing: {source}")
    hyperparams: dict[str, Any] = {k: entry[k] for k in ALGORITHM_KEYS}
    encoder = {"features_extractor_kwargs": zoo_eval(entry["policy_kwargs"])["features_extractor_kwargs"]}
    hyperparams["policy_kwargs"] = {} if obs_mode == "state" else encoder
    return label, policy, hyperparams


#: The main job's CPU sizes (the experiments' Reacher3D sizes, sb3_pointcloud.experiments.configs), over the
#: zoo entry's paper values; ``--paper-sizes`` keeps the paper's
CPU_SIZES: dict[str, Any] = {"batch_size": 32, "net_arch": [256, 256], "image_size": 42}
PAPER_SIZES: dict[str, Any] = {"batch_size": 128, "net_arch": [1024, 1024], "image_size": 84}
#: The main job's budget: 3000 steps (one-step episodes) reach about a fifth of doing nothing's distance at
#: the CPU sizes in about 2-3 minutes on a 2-core CPU (docs/results/main_job.md)
DEFAULT_TIMESTEPS = 3000


def evaluate_distance(model, env: gym.Env, episodes: int, seed: int) -> float:
    """Mean final distance to the target over ``episodes`` one-step episodes, acting deterministically.

    ``model``: a trained model, any object with ``predict(obs, deterministic)`` (e.g.
    :class:`~sb3_pointcloud.common.reference_policies.ZeroActionPolicy`, doing nothing), or ``None`` for
    uniformly random actions (seeded by ``seed``)."""
    policy = RandomPolicy(env, seed) if model is None else model
    distances = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        action = policy.predict(obs, deterministic=True)[0]
        _, _, _, _, info = env.step(action)
        distances.append(info["distance"])
    return float(np.mean(distances))


def reference_distances(env: gym.Env, episodes: int, seed: int) -> dict[str, float]:
    """Mean final distances of doing nothing (``"do_nothing"``, the mean start distance) and of a random
    policy (``"random"``) on the same episodes as :func:`evaluate_distance` with ``seed``."""
    return {
        "do_nothing": evaluate_distance(ZeroActionPolicy(env), env, episodes, seed),
        "random": evaluate_distance(None, env, episodes, seed),
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--timesteps", type=int, default=DEFAULT_TIMESTEPS, help="environment steps (= episodes)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=200)
    parser.add_argument("--output", type=Path, default=Path("outputs/main"), help="where results go")
    parser.add_argument("--obs-mode", default="pointcloud", choices=["pointcloud", "rgbd", "rgb", "state"])
    parser.add_argument("--no-progress-bar", action="store_true")
    parser.add_argument("--learning-starts", type=int, default=None, help="override the paper's 300")
    parser.add_argument(
        "--paper-sizes",
        action="store_true",
        help="the paper's batch 128, 1024 x 1024 MLPs and 84 x 84 camera instead of the CPU sizes "
        "(batch 32, 256 x 256, 42 x 42)",
    )
    parser.add_argument("--batch-size", type=int, default=None, help="override the sizes' batch")
    parser.add_argument(
        "--net-arch", type=int, nargs="+", default=None, help="actor/critic hidden sizes (DrQ: 1024 1024)"
    )
    parser.add_argument("--image-size", type=int, default=None, help="camera side in pixels")
    parser.add_argument(
        "--checkpoint-every",
        type=int,
        default=None,
        help="steps between checkpoints (default: a tenth of --timesteps; 0: none). An interrupted run "
        "(Ctrl-C, a kill) continues from its last checkpoint when run again with the same arguments",
    )
    parser.add_argument(
        "--fresh", action="store_true", help="start over, deleting an interrupted run's checkpoints"
    )
    args = parser.parse_args(argv)

    args.output.mkdir(parents=True, exist_ok=True)
    agent, policy, hyperparams = reacher3d_hyperparams(args.obs_mode)
    sizes = dict(PAPER_SIZES if args.paper_sizes else CPU_SIZES)
    for key in sizes:
        if getattr(args, key) is not None:
            sizes[key] = getattr(args, key)
    hyperparams["batch_size"] = sizes["batch_size"]
    hyperparams["policy_kwargs"]["net_arch"] = sizes["net_arch"]
    if args.learning_starts is not None:
        hyperparams["learning_starts"] = args.learning_starts
    env_kwargs = {"obs_mode": args.obs_mode, "image_size": sizes["image_size"]}
    config = dict(timesteps=args.timesteps, seed=args.seed, env_kwargs=env_kwargs, hyperparams=hyperparams)
    checkpoint = RunCheckpoint(args.output, config)
    if args.fresh:
        checkpoint.clear()
    try:
        found = checkpoint.latest()
    except CheckpointError as error:
        raise SystemExit(f"error: {error}\n(or pass --fresh to start over)") from None
    monitor_csv = args.output / f"train.{Monitor.EXT}"
    if found is None:
        (args.output / "summary.json").unlink(missing_ok=True)
    else:
        RunCheckpoint.truncate_monitor(found[0], monitor_csv)
        print(f"resuming the interrupted run from its checkpoint at step {found[1]['step']}: {found[0]}")
    monitor = Monitor(
        gym.make(REACHER3D_ID, **env_kwargs), str(args.output / "train"), override_existing=not found
    )
    env = ResumableEnv(monitor)
    if found is None:
        model = DrQ(
            policy,
            env,
            seed=args.seed,
            tensorboard_log=str(args.output / "tensorboard"),
            verbose=0,
            **hyperparams,
        )
    else:
        model = checkpoint.resume(DrQ, found[0], env, monitor=monitor)
    every = (
        default_checkpoint_every(args.timesteps) if args.checkpoint_every is None else args.checkpoint_every
    )
    callback = CheckpointCallback(checkpoint, every, monitor=monitor) if every > 0 else None
    start = time.perf_counter()
    model.learn(
        args.timesteps - model.num_timesteps,
        callback=callback,
        progress_bar=not args.no_progress_bar,
        tb_log_name=f"drq_{args.obs_mode}",
        reset_num_timesteps=not found,
    )
    train_minutes = (time.perf_counter() - start) / 60
    model.save(args.output / "drq_reacher3d")

    eval_env = gym.make(REACHER3D_ID, **env_kwargs)
    trained = evaluate_distance(model, eval_env, args.eval_episodes, seed=10_000)
    references = reference_distances(eval_env, args.eval_episodes, seed=10_000)
    figure = plot_learning_curves(
        {agent: [args.output / "train.monitor.csv"]},
        args.output / "learning_curve.png",
        title=f"Reacher3D ({args.obs_mode}): episode return = -distance",
        smoothing=100,
        references={
            ZERO_ACTION_REFERENCE: -references["do_nothing"],
            "random policy": -references["random"],
        },
    )
    summary = {
        "timesteps": args.timesteps,
        "seed": args.seed,
        "sizes": sizes,
        "train_minutes": train_minutes,
        "final_mean_distance": trained,
        "do_nothing_mean_distance": references["do_nothing"],
        "random_policy_mean_distance": references["random"],
        "fraction_of_do_nothing": trained / references["do_nothing"],
        "model": str(args.output / "drq_reacher3d.zip"),
        "learning_curve": str(figure),
        "tensorboard": str(args.output / "tensorboard"),
    }
    if found is not None:
        summary["resumed_from"] = found[1]["step"]  # train_minutes: the part after it
    (args.output / "summary.json").write_text(json.dumps(summary, indent=2))
    checkpoint.clear()  # a finished run needs none
    episodes = f"{args.eval_episodes} evaluation episodes"
    print(f"\nReacher3D after {args.timesteps} steps ({train_minutes:.1f} min of training; {episodes}):")
    print(
        f"  {agent} mean final distance: {trained:6.2f} m "
        f"({100 * summary['fraction_of_do_nothing']:.0f}% of doing nothing's)"
    )
    print(f"  do nothing (zero action, the start distance): {references['do_nothing']:6.2f} m")
    print(f"  random policy: {references['random']:6.2f} m")
    print(f"  learning curve: {figure}\n  model: {summary['model']}\n  TensorBoard: {summary['tensorboard']}")
    return summary


if __name__ == "__main__":
    main()
