"""The ``"PointCloudPolicy"`` alias on Stable-Baselines3's algorithms and on :class:`~sb3_pointcloud.DrQ`.

It lives above ``common/`` and ``drq/`` (which both define policies), so that ``common/`` depends on nothing
of the package above it. ``import sb3_pointcloud`` calls :func:`register_policy_aliases`.

Paper: https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

from stable_baselines3 import SAC

from sb3_pointcloud.common.policies import PointCloudPolicy
from sb3_pointcloud.drq.drq import DrQ
from sb3_pointcloud.drq.policies import DrQPolicy


def register_policy_aliases() -> None:
    """Make ``"PointCloudPolicy"`` usable by name with stock SB3 SAC (and with DrQ). Idempotent.

    SB3 resolves the alias from the class attribute ``policy_aliases`` both at construction and in
    ``SAC.load`` (which rebuilds the policy from its saved class), so a registered alias survives loading.
    """
    SAC.policy_aliases["PointCloudPolicy"] = PointCloudPolicy
    DrQ.policy_aliases["PointCloudPolicy"] = DrQPolicy
