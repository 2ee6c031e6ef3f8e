"""How much of the body's motion the stacked DMC frames keep: each frame in its own origin or all in one.

``python benchmarks/dmc_frame_motion.py --task cheetah-run --steps 50 [--seed 0]``

Runs a random policy on the task's point-cloud env with 2 stacked frames, once with every frame in its own
camera's origin (``stack_origin="each"``, the paper's code) and once in the newest frame's
(``stack_origin="newest"``). Per step it takes the mean x of the agent group's points in the older and the
newer frame, and correlates that displacement with the torso's x-velocity (the physics' ``torso`` subtree
linear velocity). Issue 45 measured -0.26 (each) and +0.47 (world coordinates) on cheetah over 50 steps.

Paper: https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

import argparse

import numpy as np


def displacement_velocity(
    task: str, steps: int, seed: int, stack_origin: str
) -> tuple[np.ndarray, np.ndarray]:
    """Per step, the agent points' mean-x displacement between the two stacked frames and the torso's
    x-velocity."""
    from sb3_pointcloud.common.wrappers import PointCloudObservation
    from sb3_pointcloud.envs.dmc import make_dmc

    domain, name = task.split("-", 1)
    env = make_dmc(domain, name, frame_stack=2, stack_origin=stack_origin)
    observation = env
    while not isinstance(observation, PointCloudObservation):
        observation = observation.env  # type: ignore[assignment]
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    agent = observation.last_cloud.group_names.index("agent")  # type: ignore[union-attr]
    groups = observation.last_cloud.groups  # type: ignore[union-attr]
    physics = env.unwrapped._env.physics  # type: ignore[attr-defined]
    displacements, velocities = [], []
    for _ in range(steps):
        obs, *_ = env.step(env.action_space.sample())
        older, newer = obs.reshape(2, -1, obs.shape[1])[..., 0]
        new_groups = observation.last_cloud.groups  # type: ignore[union-attr]
        displacements.append(newer[new_groups == agent].mean() - older[groups == agent].mean())
        velocities.append(float(physics.named.data.subtree_linvel["torso"][0]))
        groups = new_groups
    env.close()
    return np.array(displacements), np.array(velocities)


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="cheetah-run", help="a DMC task with a torso, domain-task")
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    out = {}
    for origin in ("each", "newest"):
        displacement, velocity = displacement_velocity(args.task, args.steps, args.seed, origin)
        out[origin] = float(np.corrcoef(displacement, velocity)[0, 1])
        print(
            f"{args.task}, stack_origin={origin!r}: corr(agent points' mean-x displacement, torso "
            f"x-velocity) = {out[origin]:+.2f} over {args.steps} random-policy steps"
        )
    return out


if __name__ == "__main__":
    main()
