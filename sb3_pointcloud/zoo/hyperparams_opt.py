"""Optuna search spaces for DrQ on point clouds (and images), in RL Zoo's sampler / converter format.

RL Zoo's ``ExperimentManager.objective`` calls ``HYPERPARAMS_SAMPLER[algo](trial, n_actions, n_envs,
additional_args)`` and *shallowly* updates the YAML hyperparameters with the result; it cannot change env
kwargs, and a sampled ``policy_kwargs`` would replace the YAML one. So the search is split in two:

- :func:`sample_drq_pc_params` (registered in ``HYPERPARAMS_SAMPLER``): the flat, observation-agnostic
  parameters: learning rate, batch size, tau of the Q heads and of the encoder;
- :func:`sample_drq_pc_structure` (run by our ``objective`` wrapper, see
  :mod:`sb3_pointcloud.zoo.registration`): what depends on the observation space: augmentation choice and
  magnitude, PointNet widths (merged into the YAML ``policy_kwargs``) and the number of points (an env
  kwarg, when the env takes ``num_points``).

Both use the same ``trial``, so the study records all parameters and Optuna's samplers see them all.
"""

from __future__ import annotations

import ast
import inspect
from collections.abc import Mapping
from copy import deepcopy
from typing import Any

import gymnasium as gym
import optuna
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space

#: Shared per-point MLPs of the paper: Reacher3D, DMC, ManiSkill.
POINTNET_ARCHS: dict[str, list[int]] = {
    "small": [32, 64, 128],
    "medium": [64, 128, 256],
    "large": [128, 128, 256],
}
#: Point-cloud augmentation choices (names of :func:`~sb3_pointcloud.common.augmentations.make_augmentation`).
POINTCLOUD_AUGMENTATIONS = ["none", "shift", "rotate", "shift+rotate", "jitter", "dropout"]
#: Paper magnitudes, multiplied by the sampled ``aug_scale``: (kwarg, default, upper bound).
AUGMENTATION_MAGNITUDES: dict[str, tuple[str, float, float]] = {
    "shift": ("c", 0.15, float("inf")),
    "rotate": ("c", 0.15, 3.1416),
    "jitter": ("sigma", 0.01, float("inf")),
    "dropout": ("p", 0.2, 0.8),
}
#: Multipliers of the env's default ``num_points``.
NUM_POINTS_FACTORS = [0.5, 1.0, 2.0]

#: Parameters of :func:`sample_drq_pc_params` that map one to one to DrQ keyword arguments.
FLAT_PARAMS = ("learning_rate", "batch_size", "tau", "encoder_tau")


def sample_drq_pc_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """RL Zoo sampler of the flat DrQ hyperparameters (same signature as RL Zoo's samplers).

    :param trial: the Optuna trial.
    :param n_actions: action dimension (unused).
    :param n_envs: number of envs (unused).
    :param additional_args: RL Zoo's extra arguments (unused).
    :return: DrQ keyword arguments.
    """
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [64, 128, 256, 512]),
        "tau": trial.suggest_float("tau", 0.002, 0.05, log=True),
        "encoder_tau": trial.suggest_float("encoder_tau", 0.01, 0.2, log=True),
    }


def convert_drq_pc_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """RL Zoo converter (``--trial-id``): the flat DrQ keyword arguments among a trial's parameters.

    The structure parameters are applied by :func:`apply_structure_params` (see
    :mod:`sb3_pointcloud.zoo.registration`).
    """
    return {key: sampled_params[key] for key in FLAT_PARAMS if key in sampled_params}


def _visual_space(observation_space: spaces.Space) -> spaces.Space:
    if isinstance(observation_space, spaces.Dict):
        from sb3_pointcloud.common.preprocessing import visual_key

        return observation_space[visual_key(observation_space)]
    return observation_space


def is_pointcloud_space(observation_space: spaces.Space) -> bool:
    """A ``Box((N, C))`` cloud (or a Dict holding one)."""
    space = _visual_space(observation_space)
    return isinstance(space, spaces.Box) and len(space.shape) == 2


def is_image_obs_space(observation_space: spaces.Space) -> bool:
    """An image (or a Dict holding one)."""
    space = _visual_space(observation_space)
    return isinstance(space, spaces.Box) and is_image_space(space, check_channels=False)


def env_num_points(env_id: str, env_kwargs: Mapping[str, Any]) -> int | None:
    """The ``num_points`` the env would use, or ``None`` if its constructor does not take ``num_points``."""
    if "num_points" in env_kwargs and env_kwargs["num_points"] is not None:
        return int(env_kwargs["num_points"])
    spec = gym.spec(env_id)
    if spec.kwargs.get("num_points") is not None:
        return int(spec.kwargs["num_points"])
    entry_point = spec.entry_point
    if isinstance(entry_point, str):
        module, _, attr = entry_point.partition(":")
        import importlib

        entry_point = getattr(importlib.import_module(module), attr)
    try:
        parameter = inspect.signature(entry_point).parameters.get("num_points")  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    if parameter is None:
        return None
    if isinstance(parameter.default, int):
        return parameter.default
    # e.g. DMC / Reacher3D: num_points=None means the env's (the paper's) default, which the factory tells
    resolve = getattr(entry_point, "default_num_points", None)
    if resolve is None:
        return None
    try:
        return int(resolve({**spec.kwargs, **env_kwargs}))
    except Exception:
        return None


def _as_dict(value: Any) -> dict[str, Any]:
    """YAML ``policy_kwargs`` may still be RL Zoo's string form at this point; parse literal dicts."""
    if value is None:
        return {}
    if isinstance(value, str):
        tree = ast.parse(value, mode="eval").body
        if isinstance(tree, ast.Call) and isinstance(tree.func, ast.Name) and tree.func.id == "dict":
            return {kw.arg: ast.literal_eval(kw.value) for kw in tree.keywords if kw.arg is not None}
        return dict(ast.literal_eval(value))
    return dict(value)


def augmentation_config(name: str, scale: float) -> dict[str, dict[str, Any]] | None:
    """DrQ's ``augmentations`` for a choice of :data:`POINTCLOUD_AUGMENTATIONS` and a magnitude scale."""
    if name == "none":
        return None
    config: dict[str, dict[str, Any]] = {}
    for part in name.split("+"):
        key, default, upper = AUGMENTATION_MAGNITUDES[part]
        config[part] = {key: float(min(default * scale, upper))}
    return config


def sample_drq_pc_structure(
    trial: optuna.Trial,
    observation_space: spaces.Space,
    hyperparams: dict[str, Any],
    env_id: str,
    env_kwargs: dict[str, Any],
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Sample what depends on the observation: augmentations, extractor widths, number of points.

    :param trial: the Optuna trial.
    :param observation_space: observation space of the env with its YAML / CLI kwargs.
    :param hyperparams: the YAML hyperparameters (not modified).
    :param env_id: the env id.
    :param env_kwargs: the env kwargs (not modified).
    :return: updated copies of ``hyperparams`` and ``env_kwargs``.
    """
    hyperparams, env_kwargs = deepcopy(hyperparams), deepcopy(env_kwargs)
    if is_pointcloud_space(observation_space):
        aug = trial.suggest_categorical("augmentation", POINTCLOUD_AUGMENTATIONS)
        scale = trial.suggest_float("aug_scale", 0.25, 4.0, log=True) if aug != "none" else 1.0
        hyperparams["augmentations"] = augmentation_config(aug, scale)

        policy_kwargs = _as_dict(hyperparams.get("policy_kwargs"))
        extractor = policy_kwargs.get("features_extractor_class", "pointnet")
        extractor_kwargs = dict(policy_kwargs.get("features_extractor_kwargs") or {})
        arch = trial.suggest_categorical("pointnet_arch", list(POINTNET_ARCHS))
        if isinstance(observation_space, spaces.Dict):
            # PointCloudDictExtractor: widths go to its visual (PointNet) extractor
            visual_kwargs = dict(extractor_kwargs.get("visual_extractor_kwargs") or {})
            visual_kwargs["mlp_dims"] = POINTNET_ARCHS[arch]
            extractor_kwargs["visual_extractor_kwargs"] = visual_kwargs
        elif extractor in ("pointnet", None) or getattr(extractor, "__name__", "") == "PointNetExtractor":
            extractor_kwargs["mlp_dims"] = POINTNET_ARCHS[arch]
        policy_kwargs["features_extractor_kwargs"] = extractor_kwargs
        hyperparams["policy_kwargs"] = policy_kwargs

        base_points = env_num_points(env_id, env_kwargs)
        if base_points is not None:
            factor = trial.suggest_categorical("num_points_factor", NUM_POINTS_FACTORS)
            env_kwargs["num_points"] = max(8, round(base_points * factor))
    elif is_image_obs_space(observation_space):
        pad = trial.suggest_categorical("shift2d_pad", [0, 2, 4, 8])
        hyperparams["augmentations"] = {"shift2d": {"pad": pad}} if pad > 0 else None
    return hyperparams, env_kwargs


def apply_structure_params(
    params: Mapping[str, Any],
    observation_space: spaces.Space,
    hyperparams: dict[str, Any],
    env_id: str,
    env_kwargs: dict[str, Any],
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Re-apply the structure parameters of a finished trial (``--trial-id``), without a live trial."""
    trial: Any = optuna.trial.FixedTrial(dict(params))  # same suggest_* API as a live trial
    return sample_drq_pc_structure(trial, observation_space, hyperparams, env_id, env_kwargs)


#: Our entries of RL Zoo's ``HYPERPARAMS_SAMPLER`` / ``HYPERPARAMS_CONVERTER``, and the structure samplers.
HYPERPARAMS_SAMPLER = {"drq_pc": sample_drq_pc_params, "drq": sample_drq_pc_params}
HYPERPARAMS_CONVERTER = {"drq_pc": convert_drq_pc_params, "drq": convert_drq_pc_params}
STRUCTURE_SAMPLER = {"drq_pc": sample_drq_pc_structure, "drq": sample_drq_pc_structure}
