"""What a critic's encoder keeps of its input, logged during training (issue 44's diagnostics).

:class:`EncoderDiagnosticsCallback` measures, every ``every`` gradient updates, on one replay batch of the
agent's own data (not augmented):

- ``diagnostics/feature_std``: the across-batch std of each encoder feature, averaged over the features, and
  ``diagnostics/feature_std_ratio``: that std over the features' RMS. A LayerNorm'd feature vector has an RMS
  near 1: a ratio of 0.03 means 97% of it is the same for every state.
- ``diagnostics/maxpool_share_<group>`` and ``diagnostics/point_share_<group>``: for a PointNet encoder, the
  share of the max-pool's winners (one per sample and channel) that lie in each point group, beside that
  group's share of the points. Groups come from the cloud's ``seg_<name>`` channels where it has them, else
  ``ground`` (points within ``ground_tolerance`` of their frame's lowest z, the paper's ground split) and
  ``agent`` (the rest). Channels won by static points carry no state, and the max-pool's gradient reaches only
  its winners.
- ``diagnostics/dq_dfeatures`` and ``diagnostics/dq_daction``: the mean norm of the first Q head's gradient
  with respect to its feature input and its action input, and ``diagnostics/dq_ratio`` (features over
  action): how much the critic's Q responds to the state against the action.

The scalars go to the SB3 logger (TensorBoard, CSV) and, with ``log_path``, one JSON line per measurement to
``<log_path>/diagnostics.jsonl``. Measuring draws from no RNG of the run (the replay batch's draw is undone),
so a run with the callback ends as it would without it. A measurement is a few forward and backward passes
of one batch: 0.65 of a DrQ update at the PlaNet-100k CPU sizes (3 x 341 points, batch 32, 1 thread), so
0.07% of training at the default of one every 1000 updates (``tests/test_diagnostics.py`` bounds it).

Paper: "On the Efficacy of 3D Point Cloud Reinforcement Learning", https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_pointcloud.common.torch_layers import PointNetExtractor
from sb3_pointcloud.pointcloud.layout import get_layout

DIAGNOSTICS_FILE = "diagnostics.jsonl"


def _point_encoder(extractor: th.nn.Module) -> PointNetExtractor | None:
    """The PointNet inside an extractor (itself, the visual part of the Dict extractor, or the critic's
    stream of DrQ's ``auxiliary_encoder``), else ``None``."""
    extractor = getattr(extractor, "critic_stream", extractor)
    for candidate in (extractor, getattr(extractor, "visual", None)):
        if isinstance(candidate, PointNetExtractor):
            return candidate
    return None


def point_groups(
    points: th.Tensor, channel_names: tuple[str, ...], ground_tolerance: float
) -> dict[str, th.Tensor]:
    """``{group: (B, N) bool mask}`` of a batch of clouds: their ``seg_<name>`` channels, or ``ground`` /
    ``agent`` by the ground split (z within ``ground_tolerance`` of the lowest z of each frame, the frames
    told apart by their ``frame<i>`` one-hot channels)."""
    segments = [(i, name[4:]) for i, name in enumerate(channel_names) if name.startswith("seg_")]
    if segments:
        return {name: points[..., i] > 0.5 for i, name in segments}
    z = points[..., 2]
    frames = [i for i, name in enumerate(channel_names) if name.startswith("frame")]
    ids = points[..., frames].argmax(-1) if frames else th.zeros_like(z, dtype=th.long)
    ground = th.zeros_like(z, dtype=th.bool)
    for f in ids.unique():
        in_frame = ids == f
        lowest = th.where(in_frame, z, th.full_like(z, float("inf"))).amin(dim=1, keepdim=True)
        ground |= in_frame & (z < lowest + ground_tolerance)
    return {"ground": ground, "agent": ~ground}


class EncoderDiagnosticsCallback(BaseCallback):
    """Log what the critic's encoder keeps of the state, every ``every`` gradient updates (see the module).

    Works with every off-policy algorithm of the package whose critic has a ``features_extractor`` and
    ``q_networks`` (DrQ, SB3's SAC / TD3 with ``PointCloudPolicy``).

    :param every: gradient updates between two measurements.
    :param batch_size: replay transitions per measurement.
    :param log_path: folder of ``diagnostics.jsonl`` (``None``: the SB3 logger only).
    :param ground_tolerance: the ground split's tolerance in metres (the paper's DMC value: 0.008).
    :param verbose: 1 prints each measurement.
    """

    def __init__(
        self,
        every: int = 1000,
        batch_size: int = 256,
        log_path: str | os.PathLike | None = None,
        ground_tolerance: float = 0.008,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        if every < 1 or batch_size < 1:
            raise ValueError(f"every and batch_size must be >= 1, got {every} and {batch_size}")
        self.every = every
        self.batch_size = batch_size
        self.log_path = None if log_path is None else Path(log_path)
        self.ground_tolerance = ground_tolerance
        self.next_at = every
        self.measurements: list[dict[str, float]] = []

    def _init_callback(self) -> None:
        critic = getattr(self.model, "critic", None)
        if critic is None or not hasattr(critic, "q_networks") or critic.features_extractor is None:
            raise ValueError(
                f"{type(self.model).__name__} has no critic with a features extractor and Q heads"
            )
        self.next_at = (getattr(self.model, "_n_updates", 0) // self.every + 1) * self.every

    def _on_step(self) -> bool:
        self._measure_if_due()
        return True

    def _on_training_end(self) -> None:
        self._measure_if_due()  # the updates after the last env step

    def _measure_if_due(self) -> None:
        updates = getattr(self.model, "_n_updates", 0)
        buffer = getattr(self.model, "replay_buffer", None)
        if updates >= self.next_at and buffer is not None and buffer.size() > 0:
            self.measure()
            self.next_at = (updates // self.every + 1) * self.every

    def measure(self) -> dict[str, float]:
        """One measurement on a fresh replay batch; logged and returned."""
        model: Any = self.model
        numpy_state = np.random.get_state()  # the replay buffer samples from NumPy's global RNG
        try:
            batch = model.replay_buffer.sample(self.batch_size)
        finally:
            np.random.set_state(numpy_state)  # so that measuring leaves the run as it would have been
        critic = model.critic
        extractor = critic.features_extractor
        values: dict[str, float] = {"n_updates": float(getattr(model, "_n_updates", 0))}
        was_training = critic.training
        critic.set_training_mode(False)
        try:
            with th.no_grad():
                features = critic.extract_features(batch.observations, extractor)
            spread = features.std(dim=0).mean()
            rms = features.pow(2).mean().sqrt()
            values["feature_std"] = float(spread)
            values["feature_std_ratio"] = float(spread / rms.clamp_min(1e-12))
            values.update(self._maxpool_shares(extractor, batch.observations))
            values.update(self._q_sensitivity(critic, features, batch.actions))
        finally:
            critic.set_training_mode(was_training)
        for key, value in values.items():
            if key != "n_updates":
                self.logger.record(f"diagnostics/{key}", value)
        self.measurements.append(values)
        if self.log_path is not None:
            self.log_path.mkdir(parents=True, exist_ok=True)
            with open(self.log_path / DIAGNOSTICS_FILE, "a") as f:
                f.write(json.dumps({"timesteps": self.num_timesteps, **values}) + "\n")
        if self.verbose:
            print(f"diagnostics at {int(values['n_updates'])} updates: {values}")
        return values

    def _maxpool_shares(self, extractor: th.nn.Module, observations: Any) -> dict[str, float]:
        encoder = _point_encoder(extractor)
        if encoder is None:
            return {}
        points = observations["points"] if isinstance(observations, dict) else observations
        layout = get_layout(encoder._observation_space)
        names = layout.channel_names if layout is not None else ("x", "y", "z")
        with th.no_grad():
            winners = encoder.argmax_points(points)  # (B, channels)
        out = {}
        for group, mask in point_groups(points, tuple(names), self.ground_tolerance).items():
            won = mask.gather(1, winners)
            out[f"maxpool_share_{group}"] = float(won.float().mean())
            out[f"point_share_{group}"] = float(mask.float().mean())
        return out

    @staticmethod
    def _q_sensitivity(critic: Any, features: th.Tensor, actions: th.Tensor) -> dict[str, float]:
        features = features.detach().requires_grad_(True)
        actions = actions.detach().requires_grad_(True)
        q = critic.q_networks[0](th.cat([features, actions], dim=1))
        grad_features, grad_actions = th.autograd.grad(q.sum(), [features, actions])
        dq_df = grad_features.norm(dim=1).mean()
        dq_da = grad_actions.norm(dim=1).mean()
        return {
            "dq_dfeatures": float(dq_df),
            "dq_daction": float(dq_da),
            "dq_ratio": float(dq_df / dq_da.clamp_min(1e-12)),
        }
