"""DrQ: SAC with augmented, averaged Q targets and DrQ's gradient routing, for point clouds and images.

"On the Efficacy of 3D Point Cloud Reinforcement Learning" (https://arxiv.org/abs/2306.06799) trains its
point-cloud and image agents with DrQ (Kostrikov et al., https://arxiv.org/abs/2004.13649), using K = M = 2:

- target (DrQ eq. 3):
  ``y = 1/K sum_k [r + gamma (1 - d) (min_i Q'_i(f'(aug_k(s')), a'_k) - alpha log pi(a'_k))]``
  with ``a'_k ~ pi(. | f(aug_k(s')))``, ``f`` the online encoder and ``f'`` the target encoder;
- critic loss (DrQ eq. 4): ``1/M sum_m 1/2 sum_i (Q_i(f(aug_m(s)), a) - y)^2``, which trains ``f``;
- then, as DrQ's ``update_actor_and_alpha``: the features of the first augmented copy ``aug_1(s)`` are
  recomputed by the encoder the critic step just updated, detached, and feed SAC's actor loss and DrQ's
  temperature loss ``alpha (-log pi(a|s) - target_entropy)`` (alpha's Adam with betas (0.5, 0.999), from the
  paper's released configs; DrQ's ``drq.py`` uses Adam's defaults).
"""

from __future__ import annotations

import warnings
from collections import defaultdict
from collections.abc import Sequence
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, PyTorchObs, Schedule
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.sac import SAC
from torch import nn
from torch.nn import functional as F

from sb3_pointcloud.common.augmentations import Augmentation, make_augmentation
from sb3_pointcloud.common.buffers import PointCloudReplayBuffer
from sb3_pointcloud.common.checks import as_whole_number, check_finite_observation
from sb3_pointcloud.common.pointpatch import note_rigid_copies
from sb3_pointcloud.common.policies import PointCloudActor
from sb3_pointcloud.common.preprocessing import is_point_cloud_space
from sb3_pointcloud.drq.policies import LR_SCALE, DrQCnnPolicy, DrQMlpPolicy, DrQMultiInputPolicy, DrQPolicy
from sb3_pointcloud.pointcloud.layout import POINTS_KEY

SelfDrQ = TypeVar("SelfDrQ", bound="DrQ")


def repeat_obs(obs: PyTorchObs, n: int) -> PyTorchObs:
    """``n`` copies of a batch, concatenated along the batch axis (also for dict observations)."""
    if n == 1:
        return obs
    if isinstance(obs, dict):
        return {k: repeat_obs(v, n) for k, v in obs.items()}  # type: ignore[misc]
    return obs.repeat(n, *([1] * (obs.dim() - 1)))


def first_rows(obs: PyTorchObs, n: int) -> PyTorchObs:
    """The first ``n`` rows of a batch (also for dict observations): the first of stacked copies."""
    if isinstance(obs, dict):
        return {k: v[:n] for k, v in obs.items()}
    return obs[:n]


def get_points_space(space: spaces.Space) -> spaces.Space:
    """The ``"points"`` entry of a Dict space, else the space itself."""
    return space[POINTS_KEY] if isinstance(space, spaces.Dict) and POINTS_KEY in space.spaces else space


class DrQ(SAC):
    """Data-regularized Q (DrQ) on top of SB3's SAC, with the defaults of the paper (Appendix A, DMC).

    Paper: https://arxiv.org/abs/2306.06799, DrQ: https://arxiv.org/abs/2004.13649

    Only :meth:`train` differs from SAC (and the defaults). Augmentations run on the policy's device after
    sampling; the K target copies and the M estimate copies are batched into one encoder pass each.

    :param policy: ``"PointCloudPolicy"``, ``"CnnPolicy"``, ``"MultiInputPolicy"``, ``"MlpPolicy"`` or a
        :class:`~sb3_pointcloud.drq.policies.DrQPolicy` subclass.
    :param env: the environment to learn from.
    :param learning_rate: Adam learning rate of actor, critic (with encoder) and alpha.
    :param tau: soft update coefficient of the target Q heads.
    :param encoder_tau: soft update coefficient of the target encoder.
    :param ent_coef: entropy coefficient; ``"auto_0.1"`` learns it from 0.1, with DrQ's loss
        ``alpha * (-log pi - target_entropy)``.
    :param target_update_interval: soft-update the targets every this many gradient steps.
    :param actor_update_interval: update actor and alpha every this many gradient steps.
    :param augmentations: names for :func:`~sb3_pointcloud.common.augmentations.make_augmentation`, or a
        module; ``"default"``: the random 3D shift for point clouds (the paper shifts *or* rotates; pass
        ``"rotate"`` or ``"shift+rotate"`` for the others), DrQ's random shift for images, none for state
        vectors; ``None`` or empty: no augmentation, i.e. SAC's losses with DrQ's gradient routing
        (and K = M = 1).
    :param K: augmented copies of the next observation averaged in the target.
    :param M: augmented copies of the observation in the critic loss.
    :param alpha_betas: Adam betas of the temperature optimizer (``(0.5, 0.999)``, the paper's released
        configs; DrQ's code uses Adam's defaults ``(0.9, 0.999)``).
    :param actor_on_critic_features: feed the actor and temperature losses the (detached) features that
        the critic step computed, before its update, instead of re-encoding after it (``False``: DrQ's and
        the paper's code). Saves one encoder pass; see ``docs/results.md`` for its effect on SparseConv.
    :param replay_buffer_class: ``None``: :class:`~sb3_pointcloud.common.buffers.PointCloudReplayBuffer` for
        point-cloud observations (Box or Dict with ``"points"``), else SB3's default.
    :param kwargs: see :class:`stable_baselines3.SAC` for the other parameters.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "PointCloudPolicy": DrQPolicy,
        "MlpPolicy": DrQMlpPolicy,
        "CnnPolicy": DrQCnnPolicy,
        "MultiInputPolicy": DrQMultiInputPolicy,
    }
    policy: DrQPolicy
    actor: PointCloudActor
    augment: Augmentation

    def __init__(
        self,
        policy: str | type[DrQPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 100_000,
        learning_starts: int = 1000,
        batch_size: int = 256,
        tau: float = 0.01,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        ent_coef: str | float = "auto_0.1",
        target_update_interval: int = 2,
        target_entropy: str | float = "auto",
        encoder_tau: float = 0.05,
        actor_update_interval: int = 2,
        augmentations: str | Sequence[str] | dict[str, dict[str, Any]] | nn.Module | None = "default",
        K: int = 2,
        M: int = 2,
        alpha_betas: tuple[float, float] = (0.5, 0.999),
        actor_on_critic_features: bool = False,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        self.K, self.M = as_whole_number(K, "K"), as_whole_number(M, "M")
        self.encoder_tau = encoder_tau
        self.actor_update_interval = as_whole_number(actor_update_interval, "actor_update_interval")
        self.augmentations = augmentations
        self.alpha_betas = (float(alpha_betas[0]), float(alpha_betas[1]))
        self.actor_on_critic_features = actor_on_critic_features
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            ent_coef=ent_coef,
            target_update_interval=as_whole_number(target_update_interval, "target_update_interval"),
            target_entropy=target_entropy,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            use_sde_at_warmup=use_sde_at_warmup,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
        )

    def _setup_model(self) -> None:
        if self.replay_buffer_class is None and is_point_cloud_space(
            get_points_space(self.observation_space)
        ):
            # Point clouds: the memory-light buffer (each frame stored once, compact dtypes), which takes
            # the n-step return itself (SB3 sets it up only for its own buffers, and says so)
            self.replay_buffer_class = PointCloudReplayBuffer
            if self.n_steps > 1:
                self.replay_buffer_kwargs = {
                    **self.replay_buffer_kwargs,
                    "n_steps": self.n_steps,
                    "gamma": self.gamma,
                }
        for name in ("self_predictive_coef", "inverse_dynamics_coef", "reward_prediction_coef"):
            if self.n_steps > 1 and (self.policy_kwargs or {}).get(name, 0) > 0:
                raise ValueError(
                    f"{name} relates one step to one action: it needs n_steps=1 (got n_steps="
                    f"{self.n_steps}, whose next observation is n steps ahead and reward an n-step sum)"
                )
        if self.actor_on_critic_features and (self.policy_kwargs or {}).get("actor_encoder_head", False):
            raise ValueError(
                "actor_on_critic_features reuses the critic's features for the actor; with "
                "actor_encoder_head=True the actor reads its own head: use actor_on_critic_features=False"
            )
        with warnings.catch_warnings():
            if self.replay_buffer_class is PointCloudReplayBuffer and "n_steps" in self.replay_buffer_kwargs:
                warnings.filterwarnings("ignore", message=r"`n_steps=\d+` is ignored")
            super()._setup_model()
        if not isinstance(self.policy, DrQPolicy):
            raise TypeError(
                f"DrQ needs a DrQPolicy (DrQ's gradient routing), got {type(self.policy).__name__}"
            )
        # Pre-trained encoder weights are now the policy's own: a saved agent loads without their file
        self.policy_kwargs = {k: v for k, v in self.policy_kwargs.items() if k != "encoder_weights"}
        self.augment = make_augmentation(self.augmentations, self.observation_space).to(self.device)
        # The temperature optimizer of the paper's released configs (Adam, betas (0.5, 0.999)), not SB3's
        if self.ent_coef_optimizer is not None and self.log_ent_coef is not None:
            self.ent_coef_optimizer = th.optim.Adam(
                [self.log_ent_coef], lr=self.lr_schedule(1), betas=self.alpha_betas
            )

    @property
    def n_target_copies(self) -> int:
        """K, or 1 without augmentation (identical copies would only cost time)."""
        return self.K if len(self.augment) > 0 else 1

    @property
    def n_estimate_copies(self) -> int:
        """M, or 1 without augmentation."""
        return self.M if len(self.augment) > 0 else 1

    def augment_copies(self, obs: PyTorchObs, n: int) -> PyTorchObs:
        """``n`` independently augmented copies of a batch, concatenated along the batch axis; under a rigid
        augmentation, noted as copies of ``obs`` (point-patch encoders then group ``obs`` once, and under a
        translation encode its patches once)."""
        copies = self.augment(repeat_obs(obs, n))
        if self.augment.rigid:
            note_rigid_copies(copies, obs, n, translation=self.augment.translation)
        return copies

    def target_q_values(
        self,
        next_obs: PyTorchObs,
        rewards: th.Tensor,
        dones: th.Tensor,
        discounts: th.Tensor | float,
        ent_coef: th.Tensor,
    ) -> th.Tensor:
        """Soft TD targets of (already augmented) next observations, one per row (no averaging)."""
        with th.no_grad():
            # a' ~ pi(. | f(s')): the actor reads the online encoder, as in DrQ
            next_actions, next_log_prob = self.actor.action_log_prob_from_features(
                self.policy.encode_for_actor(next_obs)[1]
            )
            target_features = self.policy.encode(next_obs, target=True)
            next_q = th.cat(self.policy.q_values(target_features, next_actions, target=True), dim=1)
            next_q = next_q.min(dim=1, keepdim=True).values - ent_coef * next_log_prob.reshape(-1, 1)
            return rewards + (1 - dones) * discounts * next_q

    def compute_target(
        self,
        next_obs: PyTorchObs,
        rewards: th.Tensor,
        dones: th.Tensor,
        discounts: th.Tensor | float,
        ent_coef: th.Tensor,
    ) -> th.Tensor:
        """DrQ eq. 3's target, shape ``(B, 1)``: :meth:`averaged_target`, or ``r`` when every transition of
        the batch ends its episode (``d = 1``: a bandit such as Reacher3D), where eq. 3's bootstrap term is
        zero and the K next-state passes would be wasted."""
        if bool((dones == 1).all()):
            return rewards.detach().clone()
        return self.averaged_target(next_obs, rewards, dones, discounts, ent_coef)

    def averaged_target(
        self,
        next_obs: PyTorchObs,
        rewards: th.Tensor,
        dones: th.Tensor,
        discounts: th.Tensor | float,
        ent_coef: th.Tensor,
    ) -> th.Tensor:
        """DrQ eq. 3: the soft TD target averaged over K augmentations of ``next_obs``, shape ``(B, 1)``."""
        k, b = self.n_target_copies, rewards.shape[0]
        if isinstance(discounts, th.Tensor):
            discounts = discounts.repeat(k, 1)
        targets = self.target_q_values(
            self.augment_copies(next_obs, k), rewards.repeat(k, 1), dones.repeat(k, 1), discounts, ent_coef
        )
        return targets.reshape(k, b, 1).mean(dim=0)

    def critic_loss(
        self, obs_copies: PyTorchObs, actions: th.Tensor, target_q: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor]:
        """DrQ eq. 4: SAC's critic loss averaged over the M augmented copies ``obs_copies`` (``M * B`` rows,
        from :meth:`augment_copies`) of the observations; its gradient trains the encoder (times the policy's
        ``encoder_critic_grad_scale``). Also returns the features ``(M * B, features_dim)``, whose gradient
        the auxiliary losses take unscaled."""
        m = self.n_estimate_copies
        features = self.policy.encode(obs_copies)
        current_q = self.policy.q_values(self.policy.q_input_features(features), actions.repeat(m, 1))
        target_q = target_q.repeat(m, 1)
        loss = 0.5 * sum(F.mse_loss(q, target_q) for q in current_q)
        assert isinstance(loss, th.Tensor)
        return loss, features

    def next_target_features(self, next_obs: PyTorchObs) -> th.Tensor:
        """The target encoder's features of a fresh ``aug(s_(t+1))`` (its auxiliary stream's with
        ``auxiliary_encoder``), without gradient: what the auxiliary losses relate the online features of
        ``aug(s_t)`` to."""
        with th.no_grad():
            return self.policy.auxiliary_features(
                self.policy.encode(self.augment_copies(next_obs, 1), target=True)
            )

    def self_prediction_loss(
        self, features: th.Tensor, actions: th.Tensor, next_features: th.Tensor
    ) -> th.Tensor:
        """The one-step self-predictive loss (``DrQPolicy(self_predictive_coef=...)``): cosine distance
        ``2 - 2 cos`` between the predictor's output from the online ``features`` of ``aug(s_t)`` and
        ``a_t``, and the target encoder's ``next_features`` (:meth:`next_target_features`), batch mean."""
        predicted = self.policy.predict_next_features(features, actions)
        return (2 - 2 * F.cosine_similarity(predicted, next_features, dim=1)).mean()

    def inverse_dynamics_loss(
        self, features: th.Tensor, actions: th.Tensor, next_features: th.Tensor
    ) -> th.Tensor:
        """The inverse-dynamics loss (``DrQPolicy(inverse_dynamics_coef=...)``): mean squared error between
        the inverse model's action from the online ``features`` of ``aug(s_t)`` and the target encoder's
        ``next_features`` (:meth:`next_target_features`), and the action ``a_t`` taken (in the buffer's
        [-1, 1] scale)."""
        return F.mse_loss(self.policy.predict_action(features, next_features), actions)

    def reward_prediction_loss(
        self, features: th.Tensor, actions: th.Tensor, rewards: th.Tensor
    ) -> th.Tensor:
        """The reward-prediction loss (``DrQPolicy(reward_prediction_coef=...)``): mean squared error between
        the reward model's guess from the online ``features`` of ``aug(s_t)`` and ``a_t``, and ``r_t``."""
        return F.mse_loss(self.policy.predict_reward(features, actions), rewards)

    def auxiliary_losses(
        self, features: th.Tensor, actions: th.Tensor, next_obs: PyTorchObs, rewards: th.Tensor
    ) -> dict[str, tuple[float, th.Tensor]]:
        """The policy's auxiliary losses on the encoder (those with a coefficient > 0), by log name: their
        coefficient and unweighted loss, the two that relate ``s_t`` to ``s_(t+1)`` from one target-encoder
        pass on ``next_obs``. Empty without any. ``features`` are the encoder's (all columns): the losses
        take the auxiliary stream's with ``auxiliary_encoder``."""
        policy = self.policy
        features = policy.auxiliary_features(features)
        losses: dict[str, tuple[float, th.Tensor]] = {}
        if policy.reward_prediction_coef > 0:
            losses["reward_prediction_loss"] = (
                policy.reward_prediction_coef,
                self.reward_prediction_loss(features, actions, rewards),
            )
        next_state_losses = {
            "self_prediction_loss": (policy.self_predictive_coef, self.self_prediction_loss),
            "inverse_dynamics_loss": (policy.inverse_dynamics_coef, self.inverse_dynamics_loss),
        }
        active = {name: (coef, loss) for name, (coef, loss) in next_state_losses.items() if coef > 0}
        if active:
            next_features = self.next_target_features(next_obs)
            for name, (coef, loss) in active.items():
                losses[name] = (coef, loss(features, actions, next_features))
        return losses

    def actor_features(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """The critic's features (detached) and the actor's of ``obs`` for the actor and temperature losses,
        from the current encoder: one tensor twice, unless the actor has its own encoder head."""
        return self.policy.encode_for_actor(obs)

    def actor_loss(
        self, features: th.Tensor, ent_coef: th.Tensor, policy_features: th.Tensor | None = None
    ) -> tuple[th.Tensor, th.Tensor]:
        """SAC's actor loss: Q of the critic's detached ``features`` (the encoder is trained by the critic
        only), the policy on ``policy_features`` (default: the same features, detached)."""
        features = features.detach()
        policy_features = features if policy_features is None else policy_features
        actions_pi, log_prob = self.actor.action_log_prob_from_features(policy_features)
        log_prob = log_prob.reshape(-1, 1)
        q_pi = th.cat(self.policy.q_values(features, actions_pi), dim=1)
        return (ent_coef * log_prob - q_pi.min(dim=1, keepdim=True).values).mean(), log_prob

    def ent_coef_loss(self, log_prob: th.Tensor) -> th.Tensor:
        """DrQ's temperature loss ``alpha * (-log pi - target_entropy)`` (SB3 uses ``log alpha`` instead of
        ``alpha``: the same fixed point, a different step size)."""
        assert self.log_ent_coef is not None and isinstance(self.target_entropy, float)
        return (self.log_ent_coef.exp() * (-log_prob - self.target_entropy).detach()).mean()

    def _current_ent_coef(self) -> th.Tensor:
        if self.log_ent_coef is not None:
            return th.exp(self.log_ent_coef.detach())
        return self.ent_coef_tensor

    def _update_learning_rate(self, optimizers: list[th.optim.Optimizer] | th.optim.Optimizer) -> None:
        """SB3's schedule, then each parameter group's own factor (the encoder's ``encoder_lr_scale``)."""
        super()._update_learning_rate(optimizers)
        for optimizer in optimizers if isinstance(optimizers, list) else [optimizers]:
            for group in optimizer.param_groups:
                group["lr"] *= group.get(LR_SCALE, 1.0)

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)

        actor_losses, critic_losses, ent_coefs, ent_coef_losses = [], [], [], []
        auxiliary_logs: dict[str, list[float]] = defaultdict(list)
        for gradient_step in range(gradient_steps):
            step = self._n_updates + gradient_step
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            check_finite_observation(data.observations, "DrQ.train (a replay batch)")
            check_finite_observation(data.next_observations, "DrQ.train (a replay batch)")
            discounts = data.discounts if data.discounts is not None else self.gamma
            if self.use_sde:
                self.actor.reset_noise()
            ent_coef = self._current_ent_coef()
            ent_coefs.append(ent_coef.item())

            # Critic: target averaged over K augmentations (eq. 3), loss over M augmentations (eq. 4)
            target_q = self.compute_target(
                data.next_observations, data.rewards, data.dones, discounts, ent_coef
            )
            obs_copies = self.augment_copies(data.observations, self.n_estimate_copies)
            critic_loss, critic_features = self.critic_loss(obs_copies, data.actions, target_q)
            critic_losses.append(critic_loss.item())
            # the encoder also relates s_t to s_(t+1) (their next features, the action between) or to r_t
            for name, (coef, loss) in self.auxiliary_losses(
                critic_features[:batch_size], data.actions, data.next_observations, data.rewards
            ).items():
                auxiliary_logs[name].append(loss.item())
                critic_loss = critic_loss + coef * loss
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            # Actor and temperature (DrQ's update_actor_and_alpha): the first augmented copy, re-encoded
            # by the encoder just updated, detached (or the critic step's features of it)
            if step % self.actor_update_interval == 0:
                if self.actor_on_critic_features:
                    features = policy_features = critic_features[:batch_size].detach()
                else:
                    features, policy_features = self.actor_features(first_rows(obs_copies, batch_size))
                actor_loss, log_prob = self.actor_loss(features, ent_coef, policy_features)
                actor_losses.append(actor_loss.item())
                self.actor.optimizer.zero_grad()
                actor_loss.backward()
                self.actor.optimizer.step()
                if self.ent_coef_optimizer is not None:
                    ent_coef_loss = self.ent_coef_loss(log_prob)
                    ent_coef_losses.append(ent_coef_loss.item())
                    self.ent_coef_optimizer.zero_grad()
                    ent_coef_loss.backward()
                    self.ent_coef_optimizer.step()

            # Targets: Q heads with tau, encoder with encoder_tau
            if step % self.target_update_interval == 0:
                polyak_update(
                    self.policy.q_head_parameters(self.critic),
                    self.policy.q_head_parameters(self.critic_target),
                    self.tau,
                )
                polyak_update(
                    self.policy.encoder.parameters(),
                    self.policy.target_encoder.parameters(),
                    self.encoder_tau,
                )
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/ent_coef", np.mean(ent_coefs))
        self.logger.record("train/critic_loss", np.mean(critic_losses))
        if actor_losses:
            self.logger.record("train/actor_loss", np.mean(actor_losses))
        if ent_coef_losses:
            self.logger.record("train/ent_coef_loss", np.mean(ent_coef_losses))
        for name, values in auxiliary_logs.items():
            self.logger.record(f"train/{name}", np.mean(values))

    def learn(
        self: SelfDrQ,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "DrQ",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfDrQ:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "augment"]
