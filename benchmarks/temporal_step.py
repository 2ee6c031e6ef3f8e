"""One DrQ update with each temporal encoder at the temporal experiment's settings, and where its time goes.

``python benchmarks/temporal_step.py --frames 2 --steps 20 [--fp32 | --bf16] [--ablate-translated-copies]
[--ablate-terminal-target]``

The agents of the ``temporal`` experiment (MovingReacher3D, the Reacher3D CPU sizes: batch 32, K = M = 2,
256 x 256 heads, PointNet ``[32, 64, 128]`` -> 128) with ``--frames`` frames act ``learning_starts`` random
steps in the real env to fill their replay buffer; then their ``train(gradient_steps=1)`` calls are timed in
turn (interleaved, so that a load that changes during the run slows them alike), median of ``--steps``.
It prints each agent's update in ms (wall, and CPU time of the thread: the cost on a shared machine) and
its ratio to one-hot PointNet's (issue 25's goal for ``pointpatch_st``: <= 2x), then a profile of the
point-patch update: the share of farthest-point sampling and kNN grouping, and of the other parts.

Paper: https://arxiv.org/abs/2306.06799; PointPatchRL: https://arxiv.org/abs/2410.18800
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

import torch as th
from stable_baselines3.common.logger import Logger

from sb3_pointcloud.common import pointpatch
from sb3_pointcloud.experiments.configs import get_experiment
from sb3_pointcloud.experiments.hyperparams import agent_hyperparams
from sb3_pointcloud.experiments.runner import get_algo
from sb3_pointcloud.registry import make_env

#: the point-patch transformer last (the ablations are its)
ENCODERS = ("PointNet one-hot", "PointNet late fusion", "PointNet keypoints", "PointPatch ST")


#: The policies' ``mixed_precision`` per precision flag (``"fp32"``: ``None``, as ``"auto"`` resolves on a
#: CPU without bf16 units; ``"bf16"``: every encoder in bf16; ``"auto"``: PointNet and late fusion in bf16 on
#: a CPU with bf16 units)
PRECISIONS = {"auto": "auto", "fp32": None, "bf16": "bf16"}


def build(label: str, device: str, precision: str = "auto") -> Any:
    """The agent ``label`` of the temporal experiment with a replay buffer filled by its random warm-up,
    its encoder in ``precision`` (a key of :data:`PRECISIONS`)."""
    agent = next(a for a in get_experiment("temporal").agents if a.label == label)
    hp, settings, _ = agent_hyperparams(agent)
    if precision != "auto":
        hp["policy_kwargs"] = {**hp.get("policy_kwargs", {}), "mixed_precision": PRECISIONS[precision]}
    env = make_env(agent.env_id, settings["env_kwargs"], settings["env_wrapper"])
    policy = hp.pop("policy")
    model = get_algo(agent.algo)(policy, env, seed=0, device=device, verbose=0, **hp)
    model.learn(hp["learning_starts"])  # random actions, no update yet
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def one_update(model: Any) -> float:
    """Wall seconds of one DrQ update (:func:`timed_update` also gives its CPU seconds)."""
    return timed_update(model)[0]


def timed_update(
    model: Any, translated_copies: bool = True, terminal_target: bool = True
) -> tuple[float, float]:
    """Wall and CPU (this thread's) seconds of one DrQ update: on a machine shared with other jobs the CPU
    time is what the update costs, the wall time also holds the time the scheduler gave the others.
    ``translated_copies=False``: point-patch encoders encode each augmented copy's patches (the ablation);
    ``terminal_target=False``: the K next-state passes run although every transition is terminal (the
    ablation of ``DrQ.compute_target``'s shortcut)."""
    model._n_updates = 0  # an even step: critic, actor and targets
    cache = pointpatch.GROUPING_CACHE
    if not translated_copies:
        cache.translated_source = lambda points: None  # type: ignore[method-assign]
    if not terminal_target:
        model.compute_target = model.averaged_target
    try:
        start, cpu_start = time.perf_counter(), time.thread_time()
        model.train(gradient_steps=1, batch_size=model.batch_size)
        return time.perf_counter() - start, time.thread_time() - cpu_start
    finally:
        cache.__dict__.pop("translated_source", None)
        model.__dict__.pop("compute_target", None)


def profile_point_patch(model: Any, steps: int) -> None:
    """Seconds of FPS and kNN inside the point-patch updates, against the whole update."""
    spent = {"farthest_point_sampling": 0.0, "knn_patches": 0.0}
    originals = {name: getattr(pointpatch, name) for name in spent}

    def timed(name: str) -> Any:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return originals[name](*args, **kwargs)
            finally:
                spent[name] += time.perf_counter() - start

        return wrapper

    for name in spent:
        setattr(pointpatch, name, timed(name))
    try:
        total = sum(one_update(model) for _ in range(steps))
    finally:
        for name, fn in originals.items():
            setattr(pointpatch, name, fn)
    print(f"point-patch update profile over {steps} updates: {1e3 * total / steps:.1f} ms each", flush=True)
    for name, seconds in spent.items():
        print(f"  {name:<26}{1e3 * seconds / steps:8.1f} ms  {100 * seconds / total:5.1f}%", flush=True)
    with th.profiler.profile() as prof:
        one_update(model)
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=8), flush=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=2, choices=(1, 2, 3))
    parser.add_argument("--steps", type=int, default=20, help="timed updates per agent")
    parser.add_argument("--warmup", type=int, default=3, help="untimed updates per agent")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--ablate-translated-copies",
        action="store_true",
        help="also time the point-patch update with DrQ's translated copies encoded one by one (as before "
        "GroupingCache.translated_source), interleaved with the others",
    )
    parser.add_argument(
        "--ablate-terminal-target",
        action="store_true",
        help="also time one-hot PointNet and the point patches with the K next-state passes that DrQ skips "
        "when every transition is terminal (MovingReacher3D is a one-step bandit), interleaved",
    )
    precision = parser.add_mutually_exclusive_group()
    precision.add_argument(
        "--fp32",
        action="store_true",
        help="every encoder in fp32 (on a CPU with bf16 units, 'auto' runs PointNet and late fusion in bf16)",
    )
    precision.add_argument("--bf16", action="store_true", help="every encoder in bf16 (like with like)")
    args = parser.parse_args(argv)
    chosen = "fp32" if args.fp32 else "bf16" if args.bf16 else "auto"
    th.set_num_threads(args.threads)
    frames = f"{args.frames} frame" + ("s" if args.frames > 1 else "")
    labels = [f"DrQ {encoder} {frames}" for encoder in ENCODERS]
    models = [build(label, args.device, chosen) for label in labels]
    runs = [(model, {}) for model in models]
    if args.ablate_translated_copies:
        labels.append(f"{labels[-1]}, copies one by one")
        runs.append((models[-1], dict(translated_copies=False)))
    if args.ablate_terminal_target:
        for i in (0, len(models) - 1):
            labels.append(f"{labels[i]}, next-state passes")
            runs.append((models[i], dict(terminal_target=False)))
    times: list[list[tuple[float, float]]] = [[] for _ in runs]
    for i in range(args.warmup + args.steps):
        for (model, ablation), model_times in zip(runs, times, strict=True):
            seconds = timed_update(model, **ablation)
            if i >= args.warmup:
                model_times.append(seconds)
    wall = [statistics.median(w for w, _ in t) for t in times]
    cpu = [statistics.median(c for _, c in t) for t in times]
    print(
        f"MovingReacher3D, {frames}, {args.threads} thread(s), "
        f"{'mixed_precision=auto' if chosen == 'auto' else chosen}, median of {args.steps} DrQ updates "
        "(wall; CPU time of the thread):",
        flush=True,
    )
    column = max(len(label) for label in labels) + 2
    for label, w, c in zip(labels, wall, cpu, strict=True):
        print(
            f"  {label:<{column}}{1e3 * w:8.1f} ms  {w / wall[0]:5.2f}x one-hot   "
            f"CPU {1e3 * c:6.1f} ms  {c / cpu[0]:5.2f}x",
            flush=True,
        )
    profile_point_patch(models[-1], args.steps)


if __name__ == "__main__":
    main()
