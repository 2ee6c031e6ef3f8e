"""Temporal point-cloud encoders beside the paper's one-hot early fusion.

The paper (https://arxiv.org/abs/2306.06799, "Efficacy of multi-frame stacking") stacks ``k`` clouds along
the points axis with a one-hot frame id per point and encodes them with one PointNet (*early fusion*):
the max-pool then mixes the frames, and going from 1 to 2 frames helps the image CNN far more than it helps
PointNet. It asks for better multi-frame stacking. Two answers, both on the package's stacked layout
``(B, k*N, C + k)`` (oldest frame first), so the envs, augmentations (one draw per sample, the same for all
its frames) and replay buffers are unchanged:

- :class:`LateFusionPointNetExtractor` (``"pointnet_late"``): one shared PointNet per frame, the ``k``
  frame features concatenated in time order, then Linear + LayerNorm. The point-cloud analogue of stacking
  image frames along channels: each frame is summarised on its own and time order is explicit.
- :class:`MotionPointNetExtractor` (``"pointnet_motion"``): relates points across frames. Every point of
  frame ``t > 0`` gets its displacement to the nearest point of frame ``t - 1`` as three extra features
  (zero in the first frame); PointNet then sees how each part of the scene moved, not only where it is.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_pointcloud.common.preprocessing import check_batch_shape, check_point_cloud_space
from sb3_pointcloud.common.torch_layers import PointNetExtractor
from sb3_pointcloud.pointcloud.layout import PointCloudLayout, default_layout


def frame_layout(observation_space: spaces.Space, name: str) -> tuple[spaces.Box, PointCloudLayout]:
    """The point-cloud space and its layout (a plain ``Box`` counts as a single frame)."""
    space = check_point_cloud_space(observation_space, name)
    return space, default_layout(space)


def split_frames(observations: th.Tensor, layout: PointCloudLayout) -> th.Tensor:
    """``(B, k*N, C + k)`` -> ``(B, k, N, C)``: the frames, oldest first, without their one-hot ids."""
    b = observations.shape[0]
    n, c = layout.points_per_frame, len(layout.frame_channels)
    return observations[..., :c].reshape(b, layout.frame_stack, n, c)


def nearest_displacements(frames: th.Tensor) -> th.Tensor:
    """``(B, k, N, C)`` frames -> ``(B, k, N, 3)``: each point's xyz minus its nearest neighbour's in the
    previous frame (zeros for the first frame)."""
    xyz = frames[..., :3]
    motion = th.zeros_like(xyz)
    if frames.shape[1] > 1:
        # centred per sample: cdist's matrix-multiply path (|a|^2 + |b|^2 - 2ab) loses the small distances
        # of points far from the origin (30 m away, false matches up to 29 mm apart); the displacements are
        # differences, so the centre cancels
        xyz = xyz - xyz.mean(dim=(1, 2), keepdim=True)
        current, previous = xyz[:, 1:], xyz[:, :-1]  # (B, k-1, N, 3)
        nearest = th.cdist(current, previous).argmin(dim=-1)  # (B, k-1, N)
        matched = previous.gather(2, nearest[..., None].expand_as(current))
        motion[:, 1:] = current - matched
    return motion


class LateFusionPointNetExtractor(BaseFeaturesExtractor):
    """Late fusion of ``k`` frames: a shared PointNet encodes each frame alone (its one-hot id dropped), the
    per-frame features are concatenated oldest first, then Linear + LayerNorm.

    Beside the one-hot early fusion of https://arxiv.org/abs/2306.06799 (Sec. "Efficacy of multi-frame
    stacking"); invariant to the order of points within a frame, not to the order of frames.

    :param observation_space: a stacked point-cloud ``PointCloudBox((k*N, C + k))`` (a plain ``Box`` is one
        frame).
    :param features_dim: output features.
    :param frame_features_dim: features of each frame (default ``features_dim``).
    :param mlp_dims: widths of the shared per-point MLP.
    :param mixed_precision: ``"bf16"``, ``"auto"`` or ``None``, as for :class:`PointNetExtractor` (the frame
        encoder's; :class:`~sb3_pointcloud.common.policies.PointCloudPolicy` passes ``"auto"``).
    :param pointnet_kwargs: the frame encoder's other :class:`PointNetExtractor` arguments (``fused_pool``,
        ``compile_passes``, ``ignore_first_ln``).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        features_dim: int = 50,
        frame_features_dim: int | None = None,
        mlp_dims: Sequence[int] = (64, 128, 256),
        mixed_precision: str | None = None,
        **pointnet_kwargs: Any,
    ):
        _, self.layout = frame_layout(observation_space, type(self).__name__)
        super().__init__(observation_space, features_dim)
        n, c = self.layout.points_per_frame, len(self.layout.frame_channels)
        frame_space = spaces.Box(-float("inf"), float("inf"), (n, c))
        frame_dim = features_dim if frame_features_dim is None else frame_features_dim
        self.frame_encoder = PointNetExtractor(
            frame_space, frame_dim, mlp_dims, mixed_precision=mixed_precision, **pointnet_kwargs
        )
        self.fusion = nn.Sequential(
            nn.Linear(self.layout.frame_stack * frame_dim, features_dim), nn.LayerNorm(features_dim)
        )

    def forward(self, observations: th.Tensor) -> th.Tensor:
        check_batch_shape(observations, self._observation_space, type(self).__name__)
        frames = split_frames(observations, self.layout)  # (B, k, N, C)
        b, k, n, c = frames.shape
        per_frame = self.frame_encoder(frames.reshape(b * k, n, c)).reshape(b, -1)  # time order kept
        return self.fusion(per_frame)


class MotionPointNetExtractor(BaseFeaturesExtractor):
    """PointNet over the stacked frames with, per point, its displacement to the nearest point of the
    previous frame (a scene-flow estimate; zero in the first frame) as three more input features.

    Relates points across frames, beside the one-hot early fusion of https://arxiv.org/abs/2306.06799
    (Sec. "Efficacy of multi-frame stacking"). Shifts (the default 3D augmentation) leave the displacements
    unchanged; a rotation rotates them with the cloud.

    :param observation_space: a stacked point-cloud ``PointCloudBox((k*N, C + k))``.
    :param features_dim: output features.
    :param mlp_dims: widths of the shared per-point MLP.
    :param mixed_precision: ``"bf16"`` or ``None``, as for :class:`PointNetExtractor`.
    :param pointnet_kwargs: the encoder's other :class:`PointNetExtractor` arguments.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        features_dim: int = 50,
        mlp_dims: Sequence[int] = (64, 128, 256),
        mixed_precision: str | None = None,
        **pointnet_kwargs: Any,
    ):
        space, self.layout = frame_layout(observation_space, type(self).__name__)
        super().__init__(observation_space, features_dim)
        num_points, num_channels = space.shape
        with_motion = spaces.Box(-float("inf"), float("inf"), (num_points, num_channels + 3))
        self.encoder = PointNetExtractor(
            with_motion, features_dim, mlp_dims, mixed_precision=mixed_precision, **pointnet_kwargs
        )

    def forward(self, observations: th.Tensor) -> th.Tensor:
        check_batch_shape(observations, self._observation_space, type(self).__name__)
        with th.no_grad():  # a function of the input only
            motion = nearest_displacements(split_frames(observations, self.layout))
        motion = motion.reshape(observations.shape[0], -1, 3).to(observations.dtype)
        return self.encoder(th.cat([observations, motion], dim=-1))
