"""SAC policies for point-cloud observations.

:class:`PointCloudPolicy` is a stock SB3 :class:`~stable_baselines3.sac.policies.SACPolicy` whose default
features extractor suits the observation space (PointNet for clouds, the Dict extractor for
``{"points", "state"}``, the DrQ CNN for images) and whose actor bounds ``log_std`` to the paper's
``[-10, 2]``. ``import sb3_pointcloud`` registers it (:mod:`sb3_pointcloud.policy_aliases`), so
``SAC("PointCloudPolicy", env)`` works with stock SAC.

Paper: "On the Efficacy of 3D Point Cloud Reinforcement Learning", https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

import inspect
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.sac.policies import Actor, SACPolicy
from torch import nn

from sb3_pointcloud.common.checks import CheckedObservationsMixin, check_finite_observation
from sb3_pointcloud.common.extractors import default_extractor_class, get_extractor_class
from sb3_pointcloud.common.precision import AUTO_PRECISION, check_mixed_precision
from sb3_pointcloud.common.temporal import LateFusionPointNetExtractor
from sb3_pointcloud.common.torch_layers import DrQCNNExtractor, PointNetExtractor

#: Paper's actor log-std bounds (Appendix A), tighter than SB3's ``[-20, 2]``.
LOG_STD_BOUNDS = (-10.0, 2.0)


def fused_adam_kwargs(
    optimizer_class: type[th.optim.Optimizer], optimizer_kwargs: dict[str, Any] | None
) -> dict[str, Any]:
    """``optimizer_kwargs`` with ``fused=True`` for Adam / AdamW unless ``fused`` or ``foreach`` is given:
    one kernel per step over all the parameters instead of about ten small ops per tensor, the same update
    (to rounding). DrQ's actor, critic and temperature steps at the PlaNet-100k sizes, one CPU thread:
    2.9 -> 0.9 ms per update. Pass ``optimizer_kwargs=dict(fused=False)`` for torch's per-tensor loop."""
    kwargs = dict(optimizer_kwargs or {})
    if optimizer_class in (th.optim.Adam, th.optim.AdamW) and not {"fused", "foreach"} & kwargs.keys():
        kwargs["fused"] = True
    return kwargs


class PointCloudActor(Actor):
    """SB3's SAC actor with configurable ``log_std`` bounds, optional detached features (DrQ's actor), and
    helpers that act on precomputed features (so DrQ can reuse the critic's encoder output).

    Paper: https://arxiv.org/abs/2306.06799

    :param log_std_bounds: ``(min, max)`` clamp of the predicted ``log_std`` (not used with gSDE).
    :param detach_features: compute features without gradient: the encoder is not trained by the actor loss.
    :param kwargs: the arguments of :class:`stable_baselines3.sac.policies.Actor`.
    """

    def __init__(
        self,
        *args: Any,
        log_std_bounds: tuple[float, float] = LOG_STD_BOUNDS,
        detach_features: bool = False,
        **kwargs: Any,
    ):
        super().__init__(*args, **kwargs)
        if log_std_bounds[0] >= log_std_bounds[1]:
            raise ValueError(f"log_std_bounds must be (min, max) with min < max, got {log_std_bounds}")
        self.log_std_bounds = (float(log_std_bounds[0]), float(log_std_bounds[1]))
        self.detach_features = detach_features

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(log_std_bounds=self.log_std_bounds, detach_features=self.detach_features)
        return data

    def extract_features(self, obs: PyTorchObs, features_extractor: BaseFeaturesExtractor) -> th.Tensor:
        # predict() and stock SAC.train() (obs and next_obs) pass here once per batch
        check_finite_observation(obs, "the policy (predict or SAC.train)")
        with th.set_grad_enabled(th.is_grad_enabled() and not self.detach_features):
            return super().extract_features(obs, features_extractor)

    def dist_params_from_features(
        self, features: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor, dict[str, th.Tensor]]:
        """Mean, log-std (clamped to ``log_std_bounds``) and gSDE kwargs of the action distribution."""
        latent_pi = self.latent_pi(features)
        mean_actions = self.mu(latent_pi)
        if self.use_sde:
            return mean_actions, self.log_std, dict(latent_sde=latent_pi)
        log_std = th.clamp(self.log_std(latent_pi), *self.log_std_bounds)  # type: ignore[operator]
        return mean_actions, log_std, {}

    def get_action_dist_params(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor, dict[str, th.Tensor]]:
        return self.dist_params_from_features(self.extract_features(obs, self.features_extractor))

    def action_log_prob_from_features(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Sampled (squashed) actions and their log-probabilities, from precomputed features."""
        mean_actions, log_std, kwargs = self.dist_params_from_features(features)
        return self.action_dist.log_prob_from_params(mean_actions, log_std, **kwargs)


class PointCloudPolicy(CheckedObservationsMixin, SACPolicy):
    """SAC policy for point clouds: SB3's :class:`~stable_baselines3.sac.policies.SACPolicy` with a default
    features extractor chosen from the observation space and the paper's actor log-std bounds.

    Default extractors: :class:`~sb3_pointcloud.common.torch_layers.PointNetExtractor` for a point-cloud
    Box, :class:`~sb3_pointcloud.common.extractors.PointCloudDictExtractor` for a Dict (``"points"`` +
    ``"state"``), :class:`~sb3_pointcloud.common.torch_layers.DrQCNNExtractor` for images.
    Pick another with ``features_extractor_class`` (a class or ``"pointnet"``, ``"sparseconv"``, ``"cnn"``).

    Paper: https://arxiv.org/abs/2306.06799

    :param log_std_bounds: ``(min, max)`` of the actor's ``log_std`` (paper: ``(-10, 2)``).
    :param mixed_precision: ``"bf16"``: the features extractor runs under bf16 autocast (fp32 master
        weights, fp32 features, so the actor / critic heads, losses and targets stay fp32); ``None``: fp32;
        ``"auto"`` (default): on a CPU with bf16 matrix units (AMX / AVX512-BF16), bf16 for PointNet (with
        compiled passes), late fusion's per-frame PointNet and the DrQ CNN, where bf16 is measured to train
        as well and ~1.5-2x faster; fp32 for the other extractors, other CPUs and GPUs
        (:func:`~sb3_pointcloud.common.precision.resolve_auto_precision`).
    :param kwargs: the other parameters are those of :class:`~stable_baselines3.sac.policies.SACPolicy`.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        use_sde: bool = False,
        log_std_init: float = -3,
        use_expln: bool = False,
        clip_mean: float = 2.0,
        features_extractor_class: type[BaseFeaturesExtractor] | str | None = None,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        share_features_extractor: bool = False,
        log_std_bounds: tuple[float, float] = LOG_STD_BOUNDS,
        mixed_precision: str | None = AUTO_PRECISION,
    ):
        if features_extractor_class is None:
            features_extractor_class = self.default_extractor_class(observation_space)
        features_extractor_class = get_extractor_class(features_extractor_class)
        self.mixed_precision = check_mixed_precision(mixed_precision, allow_auto=True)
        if mixed_precision == AUTO_PRECISION:
            # where it is measured: PointNet, late fusion's per-frame PointNet and the DrQ CNN; the
            # extractor's own kwargs win
            if issubclass(
                features_extractor_class, (PointNetExtractor, LateFusionPointNetExtractor, DrQCNNExtractor)
            ):
                features_extractor_kwargs = {
                    "mixed_precision": AUTO_PRECISION,
                    **(features_extractor_kwargs or {}),
                }
        elif mixed_precision is not None:
            if "mixed_precision" not in inspect.signature(features_extractor_class).parameters:
                raise ValueError(
                    f"mixed_precision={mixed_precision!r} needs an extractor that supports it (PointNet, the "
                    f"DrQ CNN, the Dict extractor), got {features_extractor_class.__name__}"
                )
            features_extractor_kwargs = {
                **(features_extractor_kwargs or {}),
                "mixed_precision": mixed_precision,
            }
        # read by make_actor() during SACPolicy.__init__
        self.log_std_bounds = (float(log_std_bounds[0]), float(log_std_bounds[1]))
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            use_sde=use_sde,
            log_std_init=log_std_init,
            use_expln=use_expln,
            clip_mean=clip_mean,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=fused_adam_kwargs(optimizer_class, optimizer_kwargs),
            n_critics=n_critics,
            share_features_extractor=share_features_extractor,
        )

    @staticmethod
    def default_extractor_class(observation_space: spaces.Space) -> type[BaseFeaturesExtractor]:
        """The features extractor used when none is given."""
        return default_extractor_class(observation_space)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            log_std_bounds=self.log_std_bounds,
            share_features_extractor=self.share_features_extractor,
            mixed_precision=self.mixed_precision,
        )
        return data

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> PointCloudActor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return PointCloudActor(**actor_kwargs, log_std_bounds=self.log_std_bounds).to(self.device)
