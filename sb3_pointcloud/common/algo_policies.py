"""``"PointCloudPolicy"`` for SB3's other algorithms: PPO / A2C (and sb3-contrib's TRPO), TD3 / DDPG.

Each class is the algorithm's stock policy with the package's default features extractor for the
observation space (PointNet for a point-cloud Box, :class:`~sb3_pointcloud.common.extractors.
PointCloudDictExtractor` for ``Dict(points, state)``, the DrQ CNN for images) and extractor names
(``"pointnet"``, ``"sparseconv"``, ``"cnn"``) accepted for ``features_extractor_class``. Nothing else
changes, so the algorithms train exactly as with ``MlpPolicy`` plus that extractor. sb3-contrib's TQC and
CrossQ have theirs in :mod:`sb3_pointcloud.common.contrib_policies`.

Paper: "On the Efficacy of 3D Point Cloud Reinforcement Learning", https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

from typing import Any

from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.td3.policies import TD3Policy

from sb3_pointcloud.common.checks import CheckedObservationsMixin
from sb3_pointcloud.common.extractors import default_extractor_class, get_extractor_class


class PointCloudExtractorMixin(CheckedObservationsMixin):
    """Resolves ``features_extractor_class`` before the stock policy's ``__init__``: ``None`` gives the
    default extractor of the observation space, a name gives the registered class.

    Paper: https://arxiv.org/abs/2306.06799
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        *args: Any,
        features_extractor_class: type[BaseFeaturesExtractor] | str | None = None,
        **kwargs: Any,
    ):
        if features_extractor_class is None:
            features_extractor_class = default_extractor_class(observation_space)
        super().__init__(  # type: ignore[call-arg]
            observation_space,
            action_space,
            lr_schedule,
            *args,
            features_extractor_class=get_extractor_class(features_extractor_class),
            **kwargs,
        )


class PointCloudActorCriticPolicy(PointCloudExtractorMixin, ActorCriticPolicy):
    """PPO / A2C / TRPO policy for point clouds: SB3's ``ActorCriticPolicy`` with the package's default
    extractor (one extractor shared by policy and value function, SB3's default).

    Paper: https://arxiv.org/abs/2306.06799
    """


class PointCloudTD3Policy(PointCloudExtractorMixin, TD3Policy):
    """TD3 / DDPG policy for point clouds: SB3's ``TD3Policy`` with the package's default extractor.

    Paper: https://arxiv.org/abs/2306.06799
    """
