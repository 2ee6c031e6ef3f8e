"""``"PointCloudPolicy"`` for sb3-contrib's TQC and CrossQ (import only with sb3-contrib installed).

Paper: "On the Efficacy of 3D Point Cloud Reinforcement Learning", https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

from typing import Any

from gymnasium import spaces
from sb3_contrib.crossq.policies import CrossQPolicy
from sb3_contrib.tqc.policies import TQCPolicy

from sb3_pointcloud.common.algo_policies import PointCloudExtractorMixin


class PointCloudTQCPolicy(PointCloudExtractorMixin, TQCPolicy):
    """TQC policy for point clouds: sb3-contrib's ``TQCPolicy`` with the package's default extractor.

    Paper: https://arxiv.org/abs/2306.06799
    """


class PointCloudCrossQPolicy(PointCloudExtractorMixin, CrossQPolicy):
    """CrossQ policy for point clouds: sb3-contrib's ``CrossQPolicy`` with the package's default extractor.

    Box observations only: sb3-contrib's ``CrossQ.train`` concatenates observation tensors (one batch-norm
    pass over ``obs`` and ``next_obs``), which a Dict observation cannot do; a Dict space is refused here.

    Paper: https://arxiv.org/abs/2306.06799
    """

    def __init__(self, observation_space: spaces.Space, *args: Any, **kwargs: Any):
        if isinstance(observation_space, spaces.Dict):
            raise ValueError(
                "sb3-contrib's CrossQ does not support Dict observations (its train() concatenates the "
                "observation tensors); observe a point-cloud Box (include_state=False) or use TQC / SAC"
            )
        super().__init__(observation_space, *args, **kwargs)
