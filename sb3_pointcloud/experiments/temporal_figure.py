"""Figure and table of the ``temporal`` experiments: distance against the number of frames, per encoder.

``python -m sb3_pointcloud.experiments.temporal_figure runs/temporal`` reads the ``summary.json`` the runner
wrote and draws one line per encoder (mean ± std over seeds of the evaluation distance on MovingReacher3D),
with the reference policies as horizontal lines, into ``frames.png``; it prints the table of the gains from
1 to 2 frames that the issue's goals are about. ``--experiment temporal-chase`` does the same for the
multi-step chase, where the distance is the mean per step (minus the return over the episode's steps).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from sb3_pointcloud.common.plotting import save_figure
from sb3_pointcloud.common.reference_policies import ZERO_ACTION_REFERENCE
from sb3_pointcloud.experiments.configs import EXPERIMENTS, frames_label
from sb3_pointcloud.experiments.hyperparams import agent_hyperparams
from sb3_pointcloud.experiments.schema import AgentConfig

ENCODER_NAMES = {
    "cnn": "RGB-D CNN (channel stacking)",
    "pointnet": "PointNet one-hot (paper)",
    "pointnet_late": "PointNet late fusion",
    "pointnet_motion": "PointNet motion",
    "pointnet_keypoints": "PointNet keypoints",
    "state": "true state (MLP, the reference)",
}


def _encoder(agent: AgentConfig) -> str:
    hp, _, _ = agent_hyperparams(agent)
    if hp["policy"] == "MlpPolicy":
        return "state"
    return str(hp["policy_kwargs"].get("features_extractor_class", "pointnet"))


def distances_by_frames(
    summary: dict[str, Any], experiment: str = "temporal"
) -> dict[str, dict[int, list[float]]]:
    """``{encoder: {frames: [eval distance per seed]}}`` of the MovingReacher3D agents with finished runs
    (the chase: the mean distance per step, ``-return / episode_steps``)."""
    table: dict[str, dict[int, list[float]]] = {}
    for agent in EXPERIMENTS[experiment].agents:
        row = summary["rows"].get(agent.label)
        if "MovingReacher3D" not in agent.env_id or not row or "eval_distance" not in row:
            continue
        steps = episode_steps(agent)
        values = row["eval_distance"] if steps == 1 else [-r / steps for r in row["eval_return"]]
        table.setdefault(_encoder(agent), {})[int(agent.env_kwargs["frame_stack"])] = list(values)
    return table


def episode_steps(agent: AgentConfig) -> int:
    return int(agent.env_kwargs.get("episode_steps", 1))


def gains_table(table: dict[str, dict[int, list[float]]]) -> str:
    """Markdown: mean distance per frame count and the gain (reduction) from 1 to 2 frames, per encoder."""
    frames = sorted({k for by_k in table.values() for k in by_k})
    lines = [
        "| encoder | " + " | ".join(f"{frames_label(k)} (m)" for k in frames) + " | gain 1 → 2 (m) |",
        "|---|" + "---|" * (len(frames) + 1),
    ]
    for encoder, by_k in table.items():
        cells = [f"{np.mean(by_k[k]):.2f} ± {np.std(by_k[k]):.2f}" if k in by_k else "-" for k in frames]
        gain = f"{np.mean(by_k[1]) - np.mean(by_k[2]):.2f}" if 1 in by_k and 2 in by_k else "-"
        lines.append(f"| {ENCODER_NAMES.get(encoder, encoder)} | " + " | ".join(cells) + f" | {gain} |")
    return "\n".join(lines)


def plot_frames(summary: dict[str, Any], path: str | Path, experiment: str = "temporal") -> Path:
    """Distance against frames per encoder, with the reference policies; written to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = distances_by_frames(summary, experiment)
    steps = max(episode_steps(a) for a in EXPERIMENTS[experiment].agents if "MovingReacher3D" in a.env_id)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for encoder, by_k in table.items():
        ks = sorted(by_k)
        means = [np.mean(by_k[k]) for k in ks]
        stds = [np.std(by_k[k]) for k in ks]
        ax.errorbar(ks, means, yerr=stds, marker="o", capsize=3, label=ENCODER_NAMES.get(encoder, encoder))
    worst = max((np.mean(v) for by_k in table.values() for v in by_k.values()), default=0.0)
    for i, (name, value) in enumerate(summary.get("references", {}).items()):
        if name.startswith(("random", ZERO_ACTION_REFERENCE)) and -value / steps > 1.2 * worst:
            continue  # far above every agent, off the useful scale; in the table
        ax.axhline(-value / steps, color="grey", linestyle=["--", ":", "-."][i % 3], linewidth=1, label=name)
    ax.set_xlabel("stacked frames")
    ax.set_xticks(sorted({k for by_k in table.values() for k in by_k}))
    what = "final distance to the goal" if steps == 1 else "mean distance per step"
    ax.set_ylabel(f"{what} (m), lower is better")
    ax.set_title(f"MovingReacher3D{' chase' if steps > 1 else ''}: mean ± std over seeds")
    ax.legend(fontsize=8)
    return save_figure(fig, path, dpi=120)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description="Distance vs frames per encoder, 'temporal' experiment (reads <out>/summary.json).",
        epilog="example: python -m sb3_pointcloud.experiments.temporal_figure runs/temporal",
    )
    parser.add_argument("out", help="the experiment's output folder")
    parser.add_argument("--png", default=None, help="figure path (default <out>/frames.png)")
    parser.add_argument("--experiment", default="temporal", choices=["temporal", "temporal-chase"])
    args = parser.parse_args(argv)
    summary = json.loads((Path(args.out) / "summary.json").read_text())
    path = plot_frames(summary, args.png or Path(args.out) / "frames.png", args.experiment)
    print(gains_table(distances_by_frames(summary, args.experiment)))
    print(f"figure: {path}")


if __name__ == "__main__":
    main()
