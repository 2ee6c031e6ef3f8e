"""Point-count statistics of a point-cloud env: how many points each group has *before* sampling.

They show whether the per-group targets fit the scene (a group far below its target is padded by
repeats). On a DMC task, ``--by-geom`` shows what the agent group is made of: the share of its points on
each MuJoCo geom (from a segmentation render of the same camera), e.g. reacher's arena walls. Usage::

    python -m sb3_pointcloud.envs.stats --env sb3_pointcloud/dmc-cheetah-run-v0 --episodes 2 --steps 100
    python -m sb3_pointcloud.envs.stats --env sb3_pointcloud/dmc-reacher-easy-v0 --by-geom
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_pointcloud.envs.ids import ARENA_CROPS


@dataclass
class GroupStats:
    """Per-frame point counts of one group before sampling."""

    name: str
    target: int | None
    mean: float
    std: float
    min: int
    max: int


def _targets(env: gym.Env) -> dict[str, int]:
    try:
        processor = env.get_wrapper_attr("processor")
    except AttributeError:
        return {}
    return dict(processor.sampler.targets)


def point_statistics(
    env_id: str,
    episodes: int = 2,
    steps: int | None = None,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, GroupStats]:
    """Mean ± std over the frames of random-policy episodes of each group's point count before sampling.

    :param env_id: a registered point-cloud env id (``obs_mode="pointcloud"`` is passed to it).
    :param episodes: episodes to run.
    :param steps: at most this many steps per episode (``None``: whole episodes).
    :param seed: seed of the first episode (and of the random actions).
    :param env_kwargs: extra keyword arguments for ``gym.make``.
    :return: per group name, its statistics (frames of resets and of every step count).
    """
    from sb3_pointcloud.envs import register_envs

    register_envs()
    env = gym.make(env_id, **{"obs_mode": "pointcloud", **(env_kwargs or {})})
    env.action_space.seed(seed)
    counts: list[dict[str, int]] = []
    try:
        for episode in range(episodes):
            _, info = env.reset(seed=seed + episode)
            counts.append(info["point_cloud"]["counts"])
            step = 0
            while steps is None or step < steps:
                _, _, terminated, truncated, info = env.step(env.action_space.sample())
                counts.append(info["point_cloud"]["counts"])
                step += 1
                if terminated or truncated:
                    break
        targets = _targets(env)
    finally:
        env.close()
    names = list(dict.fromkeys([*targets, *(name for c in counts for name in c)]))
    result = {}
    for name in names:
        values = np.array([c.get(name, 0) for c in counts])
        result[name] = GroupStats(
            name,
            targets.get(name),
            float(values.mean()),
            float(values.std()),
            int(values.min()),
            int(values.max()),
        )
    return result


#: What :func:`agent_geom_shares` calls pixels of no geom (dm_control's tendons: ball_in_cup's string)
NO_GEOM = "(no geom)"


#: Frames :func:`agent_geom_shares` looks at by default (and ``--by-geom``)
GEOM_SHARE_FRAMES = 20


def agent_geom_shares(
    env_id: str, frames: int = GEOM_SHARE_FRAMES, seed: int = 0, env_kwargs: dict[str, Any] | None = None
) -> dict[str, float]:
    """Share of a DMC point-cloud env's ``agent`` points (before sampling) on each MuJoCo geom, over the
    frames of random-policy steps, largest first: the ground split calls everything above the floor the
    agent, static scenery included.

    :param env_id: a registered DMC env id (``sb3_pointcloud/dmc-<domain>-<task>-v0``).
    :param frames: frames (one reset, then random-action steps).
    :param seed: seed of the reset and of the actions.
    :param env_kwargs: extra keyword arguments for ``gym.make`` (e.g. ``crop``).
    """
    from sb3_pointcloud.envs import register_envs
    from sb3_pointcloud.envs.dmc import DMCEnv
    from sb3_pointcloud.envs.rendering import MujocoCamera

    register_envs()
    env = gym.make(env_id, **{"obs_mode": "pointcloud", "frame_stack": 1, **(env_kwargs or {})})
    base = env.unwrapped
    if not isinstance(base, DMCEnv):
        env.close()
        raise ValueError(f"agent_geom_shares needs a DMC env (sb3_pointcloud/dmc-*), got {env_id}")
    processor = env.get_wrapper_attr("processor")
    model = base.physics.model
    camera = MujocoCamera(
        model.ptr, base.camera_id, base.image_size, base.image_size, segmentation=True, shadow_size=256
    )
    env.action_space.seed(seed)
    totals: dict[str, int] = {}
    try:
        env.reset(seed=seed)
        for frame in range(frames):
            if frame:
                env.step(env.action_space.sample())
            cloud = processor.filter([camera.render(base.physics.data.ptr)])
            ids = cloud.segmentation[cloud.groups == cloud.group_id("agent")]
            for geom, count in zip(*np.unique(ids, return_counts=True), strict=True):
                name = (model.id2name(int(geom), "geom") or f"geom {geom}") if geom >= 0 else NO_GEOM
                totals[name] = totals.get(name, 0) + int(count)
    finally:
        camera.close()
        env.close()
    total = max(sum(totals.values()), 1)
    return {name: count / total for name, count in sorted(totals.items(), key=lambda kv: -kv[1])}


def format_table(stats: dict[str, GroupStats]) -> str:
    """A plain-text table of :func:`point_statistics` results."""
    lines = [f"{'group':<10} {'target':>6} {'mean':>9} {'std':>8} {'min':>6} {'max':>6}"]
    for s in stats.values():
        target = "-" if s.target is None else str(s.target)
        lines.append(f"{s.name:<10} {target:>6} {s.mean:>9.1f} {s.std:>8.1f} {s.min:>6d} {s.max:>6d}")
    return "\n".join(lines)


def parse_crop(text: str, parser: argparse.ArgumentParser) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``--crop``: a name of :data:`~sb3_pointcloud.envs.ids.ARENA_CROPS` or six comma-separated numbers."""
    if text in ARENA_CROPS:
        return ARENA_CROPS[text]
    try:
        numbers = [float(x) for x in text.split(",")]
    except ValueError:
        numbers = []
    if len(numbers) != 6:
        parser.error(f"--crop {text!r}: not one of {sorted(ARENA_CROPS)} nor six comma-separated numbers")
    return tuple(numbers[:3]), tuple(numbers[3:])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description="Per-group point counts (before sampling) of a point-cloud env"
    )
    parser.add_argument("--env", required=True, help="env id, e.g. sb3_pointcloud/dmc-cheetah-run-v0")
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--steps", type=int, default=None, help="max steps per episode (default: whole)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--by-geom",
        action="store_true",
        help=f"DMC: the agent points' share on each geom ({GEOM_SHARE_FRAMES} frames)",
    )
    parser.add_argument(
        "--crop",
        default=None,
        help=f"DMC: a world box cut before the ground split, a name of ARENA_CROPS "
        f"({', '.join(ARENA_CROPS)}) or six numbers, --crop=low_x,low_y,low_z,high_x,high_y,high_z",
    )
    args = parser.parse_args(argv)
    env_kwargs = {} if args.crop is None else {"crop": parse_crop(args.crop, parser)}
    if args.by_geom:
        shares = agent_geom_shares(args.env, seed=args.seed, env_kwargs=env_kwargs)
        print(f"{args.env}: agent points (before sampling) by geom, {GEOM_SHARE_FRAMES} random-policy frames")
        print("\n".join(f"{name:<24} {100 * share:5.1f}%" for name, share in shares.items()))
        return
    stats = point_statistics(args.env, args.episodes, args.steps, args.seed, env_kwargs)
    print(f"{args.env}: {args.episodes} random-policy episodes, counts per frame before sampling")
    print(format_table(stats))


if __name__ == "__main__":
    main()
