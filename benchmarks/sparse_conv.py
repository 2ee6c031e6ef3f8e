"""Where a DrQ-SparseConv step spends its time, and how it compares with DrQ-PointNet in the same run.

Paper: "On the Efficacy of 3D Point Cloud Reinforcement Learning", https://arxiv.org/abs/2306.06799

Sizes as in ``benchmarks/train_step.py`` (batch 256, K = M = 2, 1024-point xyz+rgb clouds, voxel 0.05 m).

1. **Ratio.** DrQ-PointNet and DrQ-SparseConv train steps, fp32 (and bf16, ``mixed_precision="bf16"``,
   where the CPU has bf16 units), *interleaved* (P, S, P, S, ...) so that a machine shared with other jobs
   slows both alike; the median step of each and the SparseConv / PointNet ratio per dtype (goal: <= 3);
   then the FLOPs each step executes, and the floor the SparseConv FLOPs set at the matmul rate.
   ``--compare-steps`` adds DrQ-SparseConv without the fused CPU kernel to the rotation.
2. **Breakdown.** One SparseConv encoder pass over the ``K * B`` augmented clouds of a step, by phase:
   voxel grids + kernel maps, point MLP + voxel max, the three sparse convolutions, the global max and
   head, forward and backward; and ``torch.profiler``'s top operators of one whole DrQ-SparseConv step.
   Written to ``--out`` as a PNG bar chart and a text table.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/sparse_conv.py --threads 1 --steps 3
    OMP_NUM_THREADS=1 python benchmarks/sparse_conv.py --threads 1 --steps 3 --compare-steps --skip-breakdown
    OMP_NUM_THREADS=1 python benchmarks/sparse_conv.py --threads 1 --skip-ratio   # breakdown only
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np
import torch as th
from torch.profiler import ProfilerActivity, profile
from tqdm import tqdm
from train_step import _SpaceEnv, fill_buffer, matmul_rate, step_flops, synthetic_cloud

from sb3_pointcloud.common import sparse_conv as sc
from sb3_pointcloud.common.precision import autocast, cpu_has_bf16_units
from sb3_pointcloud.common.torch_layers import SparseConvExtractor
from sb3_pointcloud.drq import DrQ
from sb3_pointcloud.pointcloud.layout import PointCloudBox, PointCloudLayout


def make_drq(
    space,
    extractor: str,
    mixed_precision: str | None,
    batch: int,
    voxel: float,
    fused_kernel: bool | None = None,
) -> DrQ:
    policy_kwargs: dict = dict(mixed_precision=mixed_precision)
    if extractor == "sparseconv":
        policy_kwargs["features_extractor_class"] = "sparseconv"
        policy_kwargs["features_extractor_kwargs"] = dict(voxel_size=voxel, fused_kernel=fused_kernel)
    model = DrQ(
        "PointCloudPolicy",
        _SpaceEnv(space),
        K=2,
        M=2,
        buffer_size=2 * batch,
        batch_size=batch,
        learning_starts=0,
        seed=0,
        device="cpu",
        policy_kwargs=policy_kwargs,
    )
    fill_buffer(model, 2 * batch, lambda rng: synthetic_cloud(rng, space.shape[0]))
    return model


def train_step(model: DrQ, batch: int) -> float:
    model._n_updates = 0  # an even step: critic, actor, temperature and targets
    t = time.perf_counter()
    model.train(gradient_steps=1, batch_size=batch)
    return time.perf_counter() - t


def counted_flops(model: DrQ, batch: int) -> int:
    """FLOPs of one train step, counted on one thread: the flop counter is a thread-local dispatch mode,
    so GEMMs that the fused kernel runs on worker threads would be missed."""
    threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        return step_flops(model, batch)
    finally:
        th.set_num_threads(threads)


def ratio(space, args) -> list[str]:
    lines = []
    for dtype in args.dtypes:
        mixed_precision = None if dtype == "fp32" else dtype
        models = {
            name: make_drq(space, name, mixed_precision, args.batch_size, args.voxel_size)
            for name in ("pointnet", "sparseconv")
        }
        if args.compare_steps:  # the same SparseConv without the fused CPU kernel, in the same rotation
            models["sparseconv, PyTorch steps"] = make_drq(
                space, "sparseconv", mixed_precision, args.batch_size, args.voxel_size, fused_kernel=False
            )
        times: dict[str, list[float]] = {name: [] for name in models}
        for _ in range(args.warmup):
            for model in models.values():
                train_step(model, args.batch_size)
        for _ in tqdm(range(args.steps), desc=f"interleaved steps, {dtype}"):
            for name, model in models.items():
                times[name].append(train_step(model, args.batch_size))
        pointnet, sparse = (statistics.median(times[n]) for n in ("pointnet", "sparseconv"))
        lines.append(
            f"{dtype}: DrQ-PointNet {pointnet:.2f} s, DrQ-SparseConv {sparse:.2f} s per step "
            f"-> {sparse / pointnet:.2f}x (median of {args.steps} interleaved steps)"
        )
        tqdm.write(lines[-1])
        if args.compare_steps:
            steps = statistics.median(times["sparseconv, PyTorch steps"])
            lines.append(
                f"{dtype}: DrQ-SparseConv with the PyTorch steps (fused_kernel=False) {steps:.2f} s per step "
                f"-> {steps / pointnet:.2f}x; the fused kernel is {steps / sparse:.2f}x faster"
            )
            tqdm.write(lines[-1])
            del models["sparseconv, PyTorch steps"]
        # The arithmetic: FLOPs each step executes (torch.utils.flop_counter sees the sparse GEMMs too,
        # including the fused kernel's) and the floor they set at the machine's matmul rate.
        flops = {name: counted_flops(model, args.batch_size) for name, model in models.items()}
        rate = matmul_rate(
            th.device("cpu"), args.rate_size, dtype=th.float32 if dtype == "fp32" else th.bfloat16
        )
        floor = flops["sparseconv"] / rate
        gflop = {name: f / 1e9 for name, f in flops.items()}
        lines.append(
            f"{dtype}: executed GFLOP per step: DrQ-PointNet {gflop['pointnet']:.0f} "
            f"({gflop['pointnet'] / pointnet:.0f} GFLOP/s), DrQ-SparseConv {gflop['sparseconv']:.0f} "
            f"({gflop['sparseconv'] / sparse:.0f} GFLOP/s), {flops['sparseconv'] / flops['pointnet']:.2f}x; "
            f"matmul rate {rate / 1e9:.0f} GFLOP/s ({args.rate_size}^2): "
            f"SparseConv at that rate {floor:.2f} s = {floor / pointnet:.2f}x the PointNet step"
        )
        tqdm.write(lines[-1])
        del models
    return lines


T = TypeVar("T")


def timed(fn: Callable[[], T], reps: int) -> tuple[float, T]:
    """Seconds per call of ``fn`` (after one untimed call) and its last result."""
    out = fn()
    t = time.perf_counter()
    for _ in range(reps):
        out = fn()
    return (time.perf_counter() - t) / reps, out


def breakdown(space, args, mixed_precision: str | None) -> dict[str, float]:
    """Seconds per phase of one encoder pass over ``2 * batch`` augmented clouds (forward and backward)."""
    th.manual_seed(0)
    ext = SparseConvExtractor(space, voxel_size=args.voxel_size, mixed_precision=mixed_precision)
    rng = np.random.default_rng(0)
    obs = th.as_tensor(np.stack([synthetic_cloud(rng, space.shape[0]) for _ in range(2 * args.batch_size)]))
    obs[..., :3] += th.empty(obs.shape[0], 1, 3).uniform_(-0.15, 0.15)  # the default shift augmentation
    reps = args.breakdown_reps
    phases: dict[str, float] = {}

    def grids():
        sc.VOXEL_GRID_CACHE.clear()
        return ext.chunk_grids(obs)

    phases["voxel grids + kernel maps"], chunks = timed(grids, reps)
    with autocast(mixed_precision, obs.device):
        feats_time, voxel_feats = timed(
            lambda: [ext.pool_voxels(obs[rows], grid) for rows, grid, _ in chunks], reps
        )
        phases["point MLP + voxel max, forward"] = feats_time
        leaves = [v.detach().requires_grad_() for v in voxel_feats]
        last = len(ext.convs) - 1

        def convs():
            outs = []
            for x, (_, _, levels) in zip(leaves, chunks, strict=True):
                kmap = levels[0][0]  # "paper_text": one submanifold map for the 3 layers
                for i, (conv, norm) in enumerate(zip(ext.convs, ext.norms, strict=True)):
                    x = norm(conv(x, kmap))
                    x = x.relu() if i < last else x
                outs.append(x)
            return outs

        phases["3 sparse convs + LayerNorm, forward"], conv_out = timed(convs, reps)
        conv_leaves = [x.detach().requires_grad_() for x in conv_out]

        def pool_and_head():
            pooled = [sc.sample_max(x, g) for x, (_, g, _) in zip(conv_leaves, chunks, strict=True)]
            return ext.head(th.cat(pooled))

        phases["global max + head, forward"], _ = timed(pool_and_head, reps)

    def backward_of(make):
        def run():
            out = make()
            th.autograd.backward([o.float().sum() for o in out])

        return run

    with autocast(mixed_precision, obs.device):
        total_bwd, _ = timed(backward_of(convs), reps)
    conv_fwd = phases["3 sparse convs + LayerNorm, forward"]
    phases["3 sparse convs + LayerNorm, backward"] = max(total_bwd - conv_fwd, 0.0)

    def point_pass():
        with autocast(mixed_precision, obs.device):
            return [ext.pool_voxels(obs[rows], grid) for rows, grid, _ in chunks]

    total_points, _ = timed(backward_of(point_pass), reps)
    points_fwd = phases["point MLP + voxel max, forward"]
    phases["point MLP + voxel max, backward"] = max(total_points - points_fwd, 0.0)
    return phases


def top_operators(space, args, mixed_precision: str | None, rows: int = 12) -> str:
    model = make_drq(space, "sparseconv", mixed_precision, args.batch_size, args.voxel_size)
    train_step(model, args.batch_size)  # warm-up (oneDNN kernels for the bf16 shapes)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        train_step(model, args.batch_size)
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows)


def plot(results: dict[str, dict[str, float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    names = list(next(iter(results.values())))
    width = 0.8 / len(results)
    for j, (dtype, phases) in enumerate(results.items()):
        ax.barh(np.arange(len(names)) + j * width, [phases[n] for n in names], width, label=dtype)
    ax.set_yticks(np.arange(len(names)) + width * (len(results) - 1) / 2, names)
    ax.invert_yaxis()
    ax.set_xlabel("seconds per encoder pass over K x B clouds")
    ax.set_title("SparseConv encoder (pure PyTorch) by phase")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--points", type=int, default=1024)
    parser.add_argument("--voxel-size", type=float, default=0.05)
    parser.add_argument("--steps", type=int, default=3, help="interleaved timed steps per model")
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--breakdown-reps", type=int, default=1)
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    parser.add_argument(
        "--dtypes",
        nargs="+",
        default=["fp32", "bf16"] if cpu_has_bf16_units() else ["fp32"],
        choices=["fp32", "bf16"],
        help="default: bf16 too where the CPU has bf16 matrix units (AMX / AVX512-BF16); elsewhere bf16 "
        "is emulated, far slower than fp32",
    )
    parser.add_argument("--skip-ratio", action="store_true")
    parser.add_argument(
        "--rate-size", type=int, default=2048, help="n of the n x n matmul whose rate is the floor"
    )
    parser.add_argument(
        "--compare-steps",
        action="store_true",
        help="also time DrQ-SparseConv without the fused CPU kernel (fused_kernel=False), interleaved",
    )
    parser.add_argument("--skip-breakdown", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("docs/images"), help="folder of the PNG and table")
    args = parser.parse_args()
    if args.threads:
        th.set_num_threads(args.threads)
    space = PointCloudBox(PointCloudLayout(("x", "y", "z", "r", "g", "b"), args.points), low=-10, high=10)
    report = [
        f"threads={th.get_num_threads()} batch={args.batch_size} points={args.points} voxel={args.voxel_size}"
    ]
    if not args.skip_ratio:
        report += ratio(space, args)
    if not args.skip_breakdown:
        results = {}
        for dtype in args.dtypes:
            mixed_precision = None if dtype == "fp32" else dtype
            phases = breakdown(space, args, mixed_precision)
            results[dtype] = phases
            total = sum(phases.values())
            report.append(f"encoder pass over {2 * args.batch_size} clouds, {dtype}: {total:.2f} s")
            report += [f"  {name:<40}{t:8.3f} s" for name, t in phases.items()]
            report.append(f"top operators of one DrQ-SparseConv step, {dtype}:")
            report.append(top_operators(space, args, mixed_precision))
        args.out.mkdir(parents=True, exist_ok=True)
        plot(results, args.out / "sparse_conv_breakdown.png")
        report.append(f"plot: {args.out / 'sparse_conv_breakdown.png'}")
    text = "\n".join(report)
    print(text)
    if not args.skip_breakdown:
        (args.out / "sparse_conv_breakdown.txt").write_text(text + "\n")


if __name__ == "__main__":
    main()
