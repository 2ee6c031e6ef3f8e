"""Representational robustness of a critic under input shifts: ``|ΔQ / Q|``.

"On the Efficacy of 3D Point Cloud Reinforcement Learning" (https://arxiv.org/abs/2306.06799), Sec. 4.2 and
the figure "Value network robustness under random shift": shift every point of a cloud by
``[Δx, Δx, Δx]`` (or an image by ``Δ`` pixels along both axes), keep the policy's action of the unshifted
observation, and measure the relative change of the critic's value. The paper finds PointNet critics barely
move, SparseConvNet and CNN critics much more, which is why augmentation helps the latter two.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first

from sb3_pointcloud.common.preprocessing import is_point_cloud_space, visual_key

PAPER_URL = "https://arxiv.org/abs/2306.06799"

Obs = np.ndarray | dict[str, np.ndarray]
TensorObs = th.Tensor | dict[str, th.Tensor]


def _policy(model: BaseAlgorithm | BasePolicy) -> BasePolicy:
    return model.policy if isinstance(model, BaseAlgorithm) else model


def _visual(space: spaces.Space) -> tuple[str | None, spaces.Space]:
    """Key (``None`` for a plain Box) and space of the visual entry of an observation space."""
    if isinstance(space, spaces.Dict):
        key = visual_key(space)
        return key, space[key]
    return None, space


def observation_kind(space: spaces.Space) -> str:
    """``"points"`` for a point-cloud space (or Dict with one), ``"image"`` for images, else a ValueError."""
    _, sub = _visual(space)
    if is_point_cloud_space(sub):
        return "points"
    if isinstance(sub, spaces.Box) and len(sub.shape) == 3 and is_image_space(sub, check_channels=False):
        return "image"
    raise ValueError(f"q_robustness needs point-cloud or image observations, got {space}")


def shift_image(
    images: th.Tensor, shift: int, channels_first: bool = True, mode: str = "replicate"
) -> th.Tensor:
    """Translate a batch of images by ``shift`` pixels down and right (negative: up and left).

    :param images: ``(B, C, H, W)`` (or ``(B, H, W, C)`` with ``channels_first=False``), any dtype.
    :param shift: pixels along both image axes.
    :param mode: ``"replicate"`` (the border pixels fill the gap, like DrQ's padded shift) or ``"roll"``
        (wrap around, ``torch.roll``).
    """
    h_axis, w_axis = (-2, -1) if channels_first else (-3, -2)
    if mode == "roll":
        return th.roll(images, shifts=(shift, shift), dims=(h_axis, w_axis))
    if mode != "replicate":
        raise ValueError(f"mode must be 'replicate' or 'roll', got {mode!r}")
    h, w = images.shape[h_axis], images.shape[w_axis]
    rows = (th.arange(h, device=images.device) - shift).clamp(0, h - 1)
    cols = (th.arange(w, device=images.device) - shift).clamp(0, w - 1)
    return images.index_select(h_axis % images.dim(), rows).index_select(w_axis % images.dim(), cols)


def shift_observations(
    obs: TensorObs, shift: float, observation_space: spaces.Space, image_mode: str = "replicate"
) -> TensorObs:
    """Shift the visual entry of a batch: xyz (channels 0-2) by ``[shift] * 3`` for point clouds, or
    ``int(shift)`` pixels along both axes for images. Other entries (proprioception) are left unchanged."""
    key, sub = _visual(observation_space)
    x = obs[key] if isinstance(obs, dict) and key is not None else obs
    assert isinstance(x, th.Tensor)
    if observation_kind(observation_space) == "points":
        x = x.clone()
        x[..., :3] += shift
    else:
        x = shift_image(x, round(shift), is_image_space_channels_first(sub), image_mode)  # type: ignore[arg-type]
    if key is not None:
        assert isinstance(obs, dict)
        return {**obs, key: x}
    return x


def _batch(obs: Obs, start: int, stop: int) -> Obs:
    if isinstance(obs, dict):
        return {k: v[start:stop] for k, v in obs.items()}
    return obs[start:stop]


def _len(obs: Obs) -> int:
    return len(next(iter(obs.values()))) if isinstance(obs, dict) else len(obs)


def _repeat(obs: TensorObs, n: int) -> TensorObs:
    if isinstance(obs, dict):
        return {k: _repeat(v, n) for k, v in obs.items()}  # type: ignore[misc]
    return obs.repeat(n, *([1] * (obs.dim() - 1)))


def _q(policy: BasePolicy, obs: TensorObs, actions: th.Tensor) -> th.Tensor:
    """SAC's clipped double-Q estimate ``min_i Q_i(s, a)``, shape ``(B,)``."""
    critic: Any = policy.critic
    return th.cat(critic(obs, actions), dim=1).min(dim=1).values


def q_robustness(
    model: BaseAlgorithm | BasePolicy,
    observations: Obs,
    shifts: Sequence[float],
    n_action_samples: int = 0,
    batch_size: int = 256,
    image_mode: str = "replicate",
    eps: float = 1e-8,
) -> list[dict[str, Any]]:
    """Relative change ``|ΔQ / Q|`` of a SAC / DrQ critic when the input is shifted.

    For each shift ``Δ``: ``|Q(shift(s, Δ), a) - Q(s, a)| / |Q(s, a)|`` averaged over the observations and
    the policy's actions ``a ~ π(s)`` of the *unshifted* observations (so only the critic's view changes).
    ``Q`` is SAC's clipped double-Q estimate (min over the critic heads). Point clouds are shifted by
    ``[Δ, Δ, Δ]`` on their xyz channels (in the cloud's units, metres), images by ``Δ`` pixels along both
    axes (rounded to an integer; ``image_mode`` fills the border).

    Paper: https://arxiv.org/abs/2306.06799 (Sec. 4.2, figure "deltaQ").

    :param model: a trained SAC / DrQ model (or its policy) with ``policy.actor`` and ``policy.critic``.
    :param observations: a batch ``(B, *obs_shape)`` (or a dict of batches) as the env returns them.
    :param shifts: shifts ``Δ`` to evaluate (metres for clouds, pixels for images); include 0 as a check.
    :param n_action_samples: 0: the deterministic (mean) action; ``n > 0``: ``n`` sampled actions per
        observation.
    :param batch_size: observations per forward pass.
    :param image_mode: ``"replicate"`` or ``"roll"``, see :func:`shift_image`.
    :param eps: guards the division by ``|Q|``.
    :return: one row per shift: ``shift``, ``unit`` (``"m"`` or ``"px"``), ``rel_change`` (mean of
        ``|ΔQ/Q|``), ``rel_change_std``, ``rel_change_median``, ``abs_change`` (mean ``|ΔQ|``), ``q_abs``
        (mean ``|Q|``) and ``n`` (observation-action pairs).
    """
    policy = _policy(model)
    actor: Any = policy.actor
    space = policy.observation_space
    unit = "m" if observation_kind(space) == "points" else "px"
    was_training = policy.training
    policy.set_training_mode(False)
    rel: dict[float, list[th.Tensor]] = {float(s): [] for s in shifts}
    absolute: dict[float, list[th.Tensor]] = {float(s): [] for s in shifts}
    q_abs: list[th.Tensor] = []
    with th.no_grad():
        for start in range(0, _len(observations), batch_size):
            obs_t, _ = policy.obs_to_tensor(_batch(observations, start, start + batch_size))
            if n_action_samples > 0:
                obs_t = _repeat(obs_t, n_action_samples)
                actions, _ = actor.action_log_prob(obs_t)
            else:
                actions = actor(obs_t, deterministic=True)
            q0 = _q(policy, obs_t, actions)
            q_abs.append(q0.abs())
            for s in rel:
                dq = (_q(policy, shift_observations(obs_t, s, space, image_mode), actions) - q0).abs()
                absolute[s].append(dq)
                rel[s].append(dq / (q0.abs() + eps))
    policy.set_training_mode(was_training)
    q_mean = th.cat(q_abs).mean().item()
    rows = []
    for s in rel:
        r, a = th.cat(rel[s]), th.cat(absolute[s])
        rows.append(
            dict(
                shift=s,
                unit=unit,
                rel_change=r.mean().item(),
                rel_change_std=r.std().item() if len(r) > 1 else 0.0,
                rel_change_median=r.median().item(),
                abs_change=a.mean().item(),
                q_abs=q_mean,
                n=len(r),
            )
        )
    return rows


def robustness_markdown(
    tables: Mapping[str, Sequence[Mapping[str, Any]]], metres_per_pixel: float | None = None
) -> str:
    """Markdown table: one row per (agent, shift) with ``|ΔQ/Q|`` mean ± std, median, ``|ΔQ|`` and ``|Q|``."""
    lines = [
        "| agent | shift | ≈ shift (m) | mean \\|ΔQ/Q\\| ± std | median \\|ΔQ/Q\\| "
        "| mean \\|ΔQ\\| | mean \\|Q\\| |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, rows in tables.items():
        for row in rows:
            metres = row["shift"] * (metres_per_pixel or np.nan) if row["unit"] == "px" else row["shift"]
            lines.append(
                f"| {label} | {row['shift']:g} {row['unit']} | {metres:.3f} | {row['rel_change']:.4f} ± "
                f"{row['rel_change_std']:.4f} | {row['rel_change_median']:.4f} | {row['abs_change']:.4f} | "
                f"{row['q_abs']:.3f} |"
            )
    return "\n".join(lines) + "\n"


def plot_robustness(
    tables: Mapping[str, Sequence[Mapping[str, Any]]],
    output: str | os.PathLike,
    metres_per_pixel: float | None = None,
    title: str = "Critic robustness to input shifts",
    metric: str = "rel_change",
) -> Path:
    """Plot mean ``|ΔQ/Q|`` against the shift for several agents (the paper's "deltaQ" figure) as a PNG.

    Point-cloud agents use the bottom axis (metres). Image agents are placed on it with
    ``metres_per_pixel`` (``Δ`` px ≈ ``Δ * metres_per_pixel`` m per axis), or on a separate top axis in
    pixels when it is ``None``.

    :param tables: ``{agent label: rows of q_robustness}``.
    :param output: PNG path.
    :param metres_per_pixel: conversion of image shifts to point shifts, or ``None``.
    :param title: figure title.
    :param metric: ``"rel_change"`` (``|ΔQ/Q|``, the paper's) or ``"abs_change"`` (``|ΔQ|``, which does not
        reward a critic for predicting large ``|Q|``).
    """
    if metric not in ("rel_change", "abs_change"):
        raise ValueError(f"metric must be 'rel_change' or 'abs_change', got {metric!r}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    ax_px = None
    for i, (label, rows) in enumerate(tables.items()):
        x = np.array([r["shift"] for r in rows], dtype=float)
        y = np.array([r[metric] for r in rows])
        color = f"C{i}"
        if rows and rows[0]["unit"] == "px":
            if metres_per_pixel is not None:
                ax.plot(
                    x * metres_per_pixel,
                    y,
                    "s--",
                    color=color,
                    label=f"{label} (1 px ≈ {metres_per_pixel:.3g} m)",
                )
                continue
            if ax_px is None:
                ax_px = ax.twiny()
                ax_px.set_xlabel("image shift Δ (pixels)")
            ax_px.plot(x, y, "s--", color=color, label=f"{label} (top axis, px)")
        else:
            ax.plot(x, y, "o-", color=color, label=label)
    ax.set_xlabel("point shift [Δx, Δx, Δx] (m)")
    ax.set_ylabel("mean |ΔQ / Q|" if metric == "rel_change" else "mean |ΔQ|")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if ax_px is not None:
        h2, l2 = ax_px.get_legend_handles_labels()
        handles, labels = handles + h2, labels + l2
    ax.legend(handles, labels, fontsize=8)
    fig.tight_layout()
    fig.savefig(output)
    plt.close(fig)
    return output
