"""Read an agent's hyperparameters from a zoo file, the way RL Zoo's ``ExperimentManager`` does.

RL Zoo format (https://github.com/DLR-RM/rl-baselines3-zoo): a YAML mapping from env id (or ``default``)
to model keyword arguments plus the zoo keys ``n_timesteps``, ``n_envs``, ``env_kwargs``, ``env_wrapper``,
``frame_stack``, ``normalize`` and ``callback``; ``policy_kwargs`` may be a Python string; learning-rate
strings ``lin_<value>`` are linear schedules.
"""

from __future__ import annotations

import copy
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch as th
import yaml
from torch import nn

if TYPE_CHECKING:
    from sb3_pointcloud.experiments.schema import AgentConfig

#: The one copy of the zoo files in the repository: ``zoo_hyperparams/`` at its root (what RL Zoo users pass
#: as ``--conf-file``), read in place by a checkout or an editable install
SOURCE_ZOO_DIR = Path(__file__).resolve().parents[2] / "zoo_hyperparams"
#: A wheel's copy of them, made at build time (``sb3_pointcloud/zoo/_build.py``; package data, as RL Zoo ships
#: its ``hyperparams/``), so an installed wheel reads the same hyperparameters as a checkout
PACKAGED_ZOO_DIR = Path(__file__).resolve().parents[1] / "zoo" / "hyperparams"
#: The zoo files this installation reads: the repository's where there is one, else the wheel's
DEFAULT_ZOO_DIR = SOURCE_ZOO_DIR if SOURCE_ZOO_DIR.is_dir() else PACKAGED_ZOO_DIR


def find_entry(
    agent: AgentConfig, zoo_dir: str | Path = DEFAULT_ZOO_DIR
) -> tuple[dict[str, Any] | None, str]:
    """The raw zoo entry of an agent and where it came from (``None`` if the file or entry is missing).

    Looks up ``hyperparams_key``, then ``env_id`` if no key was given, then ``default`` (as RL Zoo does)."""
    if agent.hyperparams_file is None:
        return None, "no zoo file"
    return zoo_entry(agent.hyperparams_file, agent.hyperparams_key or agent.env_id, zoo_dir)


def zoo_entry(
    file: str | Path, key: str, zoo_dir: str | Path = DEFAULT_ZOO_DIR
) -> tuple[dict[str, Any] | None, str]:
    """The raw entry ``key`` (else ``default``, as RL Zoo does) of a zoo file (a path, or a name in
    ``zoo_dir``) and where it came from; ``None`` and the reason if the file or entry is missing."""
    path = Path(file)
    if not path.is_absolute() and not path.exists():
        path = Path(zoo_dir) / path
    if not path.exists():
        return None, f"{path} not found"
    with open(path) as f:
        data = yaml.safe_load(f) or {}
    for candidate in (key, "default"):
        if candidate in data:
            return copy.deepcopy(data[candidate]), f"{path}:{candidate}"
    return None, f"no entry {key!r} in {path}"


def zoo_eval(value: Any) -> Any:
    """A zoo value as RL Zoo reads it: strings (``policy_kwargs``) evaluated with torch and nn in scope."""
    return eval(value, {"dict": dict, "nn": nn, "th": th, "torch": th}) if isinstance(value, str) else value


def merge_overrides(hyperparams: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """``hyperparams`` updated with ``overrides``; ``policy_kwargs`` (and its ``features_extractor_kwargs``)
    are merged key-wise instead of replaced, unless the override changes the extractor class (then its
    ``features_extractor_kwargs`` replace the old ones, which belong to the other extractor)."""
    out = copy.deepcopy(hyperparams)
    for key, value in overrides.items():
        if key == "policy_kwargs" and isinstance(value, dict):
            pk = dict(zoo_eval(out.get("policy_kwargs")) or {})
            new_class = value.get("features_extractor_class", pk.get("features_extractor_class"))
            replace = new_class != pk.get("features_extractor_class")
            for k, v in value.items():
                if k == "features_extractor_kwargs" and isinstance(v, dict) and not replace:
                    pk[k] = {**(pk.get(k) or {}), **v}
                else:
                    pk[k] = v
            out[key] = pk
        else:
            out[key] = copy.deepcopy(value)
    return out


#: The zoo-entry keys that :func:`preprocess` takes out of the model's hyperparameters: run settings (env,
#: wrapper, budget) or what the runner refuses or ignores
SETTING_KEYS = frozenset({"n_timesteps", "env_kwargs", "env_wrapper", "frame_stack", "n_envs", "normalize"})


def preprocess(hyperparams: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Split a zoo entry into model kwargs and run settings (``n_timesteps``, ``env_kwargs``,
    ``env_wrapper``, ``frame_stack``), converting strings as RL Zoo does."""
    from rl_zoo3.utils import get_wrapper_class

    hp = copy.deepcopy(hyperparams)
    settings: dict[str, Any] = {
        "n_timesteps": int(hp.pop("n_timesteps")) if "n_timesteps" in hp else None,
        "env_kwargs": dict(hp.pop("env_kwargs", None) or {}),
        "env_wrapper": get_wrapper_class(hp),
    }
    hp.pop("env_wrapper", None)
    if hp.pop("n_envs", 1) != 1:
        warnings.warn("n_envs > 1 is ignored: the experiment runner uses one env per run (and parallel runs)")
    if "frame_stack" in hp:
        # VecFrameStack would pair unrelated points: our envs stack clouds along the points axis themselves
        settings["env_kwargs"].setdefault("frame_stack", hp.pop("frame_stack"))
    if hp.pop("normalize", False):
        raise ValueError("normalize (VecNormalize) is not supported by the experiment runner")
    hp.pop("callback", None)
    for key in ("policy_kwargs", "replay_buffer_class", "replay_buffer_kwargs"):
        if key in hp:
            hp[key] = zoo_eval(hp[key])
    if isinstance(hp.get("learning_rate"), str):
        hp["learning_rate"] = learning_rate_value(hp["learning_rate"])
    if isinstance(hp.get("train_freq"), list):
        hp["train_freq"] = tuple(hp["train_freq"])
    return hp, settings


def learning_rate_value(text: str) -> Any:
    """A zoo learning rate given as text: RL Zoo's ``"lin_<value>"`` schedule, or a number that YAML read as
    a string (YAML 1.1 takes ``3e-4``, without a dot, for text: ``--hp learning_rate=3e-4``)."""
    from rl_zoo3.utils import SimpleLinearSchedule

    if text.startswith("lin_"):
        return SimpleLinearSchedule(float(text.removeprefix("lin_")))
    try:
        return float(text)
    except ValueError:
        raise ValueError(
            f"learning_rate {text!r} is neither a number nor RL Zoo's linear schedule 'lin_<value>'"
        ) from None


def agent_hyperparams(
    agent: AgentConfig, zoo_dir: str | Path = DEFAULT_ZOO_DIR
) -> tuple[dict[str, Any], dict[str, Any], str]:
    """Model kwargs, run settings (with ``env_kwargs`` = zoo entry's updated by the agent's) and the source.

    The zoo entry if there is one, else the agent's ``fallback_hyperparams``; then ``overrides``."""
    entry, source = find_entry(agent, zoo_dir)
    if entry is None:
        if not agent.fallback_hyperparams:
            raise ValueError(f"No hyperparameters for {agent.label!r}: {source} and no fallback")
        entry, source = copy.deepcopy(agent.fallback_hyperparams), f"paper defaults ({source})"
    hp, settings = preprocess(merge_overrides(entry, agent.overrides))
    settings["env_kwargs"] = {**settings["env_kwargs"], **agent.env_kwargs}
    return hp, settings, source
