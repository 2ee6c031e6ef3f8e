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
- :class:`KeypointPointNetExtractor` (``"pointnet_keypoints"``): reads velocity as a difference of
  positions. Each frame is summarised by a shared PointNet *and* by learned keypoints, soft-argmax
  positions over its points (the point-cloud form of the spatial softmax of https://arxiv.org/abs/1504.00702);
  the features are the newest frame's and, as Flare does (https://arxiv.org/abs/2101.01857), each frame's
  change from the one before, so a keypoint's displacement between frames is a feature, in metres.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_pointcloud.common.preprocessing import check_batch_shape, check_point_cloud_space
from sb3_pointcloud.common.torch_layers import PointNetExtractor, distinct_point_weights, mlp_ln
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


def frame_pointnet(
    layout: PointCloudLayout, features_dim: int, mlp_dims: Sequence[int], **pointnet_kwargs: Any
) -> PointNetExtractor:
    """A PointNet for one frame of ``layout`` (its channels without the one-hot frame id)."""
    n, c = layout.points_per_frame, len(layout.frame_channels)
    frame_space = spaces.Box(-float("inf"), float("inf"), (n, c))
    return PointNetExtractor(frame_space, features_dim, mlp_dims, **pointnet_kwargs)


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
        frame_dim = features_dim if frame_features_dim is None else frame_features_dim
        self.frame_encoder = frame_pointnet(
            self.layout, frame_dim, mlp_dims, mixed_precision=mixed_precision, **pointnet_kwargs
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


def soft_keypoints(logits: th.Tensor, points: th.Tensor) -> th.Tensor:
    """Soft-argmax keypoints: ``(B, N, K)`` logits and ``(B, N, C)`` points (xyz first) -> ``(B, K, 3)``,
    each keypoint the mean of the points' xyz under the softmax over points of its logits. Each point's
    weight is divided by its copies in the sample, so padding by repeated points changes nothing."""
    logits = logits + distinct_point_weights(points).log()[..., None]
    return logits.softmax(dim=1).transpose(1, 2) @ points[..., :3]


def latent_differences(z: th.Tensor) -> th.Tensor:
    """Flare's temporal features: ``(B, k, D)`` per-frame latents, oldest first -> ``(B, k * D)``, the newest
    frame's, then each frame's change from the one before (``z_1 - z_0, ..., z_(k-1) - z_(k-2)``)."""
    return th.cat([z[:, -1:], z[:, 1:] - z[:, :-1]], dim=1).flatten(1)


class KeypointPointNetExtractor(BaseFeaturesExtractor):
    """Per-frame PointNet features and soft-argmax keypoints, with their changes between frames.

    Each frame (its one-hot id dropped) gets a shared PointNet feature ``g_t`` and ``num_keypoints``
    keypoints ``p_t``: a small per-point MLP scores every point for every keypoint, and a keypoint is the
    softmax-weighted mean of the points' xyz (the spatial softmax of https://arxiv.org/abs/1504.00702 over
    points instead of pixels). Both go through the latent differences of Flare (https://arxiv.org/abs/2101.01857),
    ``[z_newest, z_1 - z_0, ..., z_newest - z_(k-2)]``: the keypoints' through a Linear layer alone, so that a
    keypoint's displacement between frames reaches the heads in metres (``keypoint_features`` outputs), the
    PointNet features' through Linear + LayerNorm (the rest). The one-hot early fusion of
    https://arxiv.org/abs/2306.06799 ("Efficacy of multi-frame stacking") has to read a displacement from
    max-pooled extremes of both frames at once.

    Invariant to the order of points within a frame and to padding by repeated points (their softmax weight
    is shared), not to the order of frames. A shift of the cloud shifts the keypoints and leaves their
    differences alone.

    :param observation_space: a stacked point-cloud ``PointCloudBox((k*N, C + k))`` (a plain ``Box`` is one
        frame).
    :param features_dim: output features.
    :param num_keypoints: keypoints per frame.
    :param keypoint_dims: widths of the per-point MLP that scores the points (LayerNorm + ReLU after each).
    :param keypoint_features: outputs that are a linear map of the keypoints (default ``features_dim // 2``).
    :param frame_features_dim: PointNet features of each frame (default ``features_dim``).
    :param mlp_dims: widths of the shared PointNet's per-point MLP.
    :param mixed_precision: ``"bf16"``, ``"auto"`` or ``None``, for the frame PointNet as for
        :class:`PointNetExtractor` (the keypoints run in the observations' dtype: their positions are
        what is read).
    :param pointnet_kwargs: the frame PointNet's other :class:`PointNetExtractor` arguments.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        features_dim: int = 50,
        num_keypoints: int = 16,
        keypoint_dims: Sequence[int] = (64,),
        keypoint_features: int | None = None,
        frame_features_dim: int | None = None,
        mlp_dims: Sequence[int] = (64, 128, 256),
        mixed_precision: str | None = None,
        **pointnet_kwargs: Any,
    ):
        _, self.layout = frame_layout(observation_space, type(self).__name__)
        super().__init__(observation_space, features_dim)
        if num_keypoints < 1:
            raise ValueError(f"num_keypoints must be >= 1, got {num_keypoints}")
        frame_dim = features_dim if frame_features_dim is None else frame_features_dim
        self.frame_encoder = frame_pointnet(
            self.layout, frame_dim, mlp_dims, mixed_precision=mixed_precision, **pointnet_kwargs
        )
        c = len(self.layout.frame_channels)
        dims = list(keypoint_dims)
        self.keypoint_scores = nn.Sequential(
            mlp_ln(c, dims, last_activation=True), nn.Linear(dims[-1] if dims else c, num_keypoints)
        )
        keypoint_features = features_dim // 2 if keypoint_features is None else keypoint_features
        if not 0 < keypoint_features < features_dim:
            raise ValueError(f"keypoint_features must be in (0, {features_dim}), got {keypoint_features}")
        k = self.layout.frame_stack
        # metres stay metres: a LayerNorm would divide the keypoints by a per-sample scale
        self.keypoint_head = nn.Linear(k * 3 * num_keypoints, keypoint_features)
        self.frame_head = nn.Sequential(
            nn.Linear(k * frame_dim, features_dim - keypoint_features),
            nn.LayerNorm(features_dim - keypoint_features),
        )

    def keypoints(self, frames: th.Tensor) -> th.Tensor:
        """``(B, N, C)`` frames -> ``(B, num_keypoints, 3)`` soft-argmax keypoints."""
        return soft_keypoints(self.keypoint_scores(frames), frames)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        check_batch_shape(observations, self._observation_space, type(self).__name__)
        frames = split_frames(observations, self.layout)  # (B, k, N, C)
        b, k, n, c = frames.shape
        flat = frames.reshape(b * k, n, c)
        keypoints = self.keypoints(flat).reshape(b, k, -1)
        frame_features = self.frame_encoder(flat).reshape(b, k, -1).to(keypoints.dtype)  # fp32 under bf16
        return th.cat(
            [
                self.keypoint_head(latent_differences(keypoints)),
                self.frame_head(latent_differences(frame_features)),
            ],
            dim=-1,
        )
