"""Time one gradient step of DrQ-PointNet, DrQ-SparseConv and SB3 SAC-CnnPolicy, and a PointNet roofline.

Paper: "On the Efficacy of 3D Point Cloud Reinforcement Learning", https://arxiv.org/abs/2306.06799

Defaults follow the paper (batch 256, K = M = 2) with 1024-point xyz+rgb clouds and 84x84x9 images
(3 stacked RGB frames). Every line is printed as soon as it is measured.

- DrQ-PointNet in fp32 and, where bf16 runs natively (CUDA, or a CPU with AMX / AVX512-BF16; ``--bf16`` /
  ``--no-bf16`` override), with its encoder in bf16 (``mixed_precision="bf16"``), timed in turn, and again
  with the no-autograd passes over all points compiled (``compile_passes=True``: ``torch.compile`` fuses
  LayerNorm, ReLU, casts and the max-pool; the first step, which compiles, is reported apart). On a CPU
  without bf16 units bf16 is emulated and many times slower, and ``mixed_precision="auto"`` never picks it.
- The roofline: the FLOPs of one DrQ-PointNet step (counted with ``torch.utils.flop_counter``, forward +
  backward) divided by the measured rate of a large square matmul on the same device, in the faster dtype;
  "step / roofline" says how far the step is from matmul-bound (goal: <= 2). Those FLOPs are the plain
  algorithm's (``PointNetExtractor(fused_pool=False)``: autograd through the per-point features of every
  point, then ``amax``); the default ``fused_pool`` backpropagates only through the points that win the
  max-pool and so executes fewer, and the ratio against those is printed too.
- DrQ-SparseConv with the paper text's network (submanifold convs) and the paper code's
  (``arch="paper_code"``, strided convs), each against DrQ-PointNet in the same dtype, with the paper code's
  FLOPs against PointNet's executed ones.
- SB3's SAC ``CnnPolicy`` on the images.

Usage::

    python benchmarks/train_step.py --threads 2 --steps 2 --warmup 1   # paper sizes; 3.5 min on an idle
    #   2-core AMX Xeon with its bf16 lines and the kernel build, 1.5 min without bf16 (docs/sparse_conv.md)
    python benchmarks/train_step.py --batch-size 32 --steps 3 --skip-sparse   # quick CPU check
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.logger import Logger
from torch.utils.flop_counter import FlopCounterMode

from sb3_pointcloud.common import precision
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


def report(name: str, seconds: float | None, note: str = "") -> None:
    """One result line, printed (and flushed) as soon as it is measured."""
    value = f"{seconds * 1e3:>10.1f}" if seconds is not None else f"{'':>10}"
    print(f"{name:<38}{value}  {note}", flush=True)


class Models:
    """Builds the benchmark's models, each with a replay buffer of ``2 * batch`` random transitions."""

    def __init__(self, args: argparse.Namespace, device: th.device):
        self.args, self.batch = args, args.batch_size
        self.common = dict(
            buffer_size=2 * self.batch, batch_size=self.batch, seed=0, device=device, learning_starts=0
        )
        self.cloud_space = PointCloudBox(
            PointCloudLayout(("x", "y", "z", "r", "g", "b"), args.points), low=-10, high=10
        )

    def drq(self, policy_kwargs: dict) -> DrQ:
        model = DrQ(
            "PointCloudPolicy",
            _SpaceEnv(self.cloud_space),
            K=2,
            M=2,
            policy_kwargs=policy_kwargs,
            **self.common,
        )
        fill_buffer(model, 2 * self.batch, lambda rng: synthetic_cloud(rng, self.args.points))
        return model

    def pointnet(self, fused: bool, mixed_precision: str | None = None, compile_passes: bool = False) -> DrQ:
        extractor_kwargs = dict(fused_pool=fused, compile_passes=compile_passes)
        return self.drq(dict(features_extractor_kwargs=extractor_kwargs, mixed_precision=mixed_precision))

    def sparse(self, arch: str, mixed_precision: str | None = None, fused_kernel: bool | None = None) -> DrQ:
        """DrQ-SparseConv; ``fused_kernel=False`` runs the convolutions' GEMMs as PyTorch matmuls (forward and
        the hand-written backward), which the flop counter sees (the compiled kernel's are hidden from it);
        the pairs and GEMM shapes are the same either way."""
        extractor_kwargs = dict(voxel_size=self.args.voxel_size, arch=arch, fused_kernel=fused_kernel)
        return self.drq(
            dict(
                features_extractor_class="sparseconv",
                features_extractor_kwargs=extractor_kwargs,
                mixed_precision=mixed_precision,
            )
        )

    def cnn(self) -> SAC:
        s = self.args.image_size
        image_space = spaces.Box(0, 255, (s, s, 3 * self.args.frames), np.uint8)
        model = SAC("CnnPolicy", _SpaceEnv(image_space), **self.common)
        shape = model.observation_space.shape  # transposed to channels-first by SB3
        fill_buffer(model, 2 * self.batch, lambda rng: rng.integers(0, 256, shape, dtype=np.uint8))
        return model


def parse_args() -> argparse.Namespace:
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
    parser.add_argument(
        "--bf16",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also time the bf16 variants (default: on CUDA and on CPUs with bf16 matrix units, AMX / "
        "AVX512-BF16; elsewhere bf16 is emulated, many times slower, and mixed_precision='auto' never "
        "picks it)",
    )
    parser.add_argument("--skip-sparse", action="store_true")
    parser.add_argument("--skip-cnn", action="store_true")
    parser.add_argument("--skip-reference", action="store_true", help="do not time the unfused PointNet")
    parser.add_argument("--skip-compile", action="store_true", help="do not time compile_passes=True")
    return parser.parse_args()


def time_pointnet(models: Models, dtypes: Sequence[str | None], skip_compile: bool) -> dict[str, Any]:
    """The optimised PointNet (sparse max-pool gradient) in each dtype, eager and with compiled passes, timed
    in turn (interleaved: a shared machine slows them alike); printed once all are timed. Returns the
    eager step per dtype (``"fp32"`` / ``"bf16"``), the compiled ones and the executed FLOPs."""
    args, b = models.args, models.batch
    fp32 = models.pointnet(fused=True)
    executed_flops = step_flops(fp32, b)
    runs = [(fp32, "DrQ-PointNet (K=M=2)", None)]
    runs += [(models.pointnet(True, d), "DrQ-PointNet, bf16 encoder", None) for d in dtypes if d]
    if not skip_compile:
        for d in reversed(dtypes):  # the first step of a compiled model compiles its passes
            model = models.pointnet(fused=True, mixed_precision=d, compile_passes=True)
            runs.append((model, f"DrQ-PointNet, {d or 'fp32'}, compiled", time_steps(model, b, 1, 0)))
    timings = time_interleaved([m for m, _, _ in runs], b, args.steps, args.warmup)
    eager: dict[str, float] = {}
    compiled: dict[str, float] = {}
    for (_, name, first), t in zip(runs, timings, strict=True):
        dtype = "bf16" if "bf16" in name else "fp32"
        if first is None and dtype == "fp32":
            eager[dtype] = t
            report(name, t, f"executes {executed_flops / 1e9:.1f} GFLOP")
            continue
        note = f"{eager['fp32'] / t:.2f}x fp32's speed"
        if first is not None:
            compiled[dtype] = t
            note += f"; first step {first:.1f} s (compiles)"
            if precision._compile_failure is not None:  # the compiled passes were wrong or failed
                note += f"; RAN EAGERLY: {type(precision._compile_failure).__name__}"
        else:
            eager[dtype] = t
        report(name, t, note)
    return dict(eager=eager, compiled=compiled, executed_flops=executed_flops)


def report_roofline(models: Models, pointnet: dict[str, Any], fastest_rate: float, skip_reference: bool):
    """The dense (unfused) PointNet's FLOPs, its time unless skipped, and the step against the roofline."""
    args, b = models.args, models.batch
    reference = models.pointnet(fused=False)
    flops = step_flops(reference, b)  # the dense algorithm's FLOPs: what the roofline is measured against
    if skip_reference:
        report("DrQ-PointNet, unfused reference", None, f"{flops / 1e9:.1f} GFLOP (dense), not timed")
    else:
        t_reference = time_steps(reference, b, args.steps, args.warmup)
        report("DrQ-PointNet, unfused reference", t_reference, f"{flops / 1e9:.1f} GFLOP (dense)")
    roofline = flops / fastest_rate
    report("PointNet roofline", roofline, "ms = dense step FLOPs / fastest matmul rate")
    best = min([*pointnet["eager"].values(), *pointnet["compiled"].values()])
    report("DrQ-PointNet step / roofline", None, f"{best / roofline:.2f} (fastest variant; goal <= 2)")
    executed = best * fastest_rate / pointnet["executed_flops"]
    report("  same, executed FLOPs", None, f"{executed:.2f} (step / (executed FLOPs / rate))")
    if len(pointnet["compiled"]) == 2:
        ratio = pointnet["compiled"]["fp32"] / pointnet["compiled"]["bf16"]
        report("bf16 / fp32, both compiled", None, f"{ratio:.2f}x (speed-up of bf16 alone)")


def time_sparse(models: Models, pointnet: dict[str, Any]) -> None:
    """DrQ-SparseConv, the paper text's network and the paper code's (strided), each against DrQ-PointNet in
    the same dtype (issue 26's goal: the paper code's <= 3x in fp32), with the paper code's FLOPs."""
    args, b = models.args, models.batch
    for dtype, t_pointnet in pointnet["eager"].items():
        mixed_precision = None if dtype == "fp32" else dtype
        for arch in ("paper_text", "paper_code"):
            sparse = models.sparse(arch, mixed_precision)
            t_sparse = time_steps(sparse, b, args.steps, args.warmup)
            del sparse
            name = "DrQ-SparseConv" + (" (paper code)" if arch == "paper_code" else " (K=M=2)")
            name += ", bf16 encoder" if mixed_precision else ""
            note = f"voxel {args.voxel_size} m, {t_sparse / t_pointnet:.2f}x DrQ-PointNet in {dtype}"
            if arch == "paper_code" and mixed_precision is None:
                flops = step_flops(models.sparse(arch, fused_kernel=False), b)
                ratio = flops / pointnet["executed_flops"]
                note += f"; {flops / 1e9:.1f} GFLOP, {ratio:.2f}x DrQ-PointNet's executed"
            report(name, t_sparse, note)


def main() -> None:
    args = parse_args()
    if args.threads:
        th.set_num_threads(args.threads)
    device = th.device(
        "cuda" if args.device == "auto" and th.cuda.is_available() else args.device.replace("auto", "cpu")
    )
    start = time.perf_counter()
    native_bf16 = device.type == "cuda" or precision.cpu_has_bf16_units()
    with_bf16 = args.bf16 if args.bf16 is not None else native_bf16
    if with_bf16:
        bf16_note = "yes" if native_bf16 else "yes (--bf16: emulated, no bf16 units)"
    else:
        bf16_note = "no (--no-bf16)" if native_bf16 else "no (no bf16 units; --bf16 to force)"
    models = Models(args, device)
    print(
        f"device={device} threads={th.get_num_threads()} batch={args.batch_size} points={args.points} "
        f"steps={args.steps} bf16={bf16_note}",
        flush=True,
    )
    print(f"{'model':<38}{'ms/step':>10}  notes", flush=True)
    rate = matmul_rate(device, args.rate_size)
    report("matmul rate fp32", None, f"{rate / 1e9:.1f} GFLOP/s ({args.rate_size}^2)")
    rate16 = 0.0
    if with_bf16:
        rate16 = matmul_rate(device, args.rate_size, dtype=th.bfloat16)
        report("matmul rate bf16", None, f"{rate16 / 1e9:.1f} GFLOP/s, {rate16 / rate:.1f}x fp32")
    dtypes = (None, "bf16") if with_bf16 else (None,)
    pointnet = time_pointnet(models, dtypes, args.skip_compile)
    report_roofline(models, pointnet, max(rate, rate16), args.skip_reference)
    if not args.skip_sparse:
        time_sparse(models, pointnet)
    if not args.skip_cnn:
        s = args.image_size
        report(
            f"SB3 SAC CnnPolicy {s}x{s}x{3 * args.frames}",
            time_steps(models.cnn(), models.batch, args.steps, args.warmup),
        )
    report("wall time", None, f"{time.perf_counter() - start:.0f} s (this benchmark, set-up included)")


if __name__ == "__main__":
    main()
