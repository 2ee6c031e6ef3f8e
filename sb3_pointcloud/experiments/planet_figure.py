"""Table and figure of the ``planet-100k`` experiment: evaluation return per task and agent, beside pixel
DrQ's published 100k scores and a random policy.

``python -m sb3_pointcloud.experiments.planet_figure runs/planet-100k`` reads every finished run of the
experiment's folder (``done.json`` and the periodic evaluations, ``evaluations.npz``), writes
``planet100k_curves.png`` (evaluation return against simulator steps, one panel per task, mean ± std over
seeds) and ``planet100k_table.md`` (task x agent, mean ± std of the final evaluation over seeds, with DrQ's
numbers and the random policy's return), and prints the table and the issue's goals.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from sb3_pointcloud.common.plotting import save_figure
from sb3_pointcloud.common.reference_policies import RandomPolicy
from sb3_pointcloud.envs.ids import PLANET_TASKS, dmc_env_id
from sb3_pointcloud.experiments.configs import (
    EXPERIMENTS,
    PLANET100K_AGENTS,
    PLANET100K_EXTRA_AGENTS,
    PLANET100K_PRESET_AGENT,
    PLANET100K_REFERENCE_AGENTS,
    split_task_label,
    task_label,
)
from sb3_pointcloud.experiments.runner import (
    EVAL_SEED,
    evaluate,
    is_done,
    periodic_evaluations,
    read_done,
    run_dir,
)
from sb3_pointcloud.registry import make_env

#: Pixel DrQ at 100k simulator steps, mean ± std (Kostrikov, Yarats, Fergus 2020, arXiv 2004.13649,
#: Table 1, "PlaNet benchmark, 100k step scores")
DRQ_PIXEL_100K: dict[str, tuple[float, float]] = {
    "finger-spin": (901.0, 104.0),
    "cartpole-swingup": (759.0, 92.0),
    "reacher-easy": (601.0, 213.0),
    "cheetah-run": (344.0, 67.0),
    "walker-walk": (612.0, 164.0),
    "ball_in_cup-catch": (913.0, 53.0),
}
RANDOM_EPISODES = 10
EXPERIMENT = "planet-100k"


def action_repeat(task: str) -> int:
    return next(repeat for (d, t), (repeat, _) in PLANET_TASKS.items() if task_label(d, t) == task)


def collect(out: str | Path) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """``{task: {agent: [finished run: done.json + "curve" (sim steps, mean return)]}}``."""
    results: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for agent in EXPERIMENTS[EXPERIMENT].agents:
        task, name = split_task_label(agent.label)
        seed = 0
        while (path := run_dir(out, agent, seed)).exists():
            if is_done(path):
                run = read_done(path)
                curve = periodic_evaluations(path)
                if curve is not None:
                    run["curve"] = (curve["timesteps"] * action_repeat(task), curve["mean"])
                results.setdefault(task, {}).setdefault(name, []).append(run)
            seed += 1
    return results


def random_returns(tasks: list[str], out: str | Path) -> dict[str, float]:
    """A uniformly random policy's mean return over 10 episodes per task (state observations: the same
    dynamics and rewards, no render), cached in ``<out>/planet100k_random.json``."""
    cache = Path(out) / "planet100k_random.json"
    known: dict[str, float] = json.loads(cache.read_text()) if cache.exists() else {}
    for task in tasks:
        if task not in known:
            domain, _, name = task.partition("-")
            env = make_env(dmc_env_id(domain, name, "state"))
            known[task] = evaluate(RandomPolicy(env), env, RANDOM_EPISODES, seed=EVAL_SEED)["eval_return"]
            env.close()
    cache.write_text(json.dumps(known, indent=2))
    return known


def _mean_std(values: list[float]) -> str:
    return f"{np.mean(values):.0f} ± {np.std(values):.0f}" if values else "-"


def _seeds(runs: list[dict[str, Any]]) -> str:
    """``"2"``, or with the encoders' precisions where the runs recorded them (``done.json``'s
    ``encoder_precision``, since session 14): ``"2: 1 fp32, 1 bf16"``."""
    counts = Counter(run.get("encoder_precision", "unrecorded") for run in runs)
    if set(counts) == {"unrecorded"}:
        return str(len(runs))
    return f"{len(runs)}: " + ", ".join(f"{n} {precision}" for precision, n in sorted(counts.items()))


#: The temporal encoders of the table, of which the best is held against the CNN on cheetah-run
TEMPORAL_AGENTS = ("DrQ PointNet late fusion", "DrQ PointPatch ST")


def _agents_observing(obs_mode: str) -> tuple[str, ...]:
    """The names of the four agents and the extra ones that observe ``obs_mode``."""
    return tuple(
        name
        for agents in (PLANET100K_AGENTS, *PLANET100K_EXTRA_AGENTS.values())
        for name, (mode, _) in agents.items()
        if mode == obs_mode
    )


#: The CNN agents (image observations) the cheetah-run goal holds the best temporal encoder against
CNN_AGENTS = _agents_observing("rgb")
#: The point-cloud agents, which the random-level goal is checked for
POINT_AGENTS = (*_agents_observing("pointcloud"), PLANET100K_PRESET_AGENT)
#: A colour per agent of the figure
AGENT_COLORS = {
    "DrQ PointNet one-hot": "tab:blue",
    "DrQ PointNet late fusion": "tab:green",
    "DrQ CNN RGB": "tab:red",
    "DrQ PointPatch ST": "tab:purple",
    "DrQ CNN RGB bf16": "tab:orange",
    "DrQ CNN RGB DrQ init": "darkred",
    "DrQ PointNet one-hot walls cropped": "tab:cyan",
    "DrQ PointNet late fusion bf16": "tab:olive",
    "DrQ state": "tab:brown",
    "DrQ PointNet one-hot batch 128": "tab:pink",
    "SAC PointNet one-hot": "tab:gray",
}


#: The columns of the first grid, shown on every task ("-" where it has no run); every other agent is shown
#: where it ran
FIRST_GRID_AGENTS = ("DrQ PointNet one-hot", "DrQ PointNet late fusion", "DrQ CNN RGB")


def agent_names(results: dict[str, dict[str, list[dict[str, Any]]]]) -> list[str]:
    """The first grid's agents (:data:`FIRST_GRID_AGENTS`), then the other agents, the extra ones
    (:data:`PLANET100K_EXTRA_AGENTS`) and the state reference (:data:`PLANET100K_REFERENCE_AGENTS`) that
    have runs."""
    others = [name for name in PLANET100K_AGENTS if name not in FIRST_GRID_AGENTS]
    others += [name for agents in PLANET100K_EXTRA_AGENTS.values() for name in agents]
    others += list(PLANET100K_REFERENCE_AGENTS)
    ran = {agent for by_agent in results.values() for agent in by_agent}
    return [*FIRST_GRID_AGENTS, *(name for name in others if f"{name} 3 frames" in ran)]


def table(results: dict[str, dict[str, list[dict[str, Any]]]], random: dict[str, float]) -> str:
    """Markdown: one row per task, one column per agent (final evaluation, mean ± std and seeds)."""
    agents = [f"{name} 3 frames" for name in agent_names(results)]
    header = ["task", *agents, "DrQ pixels 100k (published)", "random policy"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for task in [t for t in DRQ_PIXEL_100K if t in results]:
        cells = []
        for agent in agents:
            runs = results[task].get(agent, [])
            returns = [r["eval_return"] for r in runs]
            cells.append(f"{_mean_std(returns)} ({_seeds(runs)})" if runs else "-")
        drq = "{:.0f} ± {:.0f}".format(*DRQ_PIXEL_100K[task])
        lines.append(
            f"| {task} | " + " | ".join(cells) + f" | {drq} | {random.get(task, float('nan')):.0f} |"
        )
    return "\n".join(lines)


def goals(results: dict[str, dict[str, list[dict[str, Any]]]], random: dict[str, float]) -> list[str]:
    """The issue's goals, each with its numbers, on the tasks that were run."""

    def mean(task: str, agent: str) -> float | None:
        runs = results.get(task, {}).get(f"{agent} 3 frames", [])
        return float(np.mean([r["eval_return"] for r in runs])) if runs else None

    lines = []
    for task in ("reacher-easy", "ball_in_cup-catch"):
        drq, std = DRQ_PIXEL_100K[task]
        for agent in ("DrQ PointNet one-hot", "DrQ PointNet one-hot walls cropped"):  # the paper's, cropped
            value = mean(task, agent)
            if value is not None:
                verdict = "met" if value >= drq - std else "not met"
                name = agent.replace("DrQ PointNet one-hot", "one-hot PointNet")
                lines.append(f"{task}: {name} {value:.0f} >= DrQ pixels {drq:.0f} - {std:.0f}: {verdict}")
        point = mean(task, "DrQ PointNet one-hot")
        for cnn_name in CNN_AGENTS:  # the paper's finding at these sizes: point clouds >= images here
            cnn = mean(task, cnn_name)
            if point is not None and cnn is not None:
                verdict = "met" if point >= cnn else "not met"
                versus = cnn_name.replace("DrQ CNN RGB", "CNN")
                lines.append(f"{task}: one-hot PointNet {point:.0f} >= {versus} {cnn:.0f}: {verdict}")
    temporal = {name: mean("cheetah-run", name) for name in TEMPORAL_AGENTS}
    ran = {name: value for name, value in temporal.items() if value is not None}
    best = max(ran, key=lambda name: ran[name]) if ran else None
    for cnn_name in CNN_AGENTS:  # the CNN, and its bf16 run where there is one
        cnn = mean("cheetah-run", cnn_name)
        if best is not None and cnn is not None:
            verdict = "met" if ran[best] >= cnn else "not met"
            versus = f"{cnn_name.replace('DrQ CNN RGB', 'CNN')} {cnn:.0f}"
            claim = f"best temporal PointNet ({best}) {ran[best]:.0f} >= {versus}"
            lines.append(f"cheetah-run: {claim}: {verdict}")
    for task, by_agent in results.items():
        for agent, runs in by_agent.items():
            if agent.removesuffix(" 3 frames") in POINT_AGENTS:
                value = float(np.mean([r["eval_return"] for r in runs]))
                above = value > random[task] + 0.05 * (1000 - random[task])
                lines.append(
                    f"{task} {agent}: {value:.0f} vs random {random[task]:.0f}: "
                    f"{'above' if above else 'AT'} the random level"
                )
    return lines


def plot(
    results: dict[str, dict[str, list[dict[str, Any]]]], random: dict[str, float], path: str | Path
) -> Path:
    """Evaluation return against simulator steps, one panel per task; DrQ's published 100k score (dashed,
    its std shaded at 100k) and the random policy (dotted)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = [t for t in DRQ_PIXEL_100K if t in results]
    cols = min(3, len(tasks))
    rows = -(-len(tasks) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.4 * rows), squeeze=False)
    colors = {name: AGENT_COLORS[name] for name in agent_names(results)}
    for ax, task in zip(axes.flat, tasks, strict=False):
        for name, color in colors.items():
            curves = [r["curve"] for r in results[task].get(f"{name} 3 frames", []) if "curve" in r]
            if not curves:
                continue
            length = min(len(c[0]) for c in curves)
            steps = curves[0][0][:length]
            values = np.stack([c[1][:length] for c in curves])
            mean, std = values.mean(0), values.std(0)
            ax.plot(steps, mean, color=color, marker="o", markersize=3, label=f"{name} ({len(curves)})")
            ax.fill_between(steps, mean - std, mean + std, color=color, alpha=0.2)
        drq, drq_std = DRQ_PIXEL_100K[task]
        ax.axhline(drq, color="black", linestyle="--", linewidth=1, label="DrQ pixels 100k (published)")
        ax.errorbar([100_000], [drq], yerr=[drq_std], color="black", capsize=3)
        if task in random:
            ax.axhline(random[task], color="grey", linestyle=":", linewidth=1, label="random policy")
        ax.set_title(task)
        ax.set_xlabel("simulator steps")
        ax.set_ylabel("evaluation return")
        ax.set_ylim(0, 1000)
        ax.set_xlim(0, 105_000)
    for ax in list(axes.flat)[len(tasks) :]:
        ax.axis("off")
    for ax in list(axes.flat)[: len(tasks)]:  # each panel names its own agents and their seeds
        ax.legend(fontsize=6, loc="upper left")
    fig.suptitle("PlaNet-100k on a 2-core CPU\nmean ± std over seeds (their number in brackets)", fontsize=9)
    return save_figure(fig, path, dpi=110)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("out", help="the planet-100k experiment's output folder")
    args = parser.parse_args(argv)
    results = collect(args.out)
    if not results:
        raise SystemExit(f"no finished planet-100k run in {args.out}")
    random = random_returns(sorted(results), args.out)
    text = table(results, random)
    figure = plot(results, random, Path(args.out) / "planet100k_curves.png")
    report = "\n".join([text, "", *(f"- {line}" for line in goals(results, random))])
    (Path(args.out) / "planet100k_table.md").write_text(report + "\n")
    print(report)
    print(f"figure: {figure}")


if __name__ == "__main__":
    main()
