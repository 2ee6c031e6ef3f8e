"""The ``"PointCloudPolicy"`` alias on Stable-Baselines3's algorithms (SAC, PPO, A2C, TD3, DDPG), on
sb3-contrib's (TQC, CrossQ, TRPO) when it is installed, and on :class:`~sb3_pointcloud.DrQ`.

It lives above ``common/`` and ``drq/`` (which both define policies), so that ``common/`` depends on nothing
of the package above it. ``import sb3_pointcloud`` calls :func:`register_policy_aliases`.

Paper: https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

import importlib.util

from stable_baselines3 import A2C, DDPG, PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy

from sb3_pointcloud.common.algo_policies import PointCloudActorCriticPolicy, PointCloudTD3Policy
from sb3_pointcloud.common.policies import PointCloudPolicy
from sb3_pointcloud.drq.drq import DrQ
from sb3_pointcloud.drq.policies import DrQPolicy

ALIAS = "PointCloudPolicy"


def point_cloud_policies() -> dict[type[BaseAlgorithm], type[BasePolicy]]:
    """The policy class the alias names, per algorithm class (sb3-contrib's when it is installed)."""
    policies: dict[type[BaseAlgorithm], type[BasePolicy]] = {
        SAC: PointCloudPolicy,
        DrQ: DrQPolicy,
        PPO: PointCloudActorCriticPolicy,
        A2C: PointCloudActorCriticPolicy,
        TD3: PointCloudTD3Policy,
        DDPG: PointCloudTD3Policy,
    }
    if importlib.util.find_spec("sb3_contrib") is not None:
        from sb3_contrib import TQC, TRPO, CrossQ

        from sb3_pointcloud.common.contrib_policies import PointCloudCrossQPolicy, PointCloudTQCPolicy

        policies.update(
            {TQC: PointCloudTQCPolicy, CrossQ: PointCloudCrossQPolicy, TRPO: PointCloudActorCriticPolicy}
        )
    return policies


def register_policy_aliases() -> None:
    """Make ``"PointCloudPolicy"`` usable by name with every algorithm above. Idempotent.

    SB3 resolves the alias from the class attribute ``policy_aliases`` at construction; ``Algo.load``
    rebuilds the policy from its saved class, which imports this package (and registers the aliases).
    """
    for algo, policy in point_cloud_policies().items():
        # own dict per class: DDPG inherits TD3's, DrQ SAC's (assigning into an inherited one would leak)
        if "policy_aliases" not in vars(algo):
            algo.policy_aliases = dict(algo.policy_aliases)
        algo.policy_aliases[ALIAS] = policy
