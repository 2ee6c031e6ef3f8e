"""Input checks that turn bad values into clear errors at the boundary, instead of failures deep inside
``torch.distributions`` or silently wrong training (https://arxiv.org/abs/2306.06799 pipeline)."""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch as th


def all_finite(tensor: th.Tensor) -> bool:
    """Whether every element of ``tensor`` is finite (integer and empty tensors are). One min / max reduction:
    NaN propagates through it and an inf is its own extreme. On a CPU that is 7-14x faster than
    ``isfinite(tensor).all()``, which makes three passes (``eq``, ``abs``, ``ne``) and a bool copy: 3.7 vs
    0.5 ms for a DrQ replay batch of 32 x 3069 x 9 fp32 points, read twice per update."""
    if not tensor.is_floating_point() or tensor.numel() == 0:
        return True
    return bool(th.isfinite(th.stack(th.aminmax(tensor))).all())


def _non_finite_count(value: Any) -> int:
    if isinstance(value, th.Tensor):
        # one reduction, no copy; the count is only computed on failure
        return 0 if all_finite(value) else int((~th.isfinite(value)).sum())
    array = np.asarray(value)
    if not np.issubdtype(array.dtype, np.floating):
        return 0
    return int(np.count_nonzero(~np.isfinite(array)))


def check_finite_observation(obs: Any, where: str) -> None:
    """Raise ``ValueError`` if a (batch of) observation(s) holds NaN or inf, naming the entry.

    :param obs: a tensor / array or a dict of them (integer entries, e.g. uint8 images, always pass).
    :param where: what received the observation, for the message (``"predict"``, ``"a replay batch"``).
    """
    entries = obs.items() if isinstance(obs, Mapping) else [(None, obs)]
    for key, value in entries:
        count = _non_finite_count(value)
        if count:
            entry = "" if key is None else f" entry {key!r}"
            raise ValueError(
                f"Observation{entry} given to {where} has {count} NaN/inf values: the env produced "
                "non-finite values (e.g. NaN coordinates or state); fix the env or drop such points in "
                "post-processing"
            )


def check_observation_keys(obs: Any, space: Any, where: str) -> None:
    """Raise ``ValueError`` unless ``obs`` has the structure of ``space``: a dict with exactly its keys for a
    ``spaces.Dict``, an array (not a dict) otherwise; SB3 would raise a bare ``KeyError`` deep inside."""
    from gymnasium import spaces

    if isinstance(space, spaces.Dict):
        if not isinstance(obs, Mapping):
            keys = sorted(space.spaces)
            raise ValueError(f"{where} takes a dict with keys {keys}, got {type(obs).__name__}")
        missing, extra = sorted(set(space.spaces) - set(obs)), sorted(set(obs) - set(space.spaces))
        if missing or extra:
            raise ValueError(
                f"Observation given to {where} has keys {sorted(obs)}, the observation space "
                f"{sorted(space.spaces)} (missing {missing}, unknown {extra})"
            )
    elif isinstance(obs, Mapping):
        raise ValueError(f"{where} takes an array for the space {space}, got a dict with keys {sorted(obs)}")


class CheckedObservationsMixin:
    """For SB3 policies: ``predict`` (``obs_to_tensor``) rejects observations whose keys do not match the
    observation space with a ``ValueError`` (wrong shapes are SB3's own ``ValueError``)."""

    observation_space: Any

    def obs_to_tensor(self, observation: Any) -> Any:
        check_observation_keys(observation, self.observation_space, "predict")
        return super().obs_to_tensor(observation)  # type: ignore[misc]


def as_whole_number(value: Any, name: str, minimum: int = 1) -> int:
    """``value`` as an int >= ``minimum``: ints and whole floats (``2.0`` from YAML or ``-params``) pass,
    anything else raises ``ValueError``."""
    whole = isinstance(value, numbers.Real) and not isinstance(value, bool) and float(value).is_integer()
    if not whole or value < minimum:
        raise ValueError(f"{name} must be a whole number >= {minimum}, got {value!r}")
    return int(value)
