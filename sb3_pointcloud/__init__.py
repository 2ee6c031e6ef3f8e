"""sb3_pointcloud: 3D point-cloud reinforcement learning for Stable-Baselines3.

Implements the framework of *On the Efficacy of 3D Point Cloud Reinforcement Learning*
(Ling, Yao, Li, Su, https://arxiv.org/abs/2306.06799).

Importing the package registers its Gymnasium envs (``sb3_pointcloud/...`` ids) and the
``"PointCloudPolicy"`` alias on Stable-Baselines3's ``SAC``, so ``SAC("PointCloudPolicy", env)`` works.
Optional back-ends (dm_control, ManiSkill3, RL Zoo) are imported only when used.
"""

from sb3_pointcloud.common.augmentations import (
    ColorJitter,
    PointDropout,
    PointJitter,
    RandomShift2D,
    RandomShift3D,
    RandomZRotation,
    make_augmentation,
)
from sb3_pointcloud.common.buffers import PointCloudReplayBuffer
from sb3_pointcloud.common.extractors import PointCloudDictExtractor
from sb3_pointcloud.common.policies import PointCloudPolicy
from sb3_pointcloud.common.torch_layers import DrQCNNExtractor, PointNetExtractor, SparseConvExtractor
from sb3_pointcloud.common.wrappers import PointCloudFrameStack, PointCloudObservation
from sb3_pointcloud.drq import DrQ, DrQPolicy
from sb3_pointcloud.envs import register_envs
from sb3_pointcloud.envs.gym_mujoco import register_gym_mujoco_envs
from sb3_pointcloud.envs.maniskill import register_maniskill_envs
from sb3_pointcloud.envs.mujoco_scene import FreeCamera
from sb3_pointcloud.envs.pointcloud_env import make_pointcloud_env
from sb3_pointcloud.pointcloud import (
    CameraFrame,
    PointCloudBox,
    PointCloudLayout,
    PointCloudProcessor,
)
from sb3_pointcloud.policy_aliases import register_policy_aliases
from sb3_pointcloud.version import __version__

register_policy_aliases()
register_envs()
register_maniskill_envs()

__all__ = [
    "CameraFrame",
    "ColorJitter",
    "DrQ",
    "DrQCNNExtractor",
    "DrQPolicy",
    "FreeCamera",
    "PointCloudBox",
    "PointCloudDictExtractor",
    "PointCloudFrameStack",
    "PointCloudLayout",
    "PointCloudObservation",
    "PointCloudPolicy",
    "PointCloudProcessor",
    "PointCloudReplayBuffer",
    "PointDropout",
    "PointJitter",
    "PointNetExtractor",
    "RandomShift2D",
    "RandomShift3D",
    "RandomZRotation",
    "SparseConvExtractor",
    "__version__",
    "make_augmentation",
    "make_pointcloud_env",
    "register_envs",
    "register_gym_mujoco_envs",
    "register_maniskill_envs",
]
