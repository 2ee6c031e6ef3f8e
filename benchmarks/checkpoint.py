"""What a checkpoint of a DMC point-cloud run costs: write time, size on disk, and its share of the run.

``python benchmarks/checkpoint.py --task cheetah-run --transitions 25000 [--real 1000] [--out DIR]``

Builds the PlaNet-100k agent of the task (DrQ PointNet one-hot, 3 frames, the CPU sizes) on its point-cloud
env wrapped for exact resume, fills its replay buffer with ``--transitions`` transitions (``--real`` real
random-policy steps of the env, added again in order until the buffer holds them all: the compact buffer
stores them as it would in a run), then writes three checkpoints (:class:`RunCheckpoint.save`: model,
optimizers, replay buffer, RNG and env states, atomically) and reports the median write time and the size on
disk. The run's wall time is estimated from the median of a DrQ update and of an env step measured here; at
the default period (a tenth of the budget) a run writes 10 checkpoints, each counted here at the full
buffer's cost (an upper bound: the buffer grows through the run). Issue 46's goals: <= 5 s and <= 400 MB per
checkpoint of a 25k-transition DMC run, <= 2% of the run's wall time.

Paper: https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

GOAL_SECONDS, GOAL_MB, GOAL_SHARE = 5.0, 400.0, 0.02


def planet_agent(task: str) -> Any:
    from sb3_pointcloud.experiments.configs import EXPERIMENTS

    label = f"{task} DrQ PointNet one-hot 3 frames"
    agents = [a for a in EXPERIMENTS["planet-100k"].agents if a.label == label]
    if not agents:
        raise SystemExit(f"no PlaNet-100k agent {label!r}")
    return agents[0]


def folder_mb(path: Path) -> float:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) / 2**20


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="cheetah-run", help="a PlaNet task, domain-task")
    parser.add_argument("--transitions", type=int, default=25_000, help="replay buffer transitions")
    parser.add_argument("--real", type=int, default=1000, help="real env steps, added again in order")
    parser.add_argument("--updates", type=int, default=20, help="DrQ updates timed for the run's wall time")
    parser.add_argument(
        "--out", type=Path, default=None, help="where the checkpoints go (default: a temp dir)"
    )
    args = parser.parse_args(argv)

    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.monitor import Monitor

    from sb3_pointcloud.common.checkpoints import ResumableEnv, RunCheckpoint
    from sb3_pointcloud.drq import DrQ
    from sb3_pointcloud.experiments.hyperparams import agent_hyperparams
    from sb3_pointcloud.registry import make_env

    th.set_num_threads(1)
    agent = planet_agent(args.task)
    hp, settings, _ = agent_hyperparams(agent)
    hp["buffer_size"] = max(hp.get("buffer_size", 0), args.transitions)
    policy = hp.pop("policy")
    env = ResumableEnv(Monitor(make_env(agent.env_id, settings["env_kwargs"], settings["env_wrapper"])))
    model = DrQ(policy, env, seed=0, verbose=0, **hp)
    buffer = model.replay_buffer

    # real random-policy steps, stored as SB3 stores them (the next obs of a done step is its terminal obs)
    steps: list[tuple[Any, ...]] = []
    obs, _ = env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(min(args.real, args.transitions)):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        steps.append((obs, next_obs, action, reward, terminated or truncated))
        obs = env.reset()[0] if terminated or truncated else next_obs
    env_step_s = (time.perf_counter() - start) / len(steps)

    def batch(o: Any) -> Any:
        return {k: v[None] for k, v in o.items()} if isinstance(o, dict) else o[None]

    for i in range(args.transitions):
        o, o2, a, r, d = steps[i % len(steps)]
        buffer.add(batch(o), batch(o2), a[None], np.array([r]), np.array([d]), [{"TimeLimit.truncated": d}])
    model.num_timesteps = args.transitions
    model._last_obs = model.get_env().reset()  # an episode start, as at a checkpoint

    model.set_logger(Logger(folder=None, output_formats=[]))
    update_s = []
    for _ in range(args.updates):
        t = time.perf_counter()
        model.train(gradient_steps=1, batch_size=model.batch_size)
        update_s.append(time.perf_counter() - t)
    step_s = statistics.median(update_s) + env_step_s  # one env step and one update per agent step

    out = Path(args.out or tempfile.mkdtemp(prefix="checkpoint_bench_"))
    checkpoint = RunCheckpoint(out, {"benchmark": args.task}, keep=1)
    save_s, size_mb = [], 0.0
    for _ in range(3):
        t = time.perf_counter()
        folder = checkpoint.save(model)
        save_s.append(time.perf_counter() - t)
        size_mb = folder_mb(folder)
    seconds = statistics.median(save_s)
    share = 10 * seconds / (args.transitions * step_s)
    figures = dict(
        save_s=seconds,
        size_mb=size_mb,
        buffer_mb=(folder / "replay_buffer.pkl").stat().st_size / 2**20,
        update_s=statistics.median(update_s),
        env_step_s=env_step_s,
        run_hours=args.transitions * step_s / 3600,
        share=share,
    )
    print(
        f"{args.task}, {args.transitions} transitions ({len(steps)} real, repeated): checkpoint write "
        f"{seconds:.2f} s (median of 3: {', '.join(f'{s:.2f}' for s in save_s)}), {size_mb:.0f} MB on disk "
        f"(replay buffer {figures['buffer_mb']:.0f} MB)"
    )
    update_ms, env_ms = figures["update_s"] * 1e3, env_step_s * 1e3
    print(
        f"run: {args.transitions} steps x ({update_ms:.0f} ms update + {env_ms:.0f} ms env step) = "
        f"{figures['run_hours']:.2f} h; 10 checkpoints at the full buffer's cost: {100 * share:.2f}% of it"
    )
    met = seconds <= GOAL_SECONDS and size_mb <= GOAL_MB and share <= GOAL_SHARE
    print(
        f"goals (<= {GOAL_SECONDS:.0f} s, <= {GOAL_MB:.0f} MB, <= {100 * GOAL_SHARE:.0f}%): "
        f"{'met' if met else 'NOT met'}"
    )
    if args.out is None:
        shutil.rmtree(out, ignore_errors=True)
    return figures


if __name__ == "__main__":
    main()
