"""The main job: train a point-cloud DrQ agent on Reacher3D, plot its learning curve, compare with random.

``python -m sb3_pointcloud.main`` (what ``bash scripts/main.sh`` runs) trains DrQ with a PointNet
encoder on the paper's 3D Reacher bandit (https://arxiv.org/abs/2306.06799, Sec. 3.1) from 128-point
clouds, with a progress bar and TensorBoard logs, then saves the model, a PNG learning curve and prints
the final mean distance to the target next to a random policy's.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor

import sb3_pointcloud  # noqa: F401  (registers envs and policies)
from sb3_pointcloud.common.plotting import plot_learning_curves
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


def evaluate_distance(model, env: gym.Env, episodes: int, seed: int) -> float:
    """Mean final distance to the target over ``episodes`` one-step episodes (``model=None``: random)."""
    distances = []
    env.action_space.seed(seed)
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        action = env.action_space.sample() if model is None else model.predict(obs, deterministic=True)[0]
        _, _, _, _, info = env.step(action)
        distances.append(info["distance"])
    return float(np.mean(distances))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--timesteps", type=int, default=2000, help="environment steps (= episodes)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=200)
    parser.add_argument("--output", type=Path, default=Path("outputs/main"), help="where results go")
    parser.add_argument("--obs-mode", default="pointcloud", choices=["pointcloud", "rgbd", "rgb", "state"])
    parser.add_argument("--no-progress-bar", action="store_true")
    parser.add_argument("--learning-starts", type=int, default=None, help="override the paper's 300")
    parser.add_argument(
        "--net-arch", type=int, nargs="+", default=None, help="actor/critic hidden sizes (DrQ: 1024 1024)"
    )
    args = parser.parse_args(argv)

    args.output.mkdir(parents=True, exist_ok=True)
    agent, policy, hyperparams = reacher3d_hyperparams(args.obs_mode)
    if args.net_arch is not None:
        hyperparams["policy_kwargs"]["net_arch"] = args.net_arch
    if args.learning_starts is not None:
        hyperparams["learning_starts"] = args.learning_starts
    env = Monitor(gym.make(REACHER3D_ID, obs_mode=args.obs_mode), str(args.output / "train"))
    model = DrQ(
        policy,
        env,
        seed=args.seed,
        tensorboard_log=str(args.output / "tensorboard"),
        verbose=0,
        **hyperparams,
    )
    model.learn(args.timesteps, progress_bar=not args.no_progress_bar, tb_log_name=f"drq_{args.obs_mode}")
    model.save(args.output / "drq_reacher3d")

    eval_env = gym.make(REACHER3D_ID, obs_mode=args.obs_mode)
    trained = evaluate_distance(model, eval_env, args.eval_episodes, seed=10_000)
    random = evaluate_distance(None, eval_env, args.eval_episodes, seed=10_000)
    figure = plot_learning_curves(
        {agent: [args.output / "train.monitor.csv"]},
        args.output / "learning_curve.png",
        title=f"Reacher3D ({args.obs_mode}): episode return = -distance",
        smoothing=100,
        references={"random policy": -random},
    )
    summary = {
        "timesteps": args.timesteps,
        "final_mean_distance": trained,
        "random_policy_mean_distance": random,
        "model": str(args.output / "drq_reacher3d.zip"),
        "learning_curve": str(figure),
        "tensorboard": str(args.output / "tensorboard"),
    }
    (args.output / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"\nReacher3D after {args.timesteps} steps ({args.eval_episodes} evaluation episodes):")
    print(f"  {agent} mean final distance: {trained:6.2f}")
    print(f"  random policy mean final distance: {random:6.2f}")
    print(f"  learning curve: {figure}\n  model: {summary['model']}\n  TensorBoard: {summary['tensorboard']}")
    return summary


if __name__ == "__main__":
    main()
