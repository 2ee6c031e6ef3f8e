"""Env step cost: what a point-cloud step costs beyond its physics and one render.

Default report, per DMC PlaNet task, measured in the same run and interleaved step by step (so a busy
machine slows all three alike), medians over ``--steps`` agent steps:

- ``state``: one agent step in ``state`` mode (physics of ``action_repeat`` simulator steps);
- ``render``: one bare RGB + depth pass of the same camera (``mjv_updateScene``, ``mjr_render``,
  ``mjr_readPixels`` of both buffers, nothing else) with the env camera's own scene flags, shadow-map
  size and image size, i.e. the image the agent sees;
- ``pointcloud``: one agent step in ``pointcloud`` mode (physics, the render, depth linearisation, lift,
  clip, ground split, sampling, frame stacking, the Gymnasium wrappers);
- ``ratio = pointcloud / (state + render)``; the goal is <= 1.3.

``--throughput`` prints the older table instead: steps/s of every env and observation mode and the
share of each step spent rendering and building the cloud.

    OMP_NUM_THREADS=1 python benchmarks/envs.py --steps 100
    OMP_NUM_THREADS=1 python benchmarks/envs.py --tasks cheetah-run walker-walk --steps 200
    OMP_NUM_THREADS=1 python benchmarks/envs.py --throughput --envs sb3_pointcloud/Reacher3D-v0
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from sb3_pointcloud.envs import dmc_env_id, env_ids, register_envs
from sb3_pointcloud.envs.obs_modes import OBS_MODES
from sb3_pointcloud.envs.rendering import MujocoCamera, ensure_headless_gl

GOAL_RATIO = 1.3


class BareRender:
    """One RGB + depth render pass of a :class:`MujocoCamera`'s camera and nothing else: the floor that a
    point-cloud step's render is compared with.

    It has its own GL context and scene, with the camera's scene flags (shadows, reflections, skybox);
    the model (shadow-map size, no MSAA) is shared, so the image is the one the env renders.

    :param camera: the env's camera (rendered at least once, so the model's settings are applied).
    """

    def __init__(self, camera: MujocoCamera):
        ensure_headless_gl()
        import mujoco

        self._mj = mujoco
        self.model = camera.model
        self._gl = mujoco.GLContext(camera.width, camera.height)
        self._gl.make_current()
        self._context = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._context.readDepthMap = camera._context.readDepthMap  # the same depth encoding
        self._scene = mujoco.MjvScene(self.model, maxgeom=camera._scene.maxgeom)
        self._scene.flags[:] = camera._scene.flags
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = camera.camera_id
        self._rect = mujoco.MjrRect(0, 0, camera.width, camera.height)
        self._rgb = np.empty((camera.height, camera.width, 3), dtype=np.uint8)
        self._depth = np.empty((camera.height, camera.width), dtype=np.float32)

    def __call__(self, data: Any) -> float:
        """Render ``data``'s state; return the wall time of the pass in seconds."""
        mj = self._mj
        start = time.perf_counter()
        self._gl.make_current()
        mj.mjv_updateScene(
            self.model, data, self._option, None, self._camera, mj.mjtCatBit.mjCAT_ALL, self._scene
        )
        mj.mjr_render(self._rect, self._scene, self._context)
        mj.mjr_readPixels(self._rgb, self._depth, self._rect, self._context)
        return time.perf_counter() - start

    def close(self) -> None:
        self._gl.make_current()
        self._context.free()
        self._gl.free()


def _timed_step(env: gym.Env) -> float:
    start = time.perf_counter()
    _, _, terminated, truncated, _ = env.step(env.action_space.sample())
    seconds = time.perf_counter() - start
    if terminated or truncated:
        env.reset()
    return seconds


def step_cost(
    domain: str, task: str, steps: int, frame_stack: int = 3, seed: int = 0, **env_kwargs: Any
) -> dict[str, float]:
    """Median seconds of a state step, a bare render and a point-cloud step of one DMC task, interleaved.

    :param domain: dm_control domain.
    :param task: task of the domain.
    :param steps: agent steps measured per mode (after 5 warm-up steps).
    :param frame_stack: point-cloud frames stacked (the paper's DMC setting: 3).
    :param seed: env and action seed.
    :param env_kwargs: passed to both envs (e.g. ``shadow_size``).
    """
    state_env = gym.make(dmc_env_id(domain, task), obs_mode="state", **env_kwargs)
    cloud_env = gym.make(
        dmc_env_id(domain, task), obs_mode="pointcloud", frame_stack=frame_stack, **env_kwargs
    )
    for env in (state_env, cloud_env):
        env.reset(seed=seed)
        env.action_space.seed(seed)
    for _ in range(5):  # warm-up: GL context, ray cache, shader compilation
        _timed_step(state_env), _timed_step(cloud_env)
    dmc_env: Any = cloud_env.unwrapped
    camera, data = dmc_env.camera, dmc_env.physics.data.ptr
    bare = BareRender(camera)
    bare(data)
    times: dict[str, list[float]] = {"state": [], "render": [], "pointcloud": []}
    for _ in tqdm(range(steps), desc=f"{domain}-{task}", leave=False):
        times["state"].append(_timed_step(state_env))
        times["pointcloud"].append(_timed_step(cloud_env))
        times["render"].append(bare(data))  # the state the point-cloud env has just rendered
    bare.close()
    state_env.close()
    cloud_env.close()
    median = {key: float(np.median(values)) for key, values in times.items()}
    median["ratio"] = median["pointcloud"] / (median["state"] + median["render"])
    return median


def print_step_costs(tasks: list[str], steps: int, frame_stack: int, **env_kwargs: Any) -> None:
    settings = "".join(f", {key}={value}" for key, value in env_kwargs.items())
    print(f"DMC step cost, median of {steps} interleaved steps, {frame_stack} stacked clouds{settings}")
    header = f"{'task':<20} {'state ms':>9} {'render ms':>10} {'pointcloud ms':>14} {'ratio':>6}"
    print(f"{header}  goal <= {GOAL_RATIO}")
    for name in tasks:
        domain, task = name.split("-", 1)
        r = step_cost(domain, task, steps, frame_stack, **env_kwargs)
        verdict = "met" if r["ratio"] <= GOAL_RATIO else "MISSED"
        print(
            f"{name:<20} {1e3 * r['state']:>9.2f} {1e3 * r['render']:>10.2f} {1e3 * r['pointcloud']:>14.2f} "
            f"{r['ratio']:>6.2f}  {verdict}",
            flush=True,
        )


class _TimedProcessor:
    """Forwards to a PointCloudProcessor and accumulates the wall time of its calls."""

    def __init__(self, processor):
        self.processor = processor
        self.seconds = 0.0

    def __call__(self, frames, rng):
        start = time.perf_counter()
        out = self.processor(frames, rng)
        self.seconds += time.perf_counter() - start
        return out

    def __getattr__(self, name):
        return getattr(self.processor, name)


def _point_cloud_wrapper(env: gym.Env):
    while isinstance(env, gym.Wrapper):
        if hasattr(env, "processor"):
            return env
        env = env.env
    return None


def throughput(env_id: str, obs_mode: str, steps: int, seed: int = 0) -> dict[str, float]:
    """Agent steps/s of one env and mode, and the shares of rendering and cloud building."""
    env = gym.make(env_id, obs_mode=obs_mode)
    env.action_space.seed(seed)
    wrapper = _point_cloud_wrapper(env)
    timed = None
    if wrapper is not None:
        timed = wrapper.processor = _TimedProcessor(wrapper.processor)
    camera = env.get_wrapper_attr("camera")
    env.reset(seed=seed)
    env.step(env.action_space.sample())  # warm-up: GL context, caches
    env.reset(seed=seed)
    render0, cloud0 = camera.render_seconds, timed.seconds if timed else 0.0
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    total = time.perf_counter() - start
    render = camera.render_seconds - render0
    cloud = (timed.seconds if timed else 0.0) - cloud0
    repeat = getattr(env.unwrapped, "action_repeat", 1)
    env.close()
    return {
        "steps_per_s": steps / total,
        "sim_steps_per_s": steps * repeat / total,
        "ms_per_step": 1e3 * total / steps,
        "render_share": render / total,
        "cloud_share": cloud / total,
    }


def print_throughput(envs: list[str], modes: list[str], steps: int) -> None:
    header = f"{'env':<42} {'mode':<10} {'steps/s':>8} {'sim/s':>8} {'ms/step':>8}"
    print(f"{header} {'render':>7} {'cloud':>6} {'other':>6}")
    for env_id in envs:
        for mode in modes:
            r = throughput(env_id, mode, steps)
            other = 1.0 - r["render_share"] - r["cloud_share"]
            print(
                f"{env_id:<42} {mode:<10} {r['steps_per_s']:>8.1f} {r['sim_steps_per_s']:>8.0f} "
                f"{r['ms_per_step']:>8.2f} {r['render_share']:>7.0%} {r['cloud_share']:>6.0%} {other:>6.0%}",
                flush=True,
            )


def main() -> None:
    from sb3_pointcloud.envs.dmc import PLANET_TASKS

    all_tasks = [f"{domain}-{task}" for domain, task in PLANET_TASKS]
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--tasks", nargs="*", default=all_tasks, choices=all_tasks, help="DMC tasks")
    parser.add_argument("--steps", type=int, default=100, help="agent steps measured per task and mode")
    parser.add_argument("--frame-stack", type=int, default=3, help="point-cloud frames (paper: 3)")
    parser.add_argument("--shadow-size", type=int, default=None, help="shadow-map size (default: the env's)")
    parser.add_argument("--throughput", action="store_true", help="steps/s of every env and mode instead")
    parser.add_argument("--envs", nargs="*", default=None, help="--throughput: env ids (default: all)")
    parser.add_argument("--modes", nargs="*", default=list(OBS_MODES), choices=OBS_MODES)
    args = parser.parse_args()
    if args.steps < 1:
        parser.error(f"--steps must be >= 1, got {args.steps}")
    register_envs()
    if args.throughput:
        print_throughput(args.envs or env_ids(), args.modes, args.steps)
    else:
        env_kwargs = {} if args.shadow_size is None else {"shadow_size": args.shadow_size}
        print_step_costs(args.tasks, args.steps, args.frame_stack, **env_kwargs)


if __name__ == "__main__":
    main()
