"""Registration of ``sb3_pointcloud`` in RL Zoo: algorithms, Optuna samplers and three scoped fixes.

Called by the install-time hook (``sb3_pointcloud_zoo_hook``) right after RL Zoo's modules execute, or
explicitly through :func:`register_zoo` (``python -m sb3_pointcloud.zoo`` does that). All functions are
idempotent.

- ``rl_zoo3.utils``: ``ALGOS["drq_pc"]`` and ``ALGOS["drq"]`` (both :class:`~sb3_pointcloud.drq.DrQ`;
  ``drq_pc`` for point clouds, ``drq`` for the image baselines, so their logs do not mix), and
  ``import sb3_pointcloud`` (envs and the ``"PointCloudPolicy"`` alias). ``create_test_env`` is wrapped
  so that ``record_video`` also uses the YAML ``env_kwargs`` of our envs, as ``enjoy`` does.
- ``rl_zoo3.hyperparams_opt``: our ``HYPERPARAMS_SAMPLER`` / ``HYPERPARAMS_CONVERTER`` entries.
- ``rl_zoo3.exp_manager``: ``ExperimentManager`` methods wrapped, and only for our algorithms or envs
  (ids ``sb3_pointcloud/...``), so other RL Zoo runs are unchanged:

  * ``objective``: also samples the observation-dependent parameters (augmentations, PointNet widths,
    number of points as an env kwarg) of :data:`~sb3_pointcloud.zoo.hyperparams_opt.STRUCTURE_SAMPLER`;
  * ``_preprocess_hyperparams``: evaluation envs use the YAML ``env_kwargs`` too (RL Zoo 2.9 builds
    them with the CLI ``--env-kwargs`` only, so a point-cloud agent would be evaluated on a state env),
    and ``--trial-id`` re-applies the structure parameters of the trial;
  * ``hyperparameters_optimization``: an RDB ``--storage`` URL becomes an RDB storage with heartbeat and
    retry of stale trials (:mod:`sb3_pointcloud.zoo.storage`);
  * ``create_envs``: a ``sb3_pointcloud/ManiSkill-*`` env whose ``env_kwargs`` name a ``sim_backend``
    becomes one batched :class:`~sb3_pointcloud.envs.maniskill.ManiSkillPointCloudVecEnv` of ``n_envs``
    scenes (GPU simulation, ``sim_backend: physx_cuda``) instead of ``n_envs`` separate env processes.
"""

from __future__ import annotations

import copy
import functools
import os
import re
import sys
import types
from collections.abc import Callable
from typing import Any

#: Algorithms we add to RL Zoo, by name.
ALGO_NAMES = ("drq_pc", "drq")
#: Gymnasium namespace of our envs.
ENV_NAMESPACE = "sb3_pointcloud/"
_PATCHED = "_sb3_pointcloud_patched"


def _algos() -> dict[str, type]:
    from sb3_pointcloud.drq import DrQ
    from sb3_pointcloud.registry import register_all

    register_all()  # idempotent (``import sb3_pointcloud`` does it too)

    return {name: DrQ for name in ALGO_NAMES}


def _is_ours(manager: Any) -> bool:
    return manager.algo in ALGO_NAMES or str(manager.env_name.gym_id).startswith(ENV_NAMESPACE)


def _wrap_once(owner: Any, name: str, make_wrapper: Callable[[Callable], Callable]) -> None:
    original = getattr(owner, name)
    if getattr(original, _PATCHED, False):
        return
    wrapper = functools.wraps(original)(make_wrapper(original))
    setattr(wrapper, _PATCHED, True)
    setattr(owner, name, wrapper)


# ----------------------------------------------------------------------------------------------- utils
def _create_test_env_wrapper(original: Callable) -> Callable:
    def create_test_env(env_id: str, *args: Any, **kwargs: Any) -> Any:
        hyperparams = kwargs.get("hyperparams") or {}
        if str(env_id).startswith(ENV_NAMESPACE) and isinstance(hyperparams.get("env_kwargs"), dict):
            # record_video ignores the YAML env_kwargs (enjoy pops them before): merge them under the others
            hyperparams = dict(hyperparams)
            kwargs["env_kwargs"] = {**hyperparams.pop("env_kwargs"), **(kwargs.get("env_kwargs") or {})}
            kwargs["hyperparams"] = hyperparams
        return original(env_id, *args, **kwargs)

    return create_test_env


def on_utils_imported(utils: types.ModuleType) -> None:
    """Add our algorithms to ``rl_zoo3.utils.ALGOS`` and import ``sb3_pointcloud``."""
    for name, algo in _algos().items():
        utils.ALGOS.setdefault(name, algo)
    _wrap_once(utils, "create_test_env", _create_test_env_wrapper)
    package = sys.modules.get("rl_zoo3")
    if package is not None and hasattr(package, "create_test_env"):  # ``from rl_zoo3 import create_test_env``
        package.create_test_env = utils.create_test_env  # type: ignore[attr-defined]


# ------------------------------------------------------------------------------------- hyperparams_opt
def on_hyperparams_opt_imported(hyperparams_opt: types.ModuleType) -> None:
    """Add our samplers and converters to RL Zoo's dicts."""
    from sb3_pointcloud.zoo import hyperparams_opt as ours

    for name in ours.HYPERPARAMS_SAMPLER:
        hyperparams_opt.HYPERPARAMS_SAMPLER.setdefault(name, ours.HYPERPARAMS_SAMPLER[name])
        hyperparams_opt.HYPERPARAMS_CONVERTER.setdefault(name, ours.HYPERPARAMS_CONVERTER[name])


# ----------------------------------------------------------------------------------------- exp_manager
def _observation_space(manager: Any) -> Any:
    """Observation space of the training env (cached on the manager)."""
    space = getattr(manager, "_sb3pc_observation_space", None)
    if space is None:
        env = manager.create_envs(1, no_log=True)
        space = env.observation_space
        env.close()
        manager._sb3pc_observation_space = space
    return space


def _objective_wrapper(original: Callable) -> Callable:
    def objective(self: Any, trial: Any) -> float:
        from sb3_pointcloud.zoo.hyperparams_opt import STRUCTURE_SAMPLER

        sampler = STRUCTURE_SAMPLER.get(self.algo)
        if sampler is None:
            return original(self, trial)
        hyperparams, env_kwargs = sampler(
            trial, _observation_space(self), self._hyperparams, self.env_name.gym_id, self.env_kwargs
        )
        eval_env_kwargs = dict(self.eval_env_kwargs)
        if "num_points" in env_kwargs:  # evaluate on the observation shape the agent trains on
            eval_env_kwargs["num_points"] = env_kwargs["num_points"]
        # A shallow copy per trial: thread-safe with --n-jobs, the manager itself is left unchanged
        manager = copy.copy(self)
        manager._hyperparams, manager.env_kwargs, manager.eval_env_kwargs = (
            hyperparams,
            env_kwargs,
            eval_env_kwargs,
        )
        return original(manager, trial)

    return objective


def _preprocess_hyperparams_wrapper(original: Callable) -> Callable:
    def _preprocess_hyperparams(self: Any, hyperparams: dict[str, Any]) -> Any:
        result = original(self, hyperparams)
        if not _is_ours(self):
            return result
        if self._eval_env_kwargs_args is None:
            self.eval_env_kwargs = self.env_kwargs
        if self.storage and self.study_name and self.trial_id and self.algo in ALGO_NAMES:  # as RL Zoo
            result = (_apply_trial_structure(self, result[0]), *result[1:])
        return result

    return _preprocess_hyperparams


def _apply_trial_structure(manager: Any, hyperparams: dict[str, Any]) -> dict[str, Any]:
    """``--trial-id``: re-apply augmentations / widths / number of points of the stored trial."""
    import gymnasium as gym

    from sb3_pointcloud.zoo.hyperparams_opt import apply_structure_params

    params = manager.load_trial(manager.storage, manager.study_name, manager.trial_id, convert=False)
    env = gym.make(manager.env_name.gym_id, **manager.env_kwargs)
    space = env.observation_space
    env.close()
    hyperparams, env_kwargs = apply_structure_params(
        params, space, hyperparams, manager.env_name.gym_id, manager.env_kwargs
    )
    manager.env_kwargs = env_kwargs
    if manager._eval_env_kwargs_args is None:
        manager.eval_env_kwargs = env_kwargs
    print(f"Structure parameters of trial {manager.trial_id}: {params}")
    return hyperparams


def _hyperparameters_optimization_wrapper(original: Callable) -> Callable:
    def hyperparameters_optimization(self: Any) -> None:
        from sb3_pointcloud.zoo.storage import is_rdb_url, storage_from_env

        if not (_is_ours(self) and is_rdb_url(self.storage)):
            return original(self)
        url = self.storage
        self.storage = storage_from_env(url)
        try:
            return original(self)
        finally:
            self.storage = url

    return hyperparameters_optimization


def _create_envs_wrapper(original: Callable) -> Callable:
    def create_envs(self: Any, n_envs: int, eval_env: bool = False, no_log: bool = False) -> Any:
        from sb3_pointcloud.envs.maniskill import batched_vec_env_kwargs

        env_kwargs = self.eval_env_kwargs if eval_env else self.env_kwargs
        batched = batched_vec_env_kwargs(str(self.env_name.gym_id), env_kwargs)
        if batched is None:
            return original(self, n_envs, eval_env=eval_env, no_log=no_log)
        from stable_baselines3.common.vec_env import VecMonitor

        from sb3_pointcloud.envs.maniskill.vec_env import ManiSkillPointCloudVecEnv

        seed = None if self.seed is None else self.seed + (10_000 if eval_env else 0)
        venv = ManiSkillPointCloudVecEnv(num_envs=n_envs, seed=seed, **batched)
        log_dir = None if eval_env or no_log else self.save_path
        return VecMonitor(venv, filename=None if log_dir is None else f"{log_dir}/batched")

    return create_envs


def _create_callbacks_wrapper(original: Callable) -> Callable:
    """``--save-freq N --save-replay-buffer`` for our algorithms: each ``rl_model_<n>_steps.zip`` gets its
    replay buffer beside it (``rl_model_replay_buffer_<n>_steps.pkl``; RL Zoo alone saves the buffer only
    when the run ends or is stopped with Ctrl-C), so that ``-i`` on a checkpoint of a killed run continues
    with the transitions it had."""

    def create_callbacks(self: Any) -> None:
        original(self)
        if not (_is_ours(self) and self.save_replay_buffer):
            return
        from stable_baselines3.common.callbacks import CheckpointCallback

        for callback in self.callbacks:
            if type(callback) is CheckpointCallback:
                callback.save_replay_buffer = True

    return create_callbacks


def _load_pretrained_agent_wrapper(original: Callable) -> Callable:
    """``-i logs/.../rl_model_<n>_steps.zip``: the replay buffer of that checkpoint, where there is one, not
    the ``replay_buffer.pkl`` of the run's end (RL Zoo reads only that one, from the model's folder)."""

    def load_pretrained_agent(self: Any, hyperparams: dict[str, Any], env: Any) -> Any:
        model = original(self, hyperparams, env)
        if not _is_ours(self):
            return model
        match = re.fullmatch(r"(.*)_(\d+)_steps\.zip", os.path.basename(self.trained_agent))
        if match is not None:
            buffer = os.path.join(
                os.path.dirname(self.trained_agent),
                f"{match.group(1)}_replay_buffer_{match.group(2)}_steps.pkl",
            )
            if os.path.exists(buffer):
                print(f"Loading the replay buffer of this checkpoint: {buffer}")
                model.load_replay_buffer(buffer)
        return model

    return load_pretrained_agent


def on_exp_manager_imported(exp_manager: types.ModuleType) -> None:
    """Wrap ``ExperimentManager`` methods (for our algorithms and envs only)."""
    manager_cls = exp_manager.ExperimentManager
    _wrap_once(manager_cls, "create_envs", _create_envs_wrapper)
    _wrap_once(manager_cls, "objective", _objective_wrapper)
    _wrap_once(manager_cls, "_preprocess_hyperparams", _preprocess_hyperparams_wrapper)
    _wrap_once(manager_cls, "hyperparameters_optimization", _hyperparameters_optimization_wrapper)
    _wrap_once(manager_cls, "create_callbacks", _create_callbacks_wrapper)
    _wrap_once(manager_cls, "_load_pretrained_agent", _load_pretrained_agent_wrapper)


def register_zoo() -> None:
    """Register everything in RL Zoo now (imports RL Zoo); what the hook does lazily. Idempotent."""
    import rl_zoo3.exp_manager
    import rl_zoo3.hyperparams_opt
    import rl_zoo3.utils

    on_utils_imported(rl_zoo3.utils)
    on_hyperparams_opt_imported(rl_zoo3.hyperparams_opt)
    on_exp_manager_imported(rl_zoo3.exp_manager)
