"""Agent steps per second of the PlaNet-100k agents, and where the time of a step goes.

``python benchmarks/planet100k_speed.py --task cheetah-run --steps 500``

Each agent of the ``planet-100k`` experiment (its CPU sizes: batch 32, K = M = 1, 256 x 256 heads, PointNet
[32, 64, 128], 3 frames) acts ``--warmup`` steps (warm-up, not timed), takes ``--warm-updates`` steps with
updates (not timed: the first updates compile PointNet's passes), then ``--steps`` agent steps of one env
step plus one gradient update each, as in training, in this process with ``--threads`` torch threads. It
prints, as soon as each agent is measured, the agent steps per second and their split, in ms per step:

- ``render``: the camera pass (``render_camera_frames``: MuJoCo's render and the depth / segmentation read);
- ``points``: the post-processing to the fixed-size cloud (lift, clip, ground split, sampling) or, for the
  CNN, the image conversion;
- ``policy``: choosing the action (``predict``: obs to tensor, encoder, actor);
- ``update``: one DrQ update (``train``: replay sampling, critic, actor and temperature steps, target update);
- ``other``: the rest: physics, frame stacking, the replay ``add``, SB3's per-step Python;
- ``cpu``: the process's CPU time per step (with one thread, about the wall time unless it was preempted:
  the steadier figure beside another run).

The issue's conditions are one thread with another run on the other core (``--threads 1`` beside a
running experiment).

Paper: https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

import argparse
import functools
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_pointcloud.envs import dmc
from sb3_pointcloud.experiments.__main__ import select_agents
from sb3_pointcloud.experiments.configs import apply_overrides, get_experiment, parse_assignments
from sb3_pointcloud.experiments.hyperparams import agent_hyperparams
from sb3_pointcloud.experiments.runner import get_algo
from sb3_pointcloud.registry import make_env

PARTS = ("render", "points", "policy", "update")
_FRAME_TO_IMAGE = dmc.frame_to_image


class Timers:
    """Accumulated seconds per part, counted only while ``on``."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.on = False

    def wrap(self, part: str, fn: Callable) -> Callable:
        @functools.wraps(fn)
        def timed(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                if self.on:
                    self.seconds[part] += time.perf_counter() - start

        return timed


class _TimedProcessor:
    """A processor whose calls are timed (``__call__`` cannot be patched on an instance)."""

    def __init__(self, processor: Any, timers: Timers):
        self._processor, self._call = processor, timers.wrap("points", processor.__call__)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self._call(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._processor, name)


def instrument(env: gym.Env, timers: Timers) -> None:
    """Time the render and the post-processing (clouds) or image conversion (images) of a DMC env."""
    wrapper: Any = env
    while isinstance(wrapper, gym.Wrapper):
        if "_render_frames" in vars(wrapper):  # PointCloudObservation: render, then the processor
            wrapper._render_frames = timers.wrap("render", wrapper._render_frames)
            wrapper.processor = _TimedProcessor(wrapper.processor, timers)
        wrapper = wrapper.env
    if getattr(wrapper, "obs_mode", None) in ("rgb", "rgbd"):  # DMCEnv renders its own images
        wrapper.render_camera_frames = timers.wrap("render", wrapper.render_camera_frames)
        dmc.frame_to_image = timers.wrap("points", _FRAME_TO_IMAGE)


class _StartClock(BaseCallback):
    """Turns the timers on (and notes the time) at the end of the warm-up."""

    def __init__(self, timers: Timers, warmup: int):
        super().__init__()
        self.timers, self.warmup, self.start, self.cpu_start = timers, warmup, 0.0, 0.0

    def _on_step(self) -> bool:
        if self.num_timesteps == self.warmup:
            self.timers.on, self.start, self.cpu_start = True, time.perf_counter(), time.process_time()
        return True


def measure(agent: Any, warmup: int, steps: int, device: str, warm_updates: int = 20) -> dict[str, float]:
    """Steps per second and the ms per step of each part, for ``steps`` steps after ``warmup`` acting steps
    and ``warm_updates`` untimed steps with updates (the first updates compile PointNet's passes and check
    them against the eager ones: seconds that a 25k-step run pays once). ``cpu`` is the process's CPU time
    per step: above the wall time with several threads; near it with one, unless the process was
    preempted (then the wall time is the noisier figure)."""
    hp, settings, _ = agent_hyperparams(agent)
    hp["learning_starts"] = warmup
    env = make_env(agent.env_id, settings["env_kwargs"], settings["env_wrapper"])
    timers = Timers()
    instrument(env, timers)
    policy = hp.pop("policy")
    model = get_algo(agent.algo)(policy, env, seed=0, device=device, verbose=0, **hp)
    model.predict = timers.wrap("policy", model.predict)  # type: ignore[method-assign]
    model.train = timers.wrap("update", model.train)  # type: ignore[method-assign]
    clock = _StartClock(timers, warmup + warm_updates)
    model.learn(warmup + warm_updates + steps, callback=clock)
    wall, cpu = time.perf_counter() - clock.start, time.process_time() - clock.cpu_start
    env.close()
    dmc.frame_to_image = _FRAME_TO_IMAGE
    ms = {part: 1e3 * timers.seconds[part] / steps for part in PARTS}
    ms["other"] = 1e3 * wall / steps - sum(ms.values())
    return {"steps_per_s": steps / wall, **ms, "cpu": 1e3 * cpu / steps}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--task", default="cheetah-run", help="a PlaNet task, e.g. cheetah-run")
    parser.add_argument("--agents", default=None, help="comma-separated agents (default: the three)")
    parser.add_argument("--warmup", type=int, default=100, help="untimed acting steps (learning_starts)")
    parser.add_argument(
        "--warm-updates", type=int, default=20, help="untimed steps with updates after --warmup (compiles)"
    )
    parser.add_argument("--steps", type=int, default=500, help="timed steps, each with one update")
    parser.add_argument("--hp", nargs="*", default=[], help="KEY=VALUE overrides for every agent")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    th.set_num_threads(args.threads)
    exp = apply_overrides(get_experiment("planet-100k"), parse_assignments(args.hp))
    try:
        agents = select_agents(exp, args.task, args.agents)  # the experiment's own --tasks / --agents rules
    except ValueError as error:
        parser.error(str(error))
    print(
        f"{args.task}, {args.steps} steps after {args.warmup} + {args.warm_updates}, "
        f"{args.threads} thread(s), ms per agent step:"
    )
    columns = (*PARTS, "other", "cpu")
    print(f"{'agent':<44} {'steps/s':>8} " + " ".join(f"{p:>7}" for p in columns), flush=True)
    for agent in agents:
        r = measure(agent, args.warmup, args.steps, args.device, args.warm_updates)
        parts = " ".join(f"{r[p]:7.1f}" for p in columns)
        print(f"{agent.label:<44} {r['steps_per_s']:8.2f} {parts}", flush=True)


if __name__ == "__main__":
    main()
