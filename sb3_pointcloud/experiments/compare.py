"""Compare finished runs across folders: the table and bar chart of an ablation.

``python -m sb3_pointcloud.experiments.compare "1 update per step=runs/mr3d" "2 updates=runs/mr3d-utd2"
--metric eval_distance --reference "geometric policy=0.17" --out comparison.png [--table comparison.md]``

Each ``NAME=FOLDER`` is one row: every ``done.json`` under ``FOLDER`` (the runner's ``seed_N`` folders, at
any depth) is one seed of it, and all of them must be runs of the same agent label and budget, so that a
row never mixes two agents silently. The rows are the variants of an ablation: the same agent run with
``--hp`` overrides into separate ``--out`` folders, or run folders copied into ``docs/results/``. It prints
(and with ``--table`` writes) a Markdown table of ``metric`` per row (mean ± std over seeds, each seed, the
overrides that differ from the first row, the wall time per run) and draws ``--out``: one bar per row (mean,
std as error bar, each seed as a dot) and each ``--reference`` as a dashed line.

Besides the keys of ``done.json``, ``--metric eval_return_last_K`` is the mean return of a run's last ``K``
evaluations (its ``evaluations.npz``): steadier than the final one where a policy's evaluations swing by a
whole success between two of them (ball_in_cup's catches).
"""

from __future__ import annotations

import argparse
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sb3_pointcloud.common.plotting import save_figure
from sb3_pointcloud.experiments.runner import DONE


@dataclass
class Row:
    """The finished seeds of one variant: their ``done.json`` (and ``config.json`` where present)."""

    name: str
    folder: Path
    results: list[dict[str, Any]]
    overrides: dict[str, Any] = field(default_factory=dict)
    #: whether the seeds were run with different overrides (then :attr:`overrides` is the first seed's)
    mixed_overrides: bool = False
    #: the first seed's resolved hyperparameters (``config.json``'s ``hyperparams``) with its env kwargs,
    #: ``None`` where a seed's config predates them
    hyperparams: dict[str, Any] | None = None
    #: whether the seeds resolved different hyperparameters or env kwargs
    mixed_hyperparams: bool = False

    def values(self, metric: str) -> list[float]:
        last = re.fullmatch(r"eval_return_last_(\d+)", metric)
        if last:
            return [last_evaluations_mean(Path(r["path"]), int(last.group(1))) for r in self.results]
        missing = [r["path"] for r in self.results if metric not in r]
        if missing:
            raise ValueError(
                f"{self.name!r}: no {metric!r} in {missing[0]} (metrics: {_metrics(self.results)})"
            )
        return [float(r[metric]) for r in self.results]


def _metrics(results: Sequence[dict[str, Any]]) -> str:
    keys = sorted(k for k in results[0] if isinstance(results[0][k], (int, float)) and k != "seed")
    return ", ".join([*keys, "eval_return_last_K"])


def last_evaluations_mean(run: Path, k: int) -> float:
    """The mean return of the last ``k`` evaluations of a run (each the mean over its episodes)."""
    path = run / "evaluations.npz"
    if not path.is_file():
        raise FileNotFoundError(f"eval_return_last_{k}: no {path} (the run's evaluations)")
    returns = np.load(path)["results"]
    if k < 1 or len(returns) < k:
        raise ValueError(
            f"eval_return_last_{k}: {path} holds {len(returns)} evaluations, need k in 1..{len(returns)}"
        )
    return float(returns[-k:].mean())


def parse_assignment(text: str) -> tuple[str, str]:
    """``"NAME=VALUE"`` -> ``(NAME, VALUE)``, split at the last ``=`` (names may hold ``=``, values not)."""
    name, sep, value = text.rpartition("=")
    if not sep or not name.strip() or not value.strip():
        raise ValueError(f"expected NAME=VALUE, got {text!r}")
    return name.strip(), value.strip()


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is not valid JSON: {error}") from error


def load_row(name: str, folder: str | Path) -> Row:
    """The seeds under ``folder``; a clear error for a folder without finished runs, or with runs of two
    agents or budgets."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{name!r}: no folder {folder}")
    paths = sorted(folder.rglob(DONE))
    if not paths:
        raise FileNotFoundError(f"{name!r}: no finished run ({DONE}) under {folder}")
    results, overrides, resolved = [], [], []
    for path in paths:
        results.append({**_read_json(path), "path": str(path.parent)})
        config_path = path.with_name("config.json")
        config = _read_json(config_path) if config_path.exists() else {}
        agent = config.get("agent", {})
        # the env kwargs (e.g. --env-kwargs) count as overrides too: ``env_kwargs.<key>``
        agent_overrides = agent.get("overrides", {})
        env_kwargs = {**agent_overrides.get("env_kwargs", {}), **agent.get("env_kwargs", {})}
        overrides.append({**agent_overrides, "env_kwargs": env_kwargs})
        hyperparams = config.get("hyperparams")
        resolved.append(None if hyperparams is None else {**hyperparams, "env_kwargs": env_kwargs})
    kinds = {(r.get("label"), r.get("timesteps")) for r in results}
    if len(kinds) > 1:
        listed = "; ".join(f"{label} at {steps} steps" for label, steps in sorted(kinds, key=str))
        raise ValueError(f"{name!r}: the runs under {folder} are of different agents or budgets: {listed}")
    seeds = [r.get("seed") for r in results]
    if len(set(seeds)) < len(seeds):
        raise ValueError(f"{name!r}: a seed appears twice under {folder} ({sorted(seeds, key=str)})")
    return Row(
        name,
        folder,
        results,
        overrides[0],
        any(o != overrides[0] for o in overrides),
        resolved[0] if all(r is not None for r in resolved) else None,
        any(r != resolved[0] for r in resolved),
    )


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in d.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def differing_overrides(rows: Sequence[Row]) -> list[str]:
    """Per row, what differs from the first row, as ``key=value`` (``"-"`` where nothing does): the resolved
    hyperparameters and env kwargs where every row's configs hold them (a zoo default changed between the
    rows, or the same values reached by ``--hp`` and by the zoo entry, show as what they are), else the
    agents' overrides."""
    resolved = all(row.hyperparams is not None for row in rows)

    def settings(row: Row) -> dict[str, Any]:
        return _flat(row.hyperparams if resolved and row.hyperparams is not None else row.overrides)

    base = settings(rows[0])
    cells = []
    for row in rows:
        flat = settings(row)
        keys = sorted(k for k in set(flat) | set(base) if flat.get(k) != base.get(k))
        cell = ", ".join(f"{k}={flat.get(k, '(default)')}" for k in keys) or "-"
        mixed = row.mixed_hyperparams if resolved else row.mixed_overrides
        cells.append(cell + (" (the seeds' overrides differ)" if mixed else ""))
    return cells


def table(rows: Sequence[Row], metric: str, references: Sequence[tuple[str, float]] = ()) -> str:
    """The Markdown table of ``metric`` per row (mean ± std over seeds, population std as the runner's)."""
    lines = [
        f"| variant | agent, steps | seeds | {metric} | per seed | overrides vs the first row "
        "| wall per run (min) |",
        "|---|---|---|---|---|---|---|",
    ]
    for row, changed in zip(rows, differing_overrides(rows), strict=True):
        values = row.values(metric)
        first = row.results[0]
        by_seed = sorted(zip([int(r.get("seed", -1)) for r in row.results], values, strict=True))
        per_seed = ", ".join(f"{v:.2f}" for _, v in by_seed)
        walls = [r["wall_s"] / 60 for r in row.results if "wall_s" in r]
        wall = f"{min(walls):.1f}-{max(walls):.1f}" if walls else "-"
        lines.append(
            f"| {row.name} | {first.get('label')}, {first.get('timesteps')} | {len(values)} | "
            f"{np.mean(values):.2f} ± {np.std(values):.2f} | {per_seed} | {changed} | {wall} |"
        )
    lines += [f"| {name} (reference) | | | {value:.2f} | | | |" for name, value in references]
    return "\n".join(lines) + "\n"


def plot(
    rows: Sequence[Row],
    metric: str,
    output: str | Path,
    references: Sequence[tuple[str, float]] = (),
    title: str = "",
) -> Path:
    """One horizontal bar per row (mean over seeds, std as error bar, each seed a dot), the references as
    dashed vertical lines; written to ``output`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    label_width = 0.075 * max(len(row.name) for row in rows)  # inches for the longest row name
    fig, ax = plt.subplots(figsize=(6 + label_width, 0.5 * len(rows) + 1.6))
    per_row = [row.values(metric) for row in rows]
    y = np.arange(len(rows))[::-1]
    for yi, values in zip(y, per_row, strict=True):
        ax.barh(yi, np.mean(values), xerr=np.std(values), color="tab:blue", alpha=0.45, capsize=3)
        ax.plot(values, np.full(len(values), yi), "o", color="tab:blue", ms=4)
        right = max(np.mean(values) + np.std(values), max(values))  # the label right of bar and dots
        ax.annotate(
            f"{np.mean(values):.2f} ({len(values)})",
            (right, yi),
            xytext=(6, -3),
            textcoords="offset points",
            fontsize=8,
        )
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"][1:]
    for i, (name, value) in enumerate(references):
        color = colors[i % len(colors)]
        ax.axvline(value, ls="--", color=color, label=f"{name}: {value:.2f}")
    ax.set_yticks(y, [row.name for row in rows])
    ax.set_xlabel(f"{metric} (mean ± std over seeds; dots: seeds)")
    largest = max(max(values) for values in per_row)
    ax.set_xlim(0, 1.15 * max([largest, *(value for _, value in references)]))  # room for the labels
    if references:
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the bars, never on them
    ax.set_title(title or metric)
    return save_figure(fig, output, dpi=120)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("rows", nargs="+", metavar="NAME=FOLDER", help="a variant and its run folder")
    parser.add_argument(
        "--metric",
        default="eval_return",
        help="a key of done.json, or eval_return_last_K (default: eval_return)",
    )
    parser.add_argument(
        "--reference",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a reference value drawn as a dashed line (repeatable)",
    )
    parser.add_argument("--out", default="comparison.png", help="the bar chart (PNG)")
    parser.add_argument("--table", default=None, help="also write the Markdown table here")
    parser.add_argument("--title", default="")
    args = parser.parse_args(argv)
    try:
        rows = [load_row(*parse_assignment(text)) for text in args.rows]
        references = [(name, float(value)) for name, value in map(parse_assignment, args.reference)]
        text = table(rows, args.metric, references)
    except (ValueError, FileNotFoundError) as error:
        parser.error(str(error))
    print(text, end="", flush=True)
    if args.table:
        Path(args.table).parent.mkdir(parents=True, exist_ok=True)
        Path(args.table).write_text(text)
    figure = plot(rows, args.metric, args.out, references, args.title)
    print(f"wrote {figure}", flush=True)
    return {"rows": rows, "table": text, "figure": figure}


if __name__ == "__main__":
    main()
