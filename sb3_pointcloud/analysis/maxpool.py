"""Which points a PointNet's max-pool keeps: the argmax point of each global-feature dimension.

"On the Efficacy of 3D Point Cloud Reinforcement Learning" (https://arxiv.org/abs/2306.06799), Sec. 4.1 and
the figure "maniskill_attn_visualization": for a PointNet agent, a point *contributes* to the global visual
feature if it is the argmax of at least one dimension of the max-pool over points; the paper draws those
points red and the others white / grey.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from torch import nn

from sb3_pointcloud.common.extractors import PointCloudDictExtractor
from sb3_pointcloud.common.torch_layers import PointNetExtractor

PAPER_URL = "https://arxiv.org/abs/2306.06799"


def pointnet_extractor(
    model: BaseAlgorithm | BasePolicy | nn.Module, which: str = "critic"
) -> PointNetExtractor:
    """The :class:`PointNetExtractor` of a model, policy or extractor.

    :param model: a SAC / DrQ model, its policy, a :class:`PointCloudDictExtractor` or a PointNet.
    :param which: ``"critic"`` (DrQ's encoder, trained by the critic) or ``"actor"`` (SAC's actor encoder
        when the extractors are not shared).
    """
    module: object = model.policy if isinstance(model, BaseAlgorithm) else model
    if isinstance(module, BasePolicy):
        if which not in ("critic", "actor"):
            raise ValueError(f"which must be 'critic' or 'actor', got {which!r}")
        module = getattr(module, which).features_extractor
    if isinstance(module, PointCloudDictExtractor):
        module = module.visual
    if not isinstance(module, PointNetExtractor):
        raise TypeError(f"Expected a PointNet extractor, got {type(module).__name__}")
    return module


def maxpool_contributions(
    model: BaseAlgorithm | BasePolicy | nn.Module,
    points: np.ndarray | th.Tensor,
    which: str = "critic",
    return_counts: bool = False,
) -> np.ndarray:
    """Mask of the points that are the argmax of at least one max-pool feature dimension of a PointNet.

    Paper: https://arxiv.org/abs/2306.06799 (figure "maniskill_attn_visualization").

    Ties (e.g. points repeated by padding) go to the first occurrence, as ``torch.argmax`` does.

    :param model: a PointNet agent, its policy or extractor (see :func:`pointnet_extractor`).
    :param points: one cloud ``(N, C)`` or a batch ``(B, N, C)``, with the channels the agent was trained on.
    :param which: encoder to read, ``"critic"`` or ``"actor"``.
    :param return_counts: return, per point, the number of feature dimensions it wins instead of the mask.
    :return: bool mask (or int counts) of shape ``(N,)`` or ``(B, N)``.
    """
    extractor = pointnet_extractor(model, which)
    device = next(extractor.parameters()).device
    x = th.as_tensor(points, dtype=th.float32, device=device)
    single = x.dim() == 2
    if single:
        x = x[None]
    with th.no_grad():
        winners = extractor.point_features(x).argmax(dim=1)  # (B, D): winning point per dimension
    counts = th.zeros(x.shape[:2], dtype=th.long, device=device)
    counts.scatter_add_(1, winners, th.ones_like(winners))
    out = (counts if return_counts else counts > 0).cpu().numpy()
    return out[0] if single else out


def render_contributions(
    points: np.ndarray,
    mask: np.ndarray,
    output: str | os.PathLike,
    views: Sequence[tuple[float, float]] = ((25.0, -60.0),),
    title: str = "PointNet max-pool contributions",
    point_size: float = 12.0,
) -> Path:
    """Render a cloud as a PNG: contributing points (``mask``) red, the others grey.

    :param points: ``(N, C>=3)``; xyz are channels 0-2.
    :param mask: ``(N,)`` bool, e.g. from :func:`maxpool_contributions`.
    :param output: PNG path.
    :param views: ``(elevation, azimuth)`` in degrees of each subplot's viewpoint (matplotlib convention).
    :param title: figure title.
    :param point_size: marker size.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points, mask = np.asarray(points), np.asarray(mask, dtype=bool)
    if points.ndim != 2 or points.shape[1] < 3 or mask.shape != points.shape[:1]:
        raise ValueError(f"Expected points (N, C>=3) and mask (N,), got {points.shape} and {mask.shape}")
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    # repeated (padding) points would be drawn on top of each other: draw each position once
    xyz, inverse = np.unique(points[:, :3], axis=0, return_inverse=True)
    red = np.zeros(len(xyz), dtype=bool)
    inverse = inverse.reshape(-1)
    np.logical_or.at(red, inverse, mask)
    fig = plt.figure(figsize=(4.8 * len(views), 4.8), dpi=120)
    for i, (elev, azim) in enumerate(views):
        ax = fig.add_subplot(1, len(views), i + 1, projection="3d")
        ax.scatter(*xyz[~red].T, s=point_size, c="0.65", alpha=0.6, depthshade=False, label="other points")
        ax.scatter(*xyz[red].T, s=point_size * 1.5, c="red", depthshade=False, label="argmax of ≥ 1 feature")
        ax.view_init(elev=elev, azim=azim)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
        ax.set_title(f"elev {elev:g}°, azim {azim:g}°", fontsize=9)
        if i == 0:
            ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"{title}: {int(red.sum())} of {len(xyz)} distinct points contribute")
    fig.tight_layout()
    fig.savefig(output)
    plt.close(fig)
    return output
