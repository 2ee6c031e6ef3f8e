"""How close a policy that is *not learned* gets from the very point clouds the 3D Reacher agents see.

``python benchmarks/geometric_floor.py --episodes 1000 [--image-size 42] [--num-points 128]``

For each frame of an observation it splits the cloud by colour (red agent sphere, green target sphere),
fits a sphere to each colour's distinct points by linear least squares (``|p|^2 = 2 c.p + r^2 - |c|^2``;
the centroid where the fit is ill-posed: fewer than 4 distinct points, or a radius outside the env's
range), extrapolates the target's centres at constant velocity to the goal (1 frame: zero velocity;
2 frames: ``t1 + (t1 - t0)``; 3 frames: ``t2 + (t2 - t0) / 2``) and moves the agent onto it. Its mean
distance on Reacher3D and MovingReacher3D, at the ``temporal`` experiment's camera (42 x 42) and 128 points
per frame, is what the observation allows: a floor set by the clouds, not by an encoder or by RL. Episodes
in which one sphere hides the other entirely (no point of a colour in some frame) are counted and skipped.

Paper: https://arxiv.org/abs/2306.06799 (Sec. 3.1, the 3D Reacher)
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

import gymnasium as gym
import numpy as np

import sb3_pointcloud  # noqa: F401  (registers the envs)
from sb3_pointcloud.envs.ids import MOVING_REACHER3D_ID, REACHER3D_ID
from sb3_pointcloud.pointcloud.layout import default_layout

#: (label, env id, frames) of the rows, as in the ``temporal`` experiment
TASKS = (
    ("Reacher3D, 1 frame", REACHER3D_ID, 1),
    ("MovingReacher3D, 1 frame", MOVING_REACHER3D_ID, 1),
    ("MovingReacher3D, 2 frames", MOVING_REACHER3D_ID, 2),
    ("MovingReacher3D, 3 frames", MOVING_REACHER3D_ID, 3),
)


def fit_sphere(points: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Least-squares centre and radius of a sphere through ``(n, 3)`` points, ``None`` with fewer than 4
    distinct points or a degenerate fit."""
    p = np.unique(points.astype(np.float64), axis=0)
    if len(p) < 4:
        return None
    design = np.c_[2.0 * p, np.ones(len(p))]
    solution, _, rank, _ = np.linalg.lstsq(design, (p**2).sum(axis=1), rcond=None)
    centre = solution[:3]
    squared_radius = solution[3] + centre @ centre
    if rank < 4 or squared_radius <= 0:
        return None
    return centre, float(np.sqrt(squared_radius))


def sphere_centre(points: np.ndarray, radius_range: tuple[float, float]) -> tuple[np.ndarray, bool]:
    """The fitted centre of one sphere's points and whether the fit was used (else their centroid; NaN
    without points)."""
    if len(points) == 0:
        return np.full(3, np.nan), False
    fit = fit_sphere(points)
    low, high = radius_range
    if fit is not None and 0.8 * low <= fit[1] <= 1.1 * high:
        return fit[0], True
    return points.mean(axis=0), False


def goal_estimate(target_centres: list[np.ndarray]) -> np.ndarray:
    """Where the target will be one frame after the last, at constant velocity: the mean velocity between
    the first and the last frame (the least-squares slope for the env's at most 3 frames)."""
    if len(target_centres) == 1:
        return target_centres[0]
    velocity = (target_centres[-1] - target_centres[0]) / (len(target_centres) - 1)
    return target_centres[-1] + velocity


def geometric_action(obs: np.ndarray, env: gym.Env) -> tuple[np.ndarray | None, list[bool]]:
    """The action that moves the agent's fitted centre onto the extrapolated target, and which fits were
    used; ``None`` when a sphere is hidden in some frame."""
    layout = default_layout(env.observation_space)
    frames = obs.reshape(layout.frame_stack, layout.points_per_frame, -1)
    is_agent = frames[..., layout.index("r")] > frames[..., layout.index("g")]  # red agent, green target
    radius_range = env.get_wrapper_attr("radius_range")
    targets, fitted = [], []
    for frame, agent_points in zip(frames, is_agent, strict=True):
        target, used = sphere_centre(frame[~agent_points, :3], radius_range)
        targets.append(target)
        fitted.append(used)
    agent, used = sphere_centre(frames[-1][is_agent[-1], :3], radius_range)
    fitted.append(used)
    offset = goal_estimate(targets) - agent
    if np.isnan(offset).any():
        return None, fitted
    return np.clip(offset / env.get_wrapper_attr("action_scale"), -1.0, 1.0), fitted


def evaluate(
    env_id: str, frames: int, episodes: int, image_size: int, num_points: int, seed: int = 0
) -> dict:
    """Mean / median / 90th-percentile final distance of the geometric policy over ``episodes``."""
    kwargs: dict[str, Any] = {"obs_mode": "pointcloud", "image_size": image_size, "num_points": num_points}
    if env_id == MOVING_REACHER3D_ID:
        kwargs["frame_stack"] = frames
    env = gym.make(env_id, **kwargs)
    distances, fitted, hidden = [], [], 0
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        action, used = geometric_action(obs, env)
        fitted += used
        if action is None:
            hidden += 1
            continue
        distances.append(env.step(action)[4]["distance"])
    env.close()
    if not distances:
        raise RuntimeError(f"{env_id}: a sphere was hidden in all {episodes} episodes")
    return {
        "mean": statistics.fmean(distances),
        "median": statistics.median(distances),
        "p90": float(np.percentile(distances, 90)),
        "fitted": statistics.fmean(fitted),
        "hidden": hidden,
        "episodes": episodes,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--image-size", type=int, default=42, help="the temporal experiment's camera: 42")
    parser.add_argument("--num-points", type=int, default=128, help="points per frame")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    args = parser.parse_args(argv)
    print(
        f"geometric policy (sphere fits, constant velocity): {args.image_size} x {args.image_size} px, "
        f"{args.num_points} points per frame, {args.episodes} episodes per task"
    )
    columns = (
        "task",
        "mean distance (m)",
        "median (m)",
        "90th percentile (m)",
        "fits used",
        "hidden",
        "wall (s)",
    )
    print("| " + " | ".join(columns) + " |")
    print("|---|---|---|---|---|---|---|")
    for label, env_id, frames in TASKS:
        start = time.perf_counter()
        row = evaluate(env_id, frames, args.episodes, args.image_size, args.num_points, args.seed)
        print(
            f"| {label} | {row['mean']:.3f} | {row['median']:.3f} | {row['p90']:.3f} | {row['fitted']:.2f} "
            f"| {row['hidden']} | {time.perf_counter() - start:.1f} |"
        )


if __name__ == "__main__":
    main()
