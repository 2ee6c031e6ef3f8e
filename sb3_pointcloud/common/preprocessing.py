"""Observation-space checks for point clouds, as SB3 keeps ``is_image_space`` in its ``preprocessing.py``.

A point cloud is a float ``Box((k*N, C >= 3))`` (see :mod:`sb3_pointcloud.pointcloud.layout`); a Dict
observation holds it under ``"points"`` (:data:`~sb3_pointcloud.pointcloud.layout.POINTS_KEY`) beside
``"state"``.
"""

from __future__ import annotations

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space

from sb3_pointcloud.pointcloud.layout import POINTS_KEY


def check_batch_shape(
    observations: th.Tensor, space: spaces.Space, name: str, any_num_points: bool = False
) -> None:
    """Raise ``ValueError`` unless ``observations`` is a float ``(B, *space.shape)`` batch (``B >= 1``), as
    SB3's ``preprocess_obs`` gives: a wrong shape or dtype would otherwise fail deep inside a matmul or a
    convolution with a ``RuntimeError``. With ``any_num_points``, ``(B, N', C)`` clouds of any ``N' >= 1``
    points pass (encoders that pool over points, e.g. of clouds padded by repetition)."""
    shape, expected = tuple(observations.shape), tuple(space.shape or ())
    if any_num_points and len(shape) == 3 and len(expected) == 2 and shape[1] > 0:
        expected = (shape[1], expected[1])
    if len(shape) != len(expected) + 1 or shape[1:] != expected or shape[0] == 0:
        points = "N', " if any_num_points else ""
        raise ValueError(
            f"{name} takes (B >= 1, {points}*{space.shape}) batches of its space {space}, got {shape}"
        )
    if not observations.is_floating_point():
        raise ValueError(f"{name} takes float batches (SB3's preprocess_obs), got {observations.dtype}")


def is_point_cloud_space(space: spaces.Space) -> bool:
    """A 2D float ``Box((N, C >= 3))`` (e.g. a ``PointCloudBox``)."""
    return (
        isinstance(space, spaces.Box)
        and len(space.shape) == 2
        and space.shape[1] >= 3
        and not is_image_space(space, check_channels=False)
    )


def check_point_cloud_space(space: spaces.Space, name: str) -> spaces.Box:
    """Return ``space`` if it is a point-cloud Box, else raise a ValueError saying what to use instead."""
    if isinstance(space, spaces.Dict):
        raise ValueError(
            f"{name} takes a point-cloud Box((N, C)), got a Dict space; use PointCloudDictExtractor "
            "(the default of PointCloudPolicy / DrQPolicy for Dict observations)"
        )
    if isinstance(space, spaces.Box) and len(space.shape) == 3:
        raise ValueError(
            f"{name} takes a point-cloud Box((N, C)), got an image space {space}; use DrQCNNExtractor"
        )
    if not is_point_cloud_space(space):
        raise ValueError(f"{name} takes a float point-cloud Box((N, C>=3)), got {space}")
    assert isinstance(space, spaces.Box)
    return space


def visual_key(space: spaces.Dict) -> str:
    """The visual entry of a Dict space: ``"points"``, else the first point-cloud or image entry."""
    if POINTS_KEY in space.spaces:
        return POINTS_KEY
    for key, sub in space.spaces.items():
        if is_point_cloud_space(sub) or is_image_space(sub, check_channels=False):
            return key
    raise ValueError(f"No point-cloud ('points') or image entry in Dict space {space}")
