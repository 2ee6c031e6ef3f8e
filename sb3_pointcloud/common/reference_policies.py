"""Reference policies that learning is measured against: uniformly random actions and doing nothing.

On the Reacher3D family a random policy is a weak reference: actions move the agent by ``20 * a`` from
starts 5-15 m from the target, so random actions overshoot (about 22 m) and do worse than not moving at
all (the mean start distance, about 10.7 m). A learning claim there is made against doing nothing
(:class:`ZeroActionPolicy`), with the random policy beside it.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

#: the name of the do-nothing reference in printouts, tables and learning curves
ZERO_ACTION_REFERENCE = "do nothing (zero action)"


class RandomPolicy:
    """``predict`` with uniformly random actions from ``env.action_space`` (seeded).

    :param env: the env whose action space is sampled.
    :param seed: seed of the action space's sampler.
    """

    def __init__(self, env: gym.Env, seed: int = 0):
        self.action_space = env.action_space
        self.action_space.seed(seed)

    def predict(self, obs: Any, deterministic: bool = False) -> tuple[np.ndarray, None]:
        return self.action_space.sample(), None


class ZeroActionPolicy:
    """``predict`` with the zero action: on Reacher3D and MovingReacher3D the agent stays where it starts.

    :param env: the env, whose action space must be a ``Box`` that contains zero.
    """

    def __init__(self, env: gym.Env):
        space = env.action_space
        if not isinstance(space, spaces.Box) or not space.contains(np.zeros(space.shape, space.dtype)):
            raise ValueError(f"The zero action needs a Box action space that contains 0, got {space}")
        self.action = np.zeros(space.shape, space.dtype)

    def predict(self, obs: Any, deterministic: bool = False) -> tuple[np.ndarray, None]:
        return self.action.copy(), None
