"""The extractor registry, the default extractor of each observation space, and the Dict extractor.

Names (:data:`EXTRACTORS`) are what zoo files and ``policy_kwargs`` use (``features_extractor_class=
"pointnet"``); every policy of the package resolves them with :func:`get_extractor_class`.

Paper: "On the Efficacy of 3D Point Cloud Reinforcement Learning", https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor

from sb3_pointcloud.common.checks import check_observation_keys
from sb3_pointcloud.common.pointpatch import PointPatchExtractor, SpatioTemporalPointPatchExtractor
from sb3_pointcloud.common.preprocessing import check_batch_shape, is_point_cloud_space, visual_key
from sb3_pointcloud.common.temporal import (
    KeypointPointNetExtractor,
    LateFusionPointNetExtractor,
    MotionPointNetExtractor,
)
from sb3_pointcloud.common.torch_layers import DrQCNNExtractor, PointNetExtractor, SparseConvExtractor

#: Every extractor by its config name (``features_extractor_class="pointnet"`` in ``policy_kwargs`` or a zoo
#: file), the temporal encoders included
EXTRACTORS: dict[str, type[BaseFeaturesExtractor]] = {
    "pointnet": PointNetExtractor,
    "sparseconv": SparseConvExtractor,
    "cnn": DrQCNNExtractor,
    "pointnet_late": LateFusionPointNetExtractor,
    "pointnet_motion": MotionPointNetExtractor,
    "pointnet_keypoints": KeypointPointNetExtractor,
    "pointpatch": PointPatchExtractor,
    "pointpatch_st": SpatioTemporalPointPatchExtractor,
}


def get_extractor_class(name: str | type[BaseFeaturesExtractor]) -> type[BaseFeaturesExtractor]:
    """Extractor class from its config name (a key of :data:`EXTRACTORS`, any case) or the class itself."""
    if isinstance(name, type):
        return name
    try:
        return EXTRACTORS[name.lower()]
    except KeyError:
        raise ValueError(f"Unknown extractor {name!r}, choose from {sorted(EXTRACTORS)}") from None


def default_visual_extractor(space: spaces.Space) -> type[BaseFeaturesExtractor]:
    """PointNet for point clouds, the DrQ CNN for images."""
    if is_point_cloud_space(space):
        return PointNetExtractor
    if isinstance(space, spaces.Box) and len(space.shape) == 3:
        return DrQCNNExtractor
    raise ValueError(f"No visual extractor for {space}: expected a point-cloud Box((N, C)) or an image Box")


def default_extractor_class(space: spaces.Space) -> type[BaseFeaturesExtractor]:
    """The default extractor of a space: Dict -> :class:`PointCloudDictExtractor`, point cloud -> PointNet,
    image -> DrQ CNN, vector -> SB3's ``FlattenExtractor``."""
    if isinstance(space, spaces.Dict):
        return PointCloudDictExtractor
    if isinstance(space, spaces.Box) and len(space.shape) == 1:
        return FlattenExtractor
    return default_visual_extractor(space)


class PointCloudDictExtractor(BaseFeaturesExtractor):
    """Visual features of the ``"points"`` (or image) entry concatenated with the other entries flattened
    (proprioceptive ``"state"``): ``features_dim = visual features_dim + state dim``.

    Paper: https://arxiv.org/abs/2306.06799 (Appendix A, ManiSkill: visual features ⊕ proprioception).

    :param observation_space: a Dict space with a point-cloud or image entry.
    :param visual_extractor_class: extractor of the visual entry (class or ``"pointnet"``,
        ``"sparseconv"``, ``"cnn"``); default PointNet for clouds, DrQ CNN for images.
    :param features_dim: output features of the visual extractor.
    :param visual_extractor_kwargs: other keyword arguments of the visual extractor.
    :param key: the visual entry; default ``"points"`` or the first point-cloud / image entry.
    :param mixed_precision: passed to the visual extractor (``"bf16"`` or ``None``).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        visual_extractor_class: type[BaseFeaturesExtractor] | str | None = None,
        features_dim: int = 50,
        visual_extractor_kwargs: dict[str, Any] | None = None,
        key: str | None = None,
        mixed_precision: str | None = None,
    ):
        if not isinstance(observation_space, spaces.Dict):
            raise ValueError(f"PointCloudDictExtractor takes a Dict space, got {observation_space}")
        self.key = key or visual_key(observation_space)
        vis_space = observation_space[self.key]
        cls = (
            default_visual_extractor(vis_space) if visual_extractor_class is None else visual_extractor_class
        )
        visual_kwargs = dict(visual_extractor_kwargs or {})
        if mixed_precision is not None:
            visual_kwargs["mixed_precision"] = mixed_precision
        visual = get_extractor_class(cls)(vis_space, features_dim=features_dim, **visual_kwargs)
        self.other_keys = [k for k in observation_space.spaces if k != self.key]
        self.other_spaces = {k: observation_space[k] for k in self.other_keys}
        state_dim = sum(get_flattened_obs_dim(observation_space[k]) for k in self.other_keys)
        super().__init__(observation_space, visual.features_dim + state_dim)
        self.visual = visual

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        name = type(self).__name__
        check_observation_keys(observations, self._observation_space, name)
        batch = observations[self.key].shape[0] if observations[self.key].ndim else 0
        for k in self.other_keys:
            check_batch_shape(observations[k], self.other_spaces[k], f"{name} entry {k!r}")
            if observations[k].shape[0] != batch:
                raise ValueError(
                    f"{name}: entry {k!r} has {observations[k].shape[0]} samples, {self.key!r} {batch}"
                )
        feats = [self.visual(observations[self.key])]
        feats += [observations[k].flatten(start_dim=1) for k in self.other_keys]
        return th.cat(feats, dim=1)
