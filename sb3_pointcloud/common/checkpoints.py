"""Checkpoints of a whole off-policy run, and an exact resume from them.

A run interrupted by Ctrl-C, a kill, the end of a session or a Slurm preemption continues from its last
checkpoint and ends with the same bits as the run that was never interrupted. That is tested on CPU in fp32
(``tests/test_checkpoints.py``), where every op is deterministic at a fixed thread count. CPU bf16 kernels
are too, but untested here (no bf16 CPU in CI). On CUDA, kernels with atomics (the sparse conv's
scatter-max, ``index_add``) are not deterministic: there a resumed run continues the same run statistically,
not to the bit.

**What a checkpoint holds** (one folder ``checkpoints/step_<n>/``, written in full, fsync'd, then renamed
into place; the last two are kept):

- ``model.zip``: the policy, its optimizers, ``log_ent_coef`` and its optimizer, the update count, the
  episode count and the current observation (SB3's own save);
- ``replay_buffer.pkl``: the replay buffer as it is (the package's compact buffer pickles compactly);
- ``state.pkl``: the Python, NumPy and torch RNG states, the action space's sampler, the augmentations'
  generators, the RNG states of every layer of the training env as they were *before* the episode in
  progress was reset, the evaluation callback's schedule and results and its env's RNG states, and the
  monitor's episode count;
- ``evaluations.npz``: the periodic evaluations so far;
- ``checkpoint.json``: the format, the package / SB3 / torch versions, the run's config, the step, and the
  SHA-256 of each file (written last: a folder without it is not a checkpoint).

**The defined point.** A checkpoint is taken between two steps, at the first episode start at or after each
``every`` agent steps (one-step Reacher3D episodes: every ``every`` steps exactly; DMC: at the next episode
end). There the env's only state is its RNGs: the resumed env is brought back by restoring them as they were
before that reset and resetting it again, which must give the same observation (checked; a mismatch warns
and continues with the new one). Saving the physics of an episode in progress would need each simulator's
own state API; an episode start needs none. A run killed inside an episode redoes that part of it from its
start, exactly as it went.

What cannot be identical: the monitor's ``t`` column (wall time) and TensorBoard events written between the
checkpoint and the kill, which stay in the event file (TensorBoard shows the resumed ones after them).

Paper: "On the Efficacy of 3D Point Cloud Reinforcement Learning", https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

import copy
import hashlib
import importlib.metadata
import json
import os
import pickle
import random
import shutil
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper

#: bumped whenever what a checkpoint holds changes: a checkpoint of another format is not resumed
CHECKPOINT_FORMAT = 1
CHECKPOINTS = "checkpoints"
MANIFEST = "checkpoint.json"
MODEL, BUFFER, STATE, EVALUATIONS = "model.zip", "replay_buffer.pkl", "state.pkl", "evaluations.npz"
#: the :class:`~stable_baselines3.common.callbacks.EvalCallback` attributes that make its schedule and results
EVAL_CALLBACK_STATE = (
    "n_calls",
    "best_mean_reward",
    "last_mean_reward",
    "evaluations_results",
    "evaluations_timesteps",
    "evaluations_length",
    "evaluations_successes",
    "_is_success_buffer",
)
#: the modules whose objects the env scan descends into (the simulators' own objects hold their RNGs there)
_SCANNED_MODULES = ("sb3_pointcloud", "gymnasium", "dm_control", "shimmy", "stable_baselines3", "mani_skill")


def default_checkpoint_every(timesteps: int) -> int:
    """The default checkpoint period: a tenth of the budget (at least one step)."""
    return max(1, timesteps // 10)


class CheckpointError(RuntimeError):
    """No checkpoint of a run can be resumed (all corrupt, or of another format), or its config differs."""


def package_versions() -> dict[str, str]:
    """The versions a checkpoint is tied to: this package, SB3 and torch."""
    import stable_baselines3

    try:  # common/ imports nothing above it: the installed distribution's version
        package = importlib.metadata.version("sb3_pointcloud")
    except importlib.metadata.PackageNotFoundError:
        package = "unknown (not installed)"
    return {
        "sb3_pointcloud": package,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": th.__version__,
    }


# --- RNG states of an env's layers ------------------------------------------------------------------------


def _scan(
    obj: Any, path: tuple[str, ...], out: dict[tuple[str, ...], Any], seen: set[int], depth: int
) -> None:
    if id(obj) in seen or depth > 8:
        return
    seen.add(id(obj))
    for name in getattr(type(obj), "resume_attributes", ()):
        out[(*path, name)] = ("value", copy.deepcopy(getattr(obj, name)))
    for name, value in list(vars(obj).items()):
        key = (*path, name)
        if isinstance(value, np.random.Generator):
            out[key] = ("generator", copy.deepcopy(value.bit_generator.state))
        elif isinstance(value, np.random.RandomState):
            out[key] = ("random_state", value.get_state())
        elif value is None and name in ("_rng", "_np_random", "_random"):
            out[key] = ("none", None)  # a lazily made RNG not made yet
        elif hasattr(value, "__dict__") and type(value).__module__.startswith(_SCANNED_MODULES):
            _scan(value, key, out, seen, depth + 1)


def capture_rng_state(env: Any) -> dict[tuple[str, ...], Any]:
    """The state of every NumPy RNG reachable from ``env`` through its wrappers and the simulator objects of
    the known packages (a gymnasium env's ``np_random``, the point-cloud wrappers' samplers, dm_control's
    task ``RandomState``), by attribute path, and the values of the attributes a class names in its
    ``resume_attributes`` (e.g. whether the DMC task has been seeded)."""
    out: dict[tuple[str, ...], Any] = {}
    _scan(env, (), out, set(), 0)
    return out


def restore_rng_state(env: Any, state: Mapping[tuple[str, ...], Any]) -> None:
    """Put back the states of :func:`capture_rng_state` into an env built the same way."""
    for path, (kind, value) in state.items():
        owner = env
        for name in path[:-1]:
            owner = getattr(owner, name)
        name = path[-1]
        current = getattr(owner, name, None)
        if kind == "value" or kind == "none":
            setattr(owner, name, copy.deepcopy(value))
        elif kind == "generator":
            if not isinstance(current, np.random.Generator):
                current = np.random.Generator(getattr(np.random, value["bit_generator"])())
                setattr(owner, name, current)
            current.bit_generator.state = copy.deepcopy(value)
        else:
            if not isinstance(current, np.random.RandomState):
                current = np.random.RandomState()
                setattr(owner, name, current)
            current.set_state(value)


class ResumableEnv(gym.Wrapper):
    """Remembers the RNG states of the env below it as they were before its last reset, and that reset's
    arguments and observation: what :class:`RunCheckpoint` needs to bring a new env to the same episode
    start. Wrap it outermost, around the ``Monitor``.

    :param env: the training env.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.pre_reset_rng: dict[tuple[str, ...], Any] | None = None
        self.reset_kwargs: dict[str, Any] = {}
        self.reset_observation: Any = None

    def reset(self, **kwargs: Any):
        self.pre_reset_rng = capture_rng_state(self.env)
        self.reset_kwargs = dict(kwargs)
        obs, info = self.env.reset(**kwargs)
        self.reset_observation = copy.deepcopy(obs)
        return obs, info

    def replay_reset(self, pre_reset_rng: Mapping[tuple[str, ...], Any], kwargs: Mapping[str, Any]) -> Any:
        """Restore ``pre_reset_rng`` and reset with ``kwargs`` again: the same episode start (its observation
        is returned)."""
        restore_rng_state(self.env, pre_reset_rng)
        return self.reset(**kwargs)[0]


def gym_envs(venv: VecEnv) -> list[gym.Env]:
    """The gymnasium envs inside a ``DummyVecEnv`` (through VecEnv wrappers such as ``VecTransposeImage``)."""
    while isinstance(venv, VecEnvWrapper):
        venv = venv.venv
    if not isinstance(venv, DummyVecEnv):
        raise CheckpointError(f"Exact resume needs a DummyVecEnv (the env in this process), got {type(venv)}")
    return list(venv.envs)


def find_wrapper(env: gym.Env, cls: type) -> Any:
    """The first wrapper of type ``cls`` in ``env``'s chain, or ``None``."""
    while env is not None:
        if isinstance(env, cls):
            return env
        env = getattr(env, "env", None)  # type: ignore[assignment]
    return None


def _observations_equal(a: Any, b: Any) -> bool:
    if isinstance(a, Mapping):
        return (
            isinstance(b, Mapping)
            and a.keys() == b.keys()
            and all(_observations_equal(a[k], b[k]) for k in a)
        )
    return np.array_equal(np.asarray(a), np.asarray(b))


# --- the global and the model's RNGs ----------------------------------------------------------------------


def global_rng_state() -> dict[str, Any]:
    """Python's, NumPy's and torch's global RNG states (CUDA's where there is one)."""
    state = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": th.get_rng_state()}
    if th.cuda.is_available():
        state["cuda"] = th.cuda.get_rng_state_all()
    return state


def set_global_rng_state(state: Mapping[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    th.set_rng_state(state["torch"])
    if "cuda" in state and th.cuda.is_available():
        th.cuda.set_rng_state_all(state["cuda"])


def _augmentation_generators(model: Any) -> list[th.Generator]:
    augment = getattr(model, "augment", None)
    modules = augment.modules() if isinstance(augment, th.nn.Module) else []
    found = (getattr(m, "generator", None) for m in modules)
    return [g for g in found if isinstance(g, th.Generator)]


# --- files ------------------------------------------------------------------------------------------------


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def checkpoint_dirs(run_dir: str | os.PathLike) -> list[Path]:
    """The checkpoint folders of a run, newest first (unfinished ``.tmp`` folders excluded)."""
    root = Path(run_dir) / CHECKPOINTS
    if not root.is_dir():
        return []
    found = [p for p in root.iterdir() if p.is_dir() and p.name.startswith("step_") and not p.suffix]
    return sorted(found, key=lambda p: int(p.name.split("_")[1]), reverse=True)


def _check(folder: Path) -> dict[str, Any]:
    """The manifest of a complete, intact checkpoint of this format and these versions, else
    ``ValueError``."""
    manifest_path = folder / MANIFEST
    if not manifest_path.exists():
        raise ValueError("no checkpoint.json (the write did not finish)")
    try:
        manifest = json.loads(manifest_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"checkpoint.json is not JSON ({error})") from None
    if manifest.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"format {manifest.get('format')!r}, this version reads {CHECKPOINT_FORMAT}")
    if manifest.get("versions") != package_versions():
        raise ValueError(f"written by {manifest.get('versions')}, this is {package_versions()}")
    for name, digest in manifest["files"].items():
        if not (folder / name).exists():
            raise ValueError(f"{name} is missing")
        if _sha256(folder / name) != digest:
            raise ValueError(f"{name} is truncated or corrupt (its SHA-256 differs from the manifest's)")
    return manifest


def latest_checkpoint(run_dir: str | os.PathLike) -> tuple[Path, dict[str, Any]] | None:
    """The newest intact checkpoint of a run and its manifest; ``None`` if the run has none.

    A corrupt, truncated or foreign checkpoint (another format or package version) is skipped with a
    warning for the one before it; if every one is, :class:`CheckpointError`: the run is never silently
    restarted (delete its folder, or its ``checkpoints/``, to start over)."""
    problems = []
    for folder in checkpoint_dirs(run_dir):
        try:
            manifest = _check(folder)
        except ValueError as error:
            problems.append(f"{folder}: {error}")
            warnings.warn(f"Skipping checkpoint {folder}: {error}", RuntimeWarning, stacklevel=2)
            continue
        return folder, manifest
    if problems:
        raise CheckpointError(
            "No checkpoint of this run can be resumed:\n  " + "\n  ".join(problems) + "\nDelete "
            f"{Path(run_dir) / CHECKPOINTS} (or the run folder) to start the run over."
        )
    return None


def _stable(value: Any) -> Any:
    """A JSON form of a config value that is the same in every process (``str`` of an object would hold its
    address): a class or function by its qualified name, another object by its type and attributes."""
    if isinstance(value, type) or (callable(value) and hasattr(value, "__qualname__")):
        return f"{value.__module__}.{value.__qualname__}"
    if hasattr(value, "__dict__"):
        return {"type": f"{type(value).__module__}.{type(value).__qualname__}", **vars(value)}
    return repr(value)


class RunCheckpoint:
    """Writes and resumes the checkpoints of one run folder (see the module's docstring).

    :param run_dir: the run's folder (checkpoints go to ``<run_dir>/checkpoints/``).
    :param config: the run's config (JSON-serialisable); a checkpoint with another config is refused.
    :param keep: checkpoints kept (older ones are deleted once a newer one is in place).
    """

    def __init__(self, run_dir: str | os.PathLike, config: Mapping[str, Any], keep: int = 2):
        if keep < 1:
            raise ValueError(f"keep must be >= 1, got {keep}")
        self.run_dir = Path(run_dir)
        self.config = json.loads(json.dumps(config, default=_stable))  # as it reads back from JSON
        self.keep = keep

    # writing ------------------------------------------------------------------------------------------
    def save(
        self,
        model: Any,
        eval_callback: EvalCallback | None = None,
        monitor: Any = None,
    ) -> Path:
        """Write a checkpoint of ``model`` at an episode start (``model.num_timesteps`` names it)."""
        (env,) = gym_envs(model.get_env())
        resumable = find_wrapper(env, ResumableEnv)
        if resumable is None or resumable.pre_reset_rng is None:
            raise CheckpointError("The training env needs a ResumableEnv wrapper that has been reset")
        step = int(model.num_timesteps)
        root = self.run_dir / CHECKPOINTS
        final, tmp = root / f"step_{step:09d}", root / f"step_{step:09d}.tmp"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        model.save(tmp / MODEL)
        model.save_replay_buffer(tmp / BUFFER)
        state: dict[str, Any] = {
            "global_rng": global_rng_state(),
            "action_space": copy.deepcopy(model.action_space.np_random.bit_generator.state),
            "augmentation_generators": [g.get_state() for g in _augmentation_generators(model)],
            "env_pre_reset_rng": resumable.pre_reset_rng,
            "env_reset_kwargs": resumable.reset_kwargs,
            "env_reset_observation": resumable.reset_observation,
        }
        if monitor is not None:
            state["monitor"] = {
                "episodes": len(monitor.episode_returns),
                "lists": copy.deepcopy(
                    (
                        monitor.episode_returns,
                        monitor.episode_lengths,
                        monitor.episode_times,
                        monitor.total_steps,
                    )
                ),
            }
        if eval_callback is not None:
            state["eval_callback"] = {
                k: copy.deepcopy(getattr(eval_callback, k)) for k in EVAL_CALLBACK_STATE
            }
            state["eval_env_rng"] = [capture_rng_state(e) for e in gym_envs(eval_callback.eval_env)]
            evaluations = Path(f"{eval_callback.log_path}.npz") if eval_callback.log_path else None
            if evaluations is not None and evaluations.exists():
                shutil.copy2(evaluations, tmp / EVALUATIONS)
        with open(tmp / STATE, "wb") as f:
            pickle.dump(state, f, protocol=pickle.HIGHEST_PROTOCOL)
        files = {p.name: _sha256(p) for p in sorted(tmp.iterdir())}
        manifest = {
            "format": CHECKPOINT_FORMAT,
            "versions": package_versions(),
            "step": step,
            "config": self.config,
            "files": files,
        }
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2))
        for p in tmp.iterdir():
            _fsync(p)
        _fsync(tmp)
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
        _fsync(root)
        for old in checkpoint_dirs(self.run_dir)[self.keep :]:
            shutil.rmtree(old, ignore_errors=True)
        return final

    def clear(self) -> None:
        """Delete every checkpoint (a finished run no longer needs them)."""
        shutil.rmtree(self.run_dir / CHECKPOINTS, ignore_errors=True)

    # resuming -----------------------------------------------------------------------------------------
    def latest(self) -> tuple[Path, dict[str, Any]] | None:
        """:func:`latest_checkpoint`, refused with :class:`CheckpointError` if its config is another
        run's."""
        found = latest_checkpoint(self.run_dir)
        if found is not None and found[1]["config"] != self.config:
            raise CheckpointError(
                f"The checkpoint {found[0]} is of another run config, not resumed:\n  checkpoint: "
                f"{json.dumps(found[1]['config'], sort_keys=True)}\n  this run:   "
                f"{json.dumps(self.config, sort_keys=True)}\nUse another output folder, or delete "
                f"{self.run_dir / CHECKPOINTS} to start this run over."
            )
        return found

    @staticmethod
    def truncate_monitor(folder: Path, monitor_csv: str | os.PathLike) -> None:
        """Cut a monitor CSV back to the episodes of the checkpoint in ``folder`` (its two header lines kept),
        before a ``Monitor(..., override_existing=False)`` appends to it."""
        with open(folder / STATE, "rb") as f:
            episodes = pickle.load(f).get("monitor", {}).get("episodes")
        path = Path(monitor_csv)
        if episodes is None or not path.exists():
            return
        lines = path.read_text().splitlines(keepends=True)
        path.write_text("".join(lines[: 2 + episodes]))

    def resume(
        self,
        algo: Any,
        folder: Path,
        env: Any,
        eval_callback: EvalCallback | None = None,
        monitor: Any = None,
        **load_kwargs: Any,
    ) -> Any:
        """The model of the checkpoint in ``folder`` on ``env`` (a new env built as the run's, with a
        :class:`ResumableEnv`), with everything else put back as it was, ready for
        ``learn(remaining, reset_num_timesteps=False)``."""
        model = algo.load(folder / MODEL, env=env, force_reset=False, **load_kwargs)
        model.load_replay_buffer(folder / BUFFER)
        with open(folder / STATE, "rb") as f:
            state = pickle.load(f)
        (gym_env,) = gym_envs(model.get_env())
        resumable = find_wrapper(gym_env, ResumableEnv)
        if resumable is None:
            raise CheckpointError("The training env needs a ResumableEnv wrapper to resume")
        obs = resumable.replay_reset(state["env_pre_reset_rng"], state["env_reset_kwargs"])
        if not _observations_equal(obs, state["env_reset_observation"]):
            warnings.warn(
                "The resumed env did not reproduce the episode start of the checkpoint (a simulator that is "
                "not deterministic given its RNGs): the run continues from the new start, not exactly",
                RuntimeWarning,
                stacklevel=2,
            )
            model._last_obs = model.get_env().reset()  # type: ignore[union-attr]
        if monitor is not None and "monitor" in state:
            lists = copy.deepcopy(state["monitor"]["lists"])
            monitor.episode_returns, monitor.episode_lengths, monitor.episode_times, monitor.total_steps = (
                lists
            )
        if eval_callback is not None and "eval_callback" in state:
            for key, value in state["eval_callback"].items():
                setattr(eval_callback, key, copy.deepcopy(value))
            for e, rng in zip(gym_envs(eval_callback.eval_env), state["eval_env_rng"], strict=True):
                restore_rng_state(e, rng)
            if eval_callback.log_path:
                evaluations = Path(f"{eval_callback.log_path}.npz")
                if (folder / EVALUATIONS).exists():
                    shutil.copy2(folder / EVALUATIONS, evaluations)
                elif evaluations.exists():
                    evaluations.unlink()  # written after the checkpoint: redone
        for generator, saved in zip(
            _augmentation_generators(model), state["augmentation_generators"], strict=True
        ):
            generator.set_state(saved)
        model.action_space.np_random.bit_generator.state = copy.deepcopy(state["action_space"])
        set_global_rng_state(state["global_rng"])  # last: nothing above may draw from them
        return model


class CheckpointCallback(BaseCallback):
    """Writes a :class:`RunCheckpoint` at the first episode start at or after every ``every`` agent steps
    (between two steps: after a step is stored and trained on, before the next action). One env only.

    :param checkpoint: the run's :class:`RunCheckpoint`.
    :param every: agent steps between checkpoints.
    :param eval_callback: the run's ``EvalCallback``, whose schedule and results go into the checkpoint.
    :param monitor: the training env's ``Monitor``, whose episode count goes into the checkpoint.
    :param verbose: 1 prints each checkpoint's path.
    """

    def __init__(
        self,
        checkpoint: RunCheckpoint,
        every: int,
        eval_callback: EvalCallback | None = None,
        monitor: Any = None,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        if every < 1:
            raise ValueError(f"checkpoint every must be >= 1 step, got {every}")
        self.checkpoint = checkpoint
        self.every = every
        self.eval_callback = eval_callback
        self.monitor = monitor
        self.next_due = every
        self.last_saved: int | None = None
        #: whether the last step ended the episode (SB3's off-policy loop keeps no such flag of its own)
        self.at_episode_start = True

    def _init_callback(self) -> None:
        if self.model.n_envs != 1:
            raise ValueError(f"Exact resume needs one training env, got n_envs={self.model.n_envs}")
        self.next_due = (self.model.num_timesteps // self.every + 1) * self.every
        self.last_saved = self.model.num_timesteps  # a resumed run: its checkpoint is this step's

    def _on_rollout_start(self) -> None:
        step = self.model.num_timesteps
        if step >= self.next_due and self.at_episode_start and step != self.last_saved:
            path = self.checkpoint.save(self.model, self.eval_callback, self.monitor)
            self.last_saved = step
            self.next_due = (step // self.every + 1) * self.every
            if self.verbose:
                print(f"checkpoint at step {step}: {path}")

    def _on_step(self) -> bool:
        self.at_episode_start = bool(np.all(self.locals["dones"]))
        return True
