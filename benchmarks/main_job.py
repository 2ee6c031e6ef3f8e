"""The main job over several seeds: distance against doing nothing and a random policy, and wall time.

``python benchmarks/main_job.py --seeds 3 --jobs 2 --out runs/main_job [-- MAIN JOB ARGS]``

Runs ``python -m sb3_pointcloud.main`` (``bash scripts/main.sh``'s job) once per seed, ``--jobs`` at a time,
each in its own process with ``OMP_NUM_THREADS=2 // jobs`` threads (so ``--jobs 2`` on 2 cores gives each run
one core: a run's wall time is then an upper bound of the main job's alone), and writes a markdown table
(``<out>/main_job.md``): per seed the final distance, doing nothing's (the mean start distance) and the
random policy's, the fraction of doing nothing's, and the wall and training minutes. Issue 48's goal: at
most 30% of doing nothing's distance in at most 4 minutes on the slower 2-core CPU.

Extra arguments after ``--`` go to every run (e.g. ``-- --timesteps 2000`` or ``-- --learning-starts 4000``,
the untrained check: no update in the budget).

Paper: https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

GOAL_FRACTION = 0.30
GOAL_MINUTES = 4.0


def run_seed(seed: int, out: Path, threads: int, extra: list[str]) -> dict[str, Any]:
    """One main job; its ``summary.json`` with the process's wall minutes added."""
    folder = out / f"seed_{seed}"
    command = [sys.executable, "-m", "sb3_pointcloud.main", "--seed", str(seed), "--output", str(folder)]
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    start = time.perf_counter()
    proc = subprocess.run([*command, "--no-progress-bar", *extra], env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"seed {seed} failed:\n{proc.stderr[-3000:]}")
    summary = json.loads((folder / "summary.json").read_text())
    summary["wall_minutes"] = (time.perf_counter() - start) / 60
    return summary


def table(summaries: list[dict[str, Any]], jobs: int) -> str:
    """The markdown table of the runs, with the mean ± std row and whether the goal is met."""
    rows = [
        "| seed | distance (m) | doing nothing (m) | random policy (m) | of doing nothing | wall (min) | "
        "training (min) |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in summaries:
        rows.append(
            f"| {s['seed']} | {s['final_mean_distance']:.2f} | {s['do_nothing_mean_distance']:.2f} | "
            f"{s['random_policy_mean_distance']:.2f} | {100 * s['fraction_of_do_nothing']:.0f}% | "
            f"{s['wall_minutes']:.1f} | {s['train_minutes']:.1f} |"
        )

    def mean_std(key: str, scale: float = 1.0) -> str:
        values = scale * np.array([s[key] for s in summaries])
        return f"{values.mean():.2f} ± {values.std():.2f}"

    rows.append(
        f"| mean ± std | {mean_std('final_mean_distance')} | {mean_std('do_nothing_mean_distance')} | "
        f"{mean_std('random_policy_mean_distance')} | {mean_std('fraction_of_do_nothing', 100)}% | "
        f"{mean_std('wall_minutes')} | {mean_std('train_minutes')} |"
    )
    fraction = float(np.mean([s["fraction_of_do_nothing"] for s in summaries]))
    slowest = max(s["wall_minutes"] for s in summaries)
    met = fraction <= GOAL_FRACTION and slowest <= GOAL_MINUTES
    rows += [
        "",
        f"{len(summaries)} seeds, {jobs} at a time; {summaries[0]['timesteps']} steps, sizes "
        f"{summaries[0]['sizes']}. Goal (<= {GOAL_FRACTION:.0%} of doing nothing's distance, <= "
        f"{GOAL_MINUTES:.0f} min): {'met' if met else 'NOT met'} (mean {fraction:.0%}, slowest run "
        f"{slowest:.1f} min).",
    ]
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> str:
    argv = sys.argv[1:] if argv is None else argv
    extra: list[str] = []
    if "--" in argv:
        at = argv.index("--")
        argv, extra = argv[:at], argv[at + 1 :]
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog="example: python benchmarks/main_job.py --seeds 3 --jobs 2 --out runs/main_job",
    )
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--jobs", type=int, default=1, help="runs at a time (2 cores shared among them)")
    parser.add_argument("--out", type=Path, default=Path("runs/main_job"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    threads = max(1, 2 // args.jobs)
    with ThreadPoolExecutor(args.jobs) as pool:
        summaries = list(pool.map(lambda s: run_seed(s, args.out, threads, extra), range(args.seeds)))
    text = table(summaries, args.jobs)
    (args.out / "main_job.md").write_text(text + "\n")
    print(text)
    return text


if __name__ == "__main__":
    main()
