"""Learning curves from SB3 ``Monitor`` CSV files: mean ± std over seeds, written as PNG."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def load_monitor(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """``(timesteps, episode_returns)`` of one ``*.monitor.csv`` (timesteps = cumulative episode lengths)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"Monitor file not found: {path}")
    data = np.genfromtxt(path, delimiter=",", skip_header=2, ndmin=2)
    if data.size == 0:
        return np.zeros(0), np.zeros(0)
    returns, lengths = data[:, 0], data[:, 1]
    return np.cumsum(lengths), returns


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average (the first points average what exists so far)."""
    if window <= 1 or len(values) == 0:
        return values
    csum = np.cumsum(np.insert(values, 0, 0.0))
    idx = np.arange(1, len(values) + 1)
    start = np.maximum(idx - window, 0)
    return (csum[idx] - csum[start]) / (idx - start)


def curve_over_seeds(
    paths: Sequence[str | os.PathLike], smoothing: int = 10, points: int = 200
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smoothed returns of each seed interpolated on a common timestep grid → (grid, mean, std)."""
    curves = [load_monitor(p) for p in paths]
    curves = [(t, smooth(r, smoothing)) for t, r in curves if len(t)]
    if not curves:
        raise ValueError(f"No finished episode in {list(map(str, paths))}")
    end = min(t[-1] for t, _ in curves)
    start = max(t[0] for t, _ in curves)
    grid = np.linspace(start, end, points) if end > start else np.array([end])
    stacked = np.stack([np.interp(grid, t, r) for t, r in curves])
    return grid, stacked.mean(0), stacked.std(0)


def save_figure(fig: Any, path: str | os.PathLike, dpi: int | None = None) -> Path:
    """Lay out, write (PNG, its folder made) and close a matplotlib figure; returns the path."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def plot_learning_curves(
    runs: Mapping[str, Sequence[str | os.PathLike]],
    output: str | os.PathLike,
    title: str = "",
    smoothing: int = 10,
    ylabel: str = "episode return",
    normalize: tuple[float, float] | None = None,
    references: Mapping[str, float] | None = None,
) -> Path:
    """Plot one mean ± std band per label (its list holds one monitor file per seed); returns the PNG path.

    ``references`` draws labelled horizontal lines (e.g. a random policy's return).
    ``normalize=(low, high)`` plots ``(return - low) / (high - low)`` (e.g. ``(0, 1000)`` for DMC)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for label, paths in runs.items():
        grid, mean, std = curve_over_seeds(paths, smoothing)
        if normalize is not None:
            low, high = normalize
            mean, std = (mean - low) / (high - low), std / (high - low)
        seeds = f" ({len(paths)} seeds)" if len(paths) > 1 else ""
        ax.plot(grid, mean, label=label + seeds)
        ax.fill_between(grid, mean - std, mean + std, alpha=0.25)
    for i, (label, value) in enumerate((references or {}).items()):
        ax.axhline(value, color="grey", linestyle=("--", ":", "-.")[i % 3], linewidth=1.2, label=label)
    ax.set_xlabel("environment steps")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    return save_figure(fig, output)
