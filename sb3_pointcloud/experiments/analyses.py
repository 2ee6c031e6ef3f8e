"""The analysis experiments: value robustness, max-pool contributions and point statistics.

Paper: "On the Efficacy of 3D Point Cloud Reinforcement Learning", https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from sb3_pointcloud.envs.ids import dmc_env_id
from sb3_pointcloud.experiments.hyperparams import DEFAULT_ZOO_DIR, agent_hyperparams
from sb3_pointcloud.experiments.runner import get_algo, is_done, run_dir
from sb3_pointcloud.experiments.schema import AgentConfig, ExperimentConfig
from sb3_pointcloud.registry import make_env


def collect_observations(env: Any, n: int, seed: int = 20_000) -> np.ndarray | dict[str, np.ndarray]:
    """``n`` reset observations (seeds ``seed .. seed + n - 1``), stacked along a new batch axis.

    Envs built from the same seed show the same scenes in every observation mode (Reacher3D samples its
    state before rendering), so agents of different modes are compared on the same states."""
    obs = [env.reset(seed=seed + i)[0] for i in range(n)]
    if isinstance(obs[0], dict):
        return {k: np.stack([o[k] for o in obs]) for k in obs[0]}
    return np.stack(obs)


def metres_per_pixel(env: Any, n: int = 32, seed: int = 20_000) -> float:
    """Lateral metres covered by one pixel at the depth of the coloured objects (mean over ``n`` scenes):
    ``depth / f_x``. Converts image shifts to point shifts (the paper quotes 1 px ≈ 0.027 m for its task)."""
    values = []
    base = env.unwrapped
    for i in range(n):
        env.reset(seed=seed + i)
        for frame in base.render_camera_frames():
            rgb = frame.rgb.astype(int)
            coloured = (rgb.max(-1) - rgb.min(-1) > 40) & np.isfinite(frame.depth)
            if coloured.any():
                values.append(float(np.mean(frame.depth[coloured]) / frame.intrinsics[0, 0]))
    if not values:
        raise ValueError("No coloured object pixels found to measure the pixel size")
    return float(np.mean(values))


def load_model(
    agent: AgentConfig, path: str | os.PathLike, zoo_dir: str | os.PathLike = DEFAULT_ZOO_DIR
) -> tuple[Any, Any]:
    """The trained model of a finished run and a fresh env of the agent."""
    from sb3_pointcloud.registry import register_all

    register_all()
    _, settings, _ = agent_hyperparams(agent, Path(zoo_dir))
    env = make_env(agent.env_id, settings["env_kwargs"], settings["env_wrapper"])
    algo: Any = get_algo(agent.algo)
    model = algo.load(Path(path) / "model.zip", device="cpu")
    return model, env


def run_robustness(
    exp: ExperimentConfig,
    out: str | os.PathLike,
    seeds: int,
    zoo_dir: str | os.PathLike = DEFAULT_ZOO_DIR,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """``q_robustness`` of each trained agent (every finished seed; averaged), table + PNG in ``out``."""
    from sb3_pointcloud.analysis.robustness import (
        observation_kind,
        plot_robustness,
        q_robustness,
        robustness_markdown,
    )

    out = Path(out)
    n_obs = int(exp.extra.get("n_observations", 256))
    tables: dict[str, list[dict[str, Any]]] = {}
    m_per_px = None
    for agent in exp.agents:
        per_seed = []
        for seed in range(seeds):
            path = run_dir(out, agent, seed)
            if not is_done(path):
                continue
            model, env = load_model(agent, path, zoo_dir)
            image = observation_kind(model.observation_space) == "image"
            shifts = exp.extra["pixel_shifts"] if image else exp.extra["point_shifts"]
            if image and m_per_px is None and hasattr(env.unwrapped, "render_camera_frames"):
                m_per_px = metres_per_pixel(env)
            per_seed.append(q_robustness(model, collect_observations(env, n_obs), shifts))
            env.close()
        if not per_seed:
            log(f"  robustness: no finished run of {agent.label}")
            continue
        rows = []
        for i, row in enumerate(per_seed[0]):
            merged = dict(row)
            for key in ("rel_change", "rel_change_median", "abs_change", "q_abs"):
                merged[key] = float(np.mean([t[i][key] for t in per_seed]))
            # std across observations pooled with the spread across seeds
            merged["rel_change_std"] = float(
                np.sqrt(np.mean([t[i]["rel_change_std"] ** 2 for t in per_seed]))
            )
            merged["seeds"] = len(per_seed)
            rows.append(merged)
        tables[agent.label] = rows
    figure = plot_robustness(
        tables,
        out / "robustness.png",
        metres_per_pixel=m_per_px,
        title=f"{exp.name}: critic |ΔQ/Q| under input shifts",
    )
    plot_robustness(
        tables,
        out / "robustness_abs.png",
        metres_per_pixel=m_per_px,
        title=f"{exp.name}: critic |ΔQ| under input shifts",
        metric="abs_change",
    )
    text = (
        f"# {exp.name}\n\n{exp.description}\n\n{n_obs} observations (reset seeds 20000+), "
        "deterministic policy actions of the unshifted observations; Q = min over the critic heads."
        + (f" One pixel ≈ {m_per_px:.3f} m at the objects' depth." if m_per_px else "")
        + "\n\n"
        + robustness_markdown(tables, m_per_px)
    )
    (out / "robustness.md").write_text(text)
    (out / "robustness.json").write_text(
        json.dumps({"metres_per_pixel": m_per_px, "tables": tables}, indent=2)
    )
    return {"figure": str(figure), "tables": tables, "metres_per_pixel": m_per_px}


def run_maxpool(
    exp: ExperimentConfig,
    out: str | os.PathLike,
    zoo_dir: str | os.PathLike = DEFAULT_ZOO_DIR,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Max-pool contribution masks of the first agent's seed-0 model on a few scenes, rendered as PNGs.

    Points are also split by colour (red agent sphere / green target sphere, from the rgb channels)."""
    from sb3_pointcloud.analysis.maxpool import maxpool_contributions, render_contributions

    out = Path(out)
    agent = exp.agents[0]
    path = run_dir(out, agent, 0)
    if not is_done(path):
        raise RuntimeError(f"maxpool: no finished run at {path}")
    model, env = load_model(agent, path, zoo_dir)
    n = int(exp.extra.get("n_frames", 4))
    obs = collect_observations(env, n)
    points = obs["points"] if isinstance(obs, dict) else obs
    counts = maxpool_contributions(model, points, return_counts=True)
    views = [tuple(v) for v in exp.extra.get("views", [(25.0, -60.0)])]
    stats = []
    figures = []
    for i in range(n):
        mask = counts[i] > 0
        # distinct positions (padding repeats points): a position contributes if any of its copies does
        xyz, first, inverse = np.unique(points[i][:, :3], axis=0, return_index=True, return_inverse=True)
        won = np.zeros(len(xyz), dtype=bool)
        np.logical_or.at(won, inverse.reshape(-1), mask)
        rgb = points[i][first, 3:6]
        red = rgb[:, 0] > rgb[:, 1] if rgb.shape[1] == 3 else np.zeros(len(xyz), dtype=bool)
        stats.append(
            dict(
                frame=i,
                points=len(mask),
                distinct_points=len(xyz),
                contributing=int(won.sum()),
                contributing_agent_sphere=int((won & red).sum()),
                contributing_target_sphere=int((won & ~red).sum()),
                agent_sphere_points=int(red.sum()),
                target_sphere_points=int((~red).sum()),
                max_dims_won_by_one_point=int(counts[i].max()),
                feature_dims=int(counts[i].sum()),
            )
        )
        figures.append(
            str(
                render_contributions(
                    points[i], mask, out / f"maxpool_{i}.png", views=views, title=f"{agent.label}, scene {i}"
                )
            )
        )
    env.close()
    lines = [
        "| scene | points (distinct) | distinct contributing | on agent (red) sphere | on target (green) "
        "sphere | max dims won by one point |",
        "|---|---|---|---|---|---|",
    ]
    for s in stats:
        lines.append(
            f"| {s['frame']} | {s['points']} ({s['distinct_points']}) | {s['contributing']} "
            f"| {s['contributing_agent_sphere']} of {s['agent_sphere_points']} "
            f"| {s['contributing_target_sphere']} of {s['target_sphere_points']} "
            f"| {s['max_dims_won_by_one_point']} of {s['feature_dims']} |"
        )
    (out / "maxpool.md").write_text(f"# {exp.name}\n\n{exp.description}\n\n" + "\n".join(lines) + "\n")
    (out / "maxpool.json").write_text(json.dumps(stats, indent=2))
    return {"figures": figures, "stats": stats}


def run_point_stats(
    exp: ExperimentConfig, out: str | os.PathLike, log: Callable[[str], None] = print
) -> dict[str, Any]:
    """Mean ± std of agent / ground points per frame before sampling for the DMC tasks (random policy)."""
    from sb3_pointcloud.envs.stats import point_statistics

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    frames = int(exp.extra.get("frames", 100))
    episodes = int(exp.extra.get("episodes", 1))
    rows = {}
    lines = [
        "| task | agent points / frame | ground points / frame | agent target | ground target | frames |",
        "|---|---|---|---|---|---|",
    ]
    for domain, task in exp.extra["tasks"]:
        stats = point_statistics(dmc_env_id(domain, task), episodes=episodes, steps=frames - 1, seed=0)
        rows[f"{domain}-{task}"] = {k: vars(v) for k, v in stats.items()}
        a, g = stats.get("agent"), stats.get("ground")

        def cell(s: Any) -> str:
            return "-" if s is None else f"{s.mean:.0f} ± {s.std:.0f} (min {s.min}, max {s.max})"

        lines.append(
            f"| {domain}-{task} | {cell(a)} | {cell(g)} | {a.target if a else '-'} "
            f"| {g.target if g else '-'} | {episodes * frames} |"
        )
        log(f"  point-stats {domain}-{task}: agent {cell(a)}, ground {cell(g)}")
    text = (
        f"# {exp.name}\n\n{exp.description}\n\nRandom-policy frames ({episodes} episode(s) x {frames} "
        "frames incl. the reset frame), 84x84 camera 0, after the 10 m clip and ground split, "
        "before sampling.\n\n" + "\n".join(lines) + "\n"
    )
    (out / "point_stats.md").write_text(text)
    (out / "point_stats.json").write_text(json.dumps(rows, indent=2))
    return rows
