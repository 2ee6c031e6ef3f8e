"""Registration and env creation, written once: what ``import sb3_pointcloud`` does (the env ids with
Gymnasium, ``"PointCloudPolicy"`` on every SB3 algorithm) and making an env by id after it, for the tools
that create envs or load models in fresh processes (experiment workers, the viewer, RL Zoo).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

import gymnasium as gym


def register_all() -> None:
    """Register the package's env ids and the ``"PointCloudPolicy"`` alias (idempotent)."""
    from sb3_pointcloud.envs import register_envs
    from sb3_pointcloud.policy_aliases import register_policy_aliases

    register_envs()
    register_policy_aliases()


def env_factory(env_id: str) -> Callable[..., gym.Env] | None:
    """The callable of a ``"module:function"`` env id, or ``None`` for a Gymnasium id."""
    if ":" not in env_id:
        return None
    module, _, name = env_id.partition(":")
    try:
        fn = getattr(importlib.import_module(module), name, None)
    except ImportError:
        return None
    return fn if callable(fn) else None


def make_env(
    env_id: str, env_kwargs: dict[str, Any] | None = None, wrapper: Callable[[gym.Env], gym.Env] | None = None
) -> gym.Env:
    """After :func:`register_all`: ``gym.make(env_id, **env_kwargs)`` (or the ``"module:function"``
    factory's env), then ``wrapper`` (e.g. a zoo file's ``env_wrapper``)."""
    register_all()
    factory = env_factory(env_id)
    env = factory(**(env_kwargs or {})) if factory is not None else gym.make(env_id, **(env_kwargs or {}))
    return wrapper(env) if wrapper is not None else env
