"""Time one gradient step of DrQ-PointNet, DrQ-SparseConv and SB3 SAC-CnnPolicy, and a PointNet roofline.

Paper: "On the Efficacy of 3D Point Cloud Reinforcement Learning", https://arxiv.org/abs/2306.06799

Defaults follow the paper (batch 256, K = M = 2) with 1024-point xyz+rgb clouds and 84x84x9 images
(3 stacked RGB frames). DrQ-PointNet is timed in fp32 and with its encoder in bf16
(``mixed_precision="bf16"``) in the same run, and both again with the no-autograd passes over all points
compiled (``compile_passes=True``: ``torch.compile`` fuses LayerNorm, ReLU, casts and the max-pool; the
first step, which compiles, is reported apart). The roofline is the FLOPs of one DrQ-PointNet step (counted
with ``torch.utils.flop_counter``, forward + backward) divided by the measured rate of a large square
matmul on the same device, in the faster of fp32 and bf16; the ratio "step / roofline" says how far the
step is from matmul-bound (goal: <= 2).
The FLOPs are those of the plain algorithm (``PointNetExtractor(fused_pool=False)``: autograd through the
per-point features of every point, then ``amax``); the default ``fused_pool`` backpropagates only through
the points that win the max-pool and so executes fewer, and the ratio against those is printed too.

Usage::

    python benchmarks/train_step.py                       # paper sizes (slow on CPU)
    python benchmarks/train_step.py --batch-size 32 --steps 3 --skip-sparse   # quick CPU check
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.logger import Logger
from torch.utils.flop_counter import FlopCounterMode

from sb3_pointcloud.drq import DrQ
from sb3_pointcloud.pointcloud.layout import PointCloudBox, PointCloudLayout


class _SpaceEnv(gym.Env):
    """An environment that only declares spaces: the benchmark fills the replay buffer itself."""

    def __init__(self, observation_space: spaces.Space, action_dim: int = 6):
        self.observation_space = observation_space
        self.action_space = spaces.Box(-1, 1, (action_dim,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


def synthetic_cloud(rng: np.random.Generator, n: int) -> np.ndarray:
    """Points on a sphere (an "agent") and a ground patch, in metres, with colours: surface-like density."""
    n_ground = n // 4
    v = rng.normal(size=(n - n_ground, 3))
    body = v / np.linalg.norm(v, axis=1, keepdims=True) * 0.5 + np.array([0.0, 0.0, 0.6])
    ground = np.c_[rng.uniform(-1, 1, (n_ground, 2)), np.zeros(n_ground)]
    xyz = np.concatenate([body, ground])
    return np.c_[xyz, rng.uniform(0, 1, (n, 3))].astype(np.float32)


def fill_buffer(model: BaseAlgorithm, n: int, make_obs) -> None:
    rng = np.random.default_rng(0)
    buffer = model.replay_buffer
    assert buffer is not None
    act_dim = model.action_space.shape[0]  # type: ignore[index]
    for _ in range(n):
        buffer.add(
            make_obs(rng)[None],
            make_obs(rng)[None],
            rng.uniform(-1, 1, (1, act_dim)).astype(np.float32),
            rng.normal(size=1).astype(np.float32),
            np.zeros(1),
            [{}],
        )
    model.set_logger(Logger(folder=None, output_formats=[]))


def sync(device: th.device) -> None:
    if device.type == "cuda":
        th.cuda.synchronize()


def time_steps(model: BaseAlgorithm, batch_size: int, steps: int, warmup: int) -> float:
    """Median seconds of one ``train(gradient_steps=1)`` call (an even step: critic + actor + targets)."""
    times = []
    for i in range(warmup + steps):
        model._n_updates = 0  # DrQ: update actor and targets every timed step
        sync(model.device)
        t = time.perf_counter()
        model.train(gradient_steps=1, batch_size=batch_size)  # type: ignore[attr-defined]
        sync(model.device)
        if i >= warmup:
            times.append(time.perf_counter() - t)
    return statistics.median(times)


def time_interleaved(
    models: Sequence[BaseAlgorithm], batch_size: int, steps: int, warmup: int
) -> list[float]:
    """:func:`time_steps` of several models, one step of each in turn, so that a load that changes during
    the run (a shared machine) slows them alike: the median seconds per step of each."""
    times: list[list[float]] = [[] for _ in models]
    for i in range(warmup + steps):
        for model, model_times in zip(models, times, strict=True):
            seconds = time_steps(model, batch_size, 1, 0)
            if i >= warmup:
                model_times.append(seconds)
    return [statistics.median(t) for t in times]


def step_flops(model: BaseAlgorithm, batch_size: int) -> int:
    model._n_updates = 0
    with FlopCounterMode(display=False) as counter:
        model.train(gradient_steps=1, batch_size=batch_size)  # type: ignore[attr-defined]
    return counter.get_total_flops()


def matmul_rate(device: th.device, n: int = 2048, reps: int = 3, dtype: th.dtype = th.float32) -> float:
    """Measured FLOP/s of an ``n x n`` matmul in ``dtype``."""
    a, b = th.randn(n, n, device=device, dtype=dtype), th.randn(n, n, device=device, dtype=dtype)
    a @ b
    sync(device)
    t = time.perf_counter()
    for _ in range(reps):
        a @ b
    sync(device)
    return 2 * n**3 * reps / (time.perf_counter() - t)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--points", type=int, default=1024)
    parser.add_argument("--image-size", type=int, default=84)
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--voxel-size", type=float, default=0.05)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (CPU)")
    parser.add_argument(
        "--rate-size", type=int, default=2048, help="n of the n x n matmuls whose rates set the roofline"
    )
    parser.add_argument("--skip-sparse", action="store_true")
    parser.add_argument("--skip-cnn", action="store_true")
    parser.add_argument("--skip-reference", action="store_true", help="do not time the unfused PointNet")
    parser.add_argument("--skip-compile", action="store_true", help="do not time compile_passes=True")
    args = parser.parse_args()
    if args.threads:
        th.set_num_threads(args.threads)
    device = th.device(
        "cuda" if args.device == "auto" and th.cuda.is_available() else args.device.replace("auto", "cpu")
    )
    b = args.batch_size
    buffer_size = 2 * b
    common = dict(buffer_size=buffer_size, batch_size=b, seed=0, device=device, learning_starts=0)

    cloud_space = PointCloudBox(
        PointCloudLayout(("x", "y", "z", "r", "g", "b"), args.points), low=-10, high=10
    )
    rows: list[tuple[str, float, str]] = []

    def cloud(rng):
        return synthetic_cloud(rng, args.points)

    def drq_pointnet(fused: bool, mixed_precision: str | None = None, compile_passes: bool = False) -> DrQ:
        extractor_kwargs = dict(fused_pool=fused, compile_passes=compile_passes)
        kwargs = dict(features_extractor_kwargs=extractor_kwargs, mixed_precision=mixed_precision)
        model = DrQ("PointCloudPolicy", _SpaceEnv(cloud_space), K=2, M=2, policy_kwargs=kwargs, **common)
        fill_buffer(model, buffer_size, cloud)
        return model

    # Optimised PointNet (sparse max-pool gradient) in fp32 and bf16, eager and with compiled passes,
    # timed in turn (interleaved); then the plain reference for the FLOPs
    pointnet = drq_pointnet(fused=True)
    # the machine may be shared: bracket the timings, keep the best rates
    rate_before = matmul_rate(device, args.rate_size)
    rate16_before = matmul_rate(device, args.rate_size, dtype=th.bfloat16)
    executed_flops = step_flops(pointnet, b)
    models = [pointnet, drq_pointnet(fused=True, mixed_precision="bf16")]
    compile_dtypes: tuple[str | None, ...] = () if args.skip_compile else ("bf16", None)
    first_steps = []  # the first step of a compiled model compiles its passes
    for mixed_precision in compile_dtypes:
        models.append(drq_pointnet(fused=True, mixed_precision=mixed_precision, compile_passes=True))
        first_steps.append(time_steps(models[-1], b, 1, 0))
    t_pointnet, t_pointnet16, *t_compiled_steps = time_interleaved(models, b, args.steps, args.warmup)
    del models, pointnet
    # dtype -> (first step incl. compiling, step)
    compiled = dict(zip(compile_dtypes, zip(first_steps, t_compiled_steps, strict=True), strict=True))
    rate = max(rate_before, matmul_rate(device, args.rate_size))
    rate16 = max(rate16_before, matmul_rate(device, args.rate_size, dtype=th.bfloat16))
    reference = drq_pointnet(fused=False)
    flops = step_flops(reference, b)  # the dense algorithm's FLOPs: what the roofline is measured against
    t_reference = (
        time_steps(reference, b, args.steps, args.warmup) if not args.skip_reference else float("nan")
    )
    del reference
    fastest = max(rate, rate16)
    roofline = flops / fastest
    rows.append(("DrQ-PointNet (K=M=2)", t_pointnet, f"executes {executed_flops / 1e9:.1f} GFLOP"))
    rows.append(
        ("DrQ-PointNet, bf16 encoder", t_pointnet16, f"{t_pointnet / t_pointnet16:.2f}x fp32's speed")
    )
    for mixed_precision, (first, t_compiled) in compiled.items():
        name = "DrQ-PointNet, bf16, compiled" if mixed_precision else "DrQ-PointNet, fp32, compiled"
        note = f"{t_pointnet / t_compiled:.2f}x fp32's speed; first step {first:.1f} s (compiles)"
        rows.append((name, t_compiled, note))
    rows.append(("DrQ-PointNet, unfused reference", t_reference, f"{flops / 1e9:.1f} GFLOP (dense)"))

    if not args.skip_sparse:
        # DrQ-SparseConv in fp32 and in bf16, each against DrQ-PointNet in the same dtype (goal: <= 3x)
        for mixed_precision, t_same_dtype in ((None, t_pointnet), ("bf16", t_pointnet16)):
            sparse = DrQ(
                "PointCloudPolicy",
                _SpaceEnv(cloud_space),
                K=2,
                M=2,
                policy_kwargs=dict(
                    features_extractor_class="sparseconv",
                    features_extractor_kwargs=dict(voxel_size=args.voxel_size),
                    mixed_precision=mixed_precision,
                ),
                **common,
            )
            fill_buffer(sparse, buffer_size, cloud)
            t_sparse = time_steps(sparse, b, args.steps, args.warmup)
            name = "DrQ-SparseConv (K=M=2)" if mixed_precision is None else "DrQ-SparseConv, bf16 encoder"
            note = f"voxel {args.voxel_size} m, {t_sparse / t_same_dtype:.2f}x DrQ-PointNet in the same dtype"
            rows.append((name, t_sparse, note))
            del sparse

    if not args.skip_cnn:
        s = args.image_size
        image_space = spaces.Box(0, 255, (s, s, 3 * args.frames), np.uint8)
        cnn = SAC("CnnPolicy", _SpaceEnv(image_space), **common)
        shape = cnn.observation_space.shape  # transposed to channels-first by SB3
        fill_buffer(cnn, buffer_size, lambda rng: rng.integers(0, 256, shape, dtype=np.uint8))
        rows.append(
            (f"SB3 SAC CnnPolicy {s}x{s}x{3 * args.frames}", time_steps(cnn, b, args.steps, args.warmup), "")
        )
        del cnn

    print(f"device={device} threads={th.get_num_threads()} batch={b} points={args.points} steps={args.steps}")
    print(f"{'model':<34}{'ms/step':>10}  notes")
    for name, t, note in rows:
        print(f"{name:<34}{t * 1e3:>10.1f}  {note}")
    square = f"{args.rate_size}^2"
    print(f"{'matmul rate fp32':<34}{rate / 1e9:>10.1f}  GFLOP/s ({square})")
    print(f"{'matmul rate bf16':<34}{rate16 / 1e9:>10.1f}  GFLOP/s ({square}), {rate16 / rate:.1f}x fp32")
    print(f"{'PointNet roofline':<34}{roofline * 1e3:>10.1f}  ms = dense step FLOPs / fastest matmul rate")
    if len(compiled) == 2:
        ratio = compiled[None][1] / compiled["bf16"][1]
        print(f"{'bf16 / fp32, both compiled':<34}{ratio:>10.2f}  x (speed-up of bf16 alone)")
    best = min(t_pointnet, t_pointnet16, *(t for _, t in compiled.values()))
    print(f"{'DrQ-PointNet step / roofline':<34}{best / roofline:>10.2f}  (fastest dtype; goal <= 2)")
    executed = best * fastest / executed_flops
    print(f"{'  same, executed FLOPs':<34}{executed:>10.2f}  (step / (executed FLOPs / fastest rate))")


if __name__ == "__main__":
    main()
