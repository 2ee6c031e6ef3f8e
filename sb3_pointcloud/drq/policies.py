"""DrQ policies: SAC actor-critic with DrQ's gradient routing.

DrQ (https://arxiv.org/abs/2004.13649), as used by "On the Efficacy of 3D Point Cloud Reinforcement
Learning" (https://arxiv.org/abs/2306.06799), routes gradients differently from SB3:

- one encoder (features extractor) is shared by the actor and the critic, and the **critic loss** trains it;
- the actor sees **detached** features, so the actor loss never reaches the encoder;
- the target critic has its own encoder copy, soft-updated with its own (larger) tau.

In SB3, by contrast, a shared extractor is trained by the actor loss only.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, cast

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_action_dim, preprocess_obs
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_pointcloud.common.checks import check_finite_observation
from sb3_pointcloud.common.extractors import PointCloudDictExtractor
from sb3_pointcloud.common.policies import LOG_STD_BOUNDS, PointCloudActor, PointCloudPolicy
from sb3_pointcloud.common.precision import AUTO_PRECISION
from sb3_pointcloud.common.temporal import LateFusionPointNetExtractor
from sb3_pointcloud.common.torch_layers import DrQCNNExtractor

#: DrQ's actor and critic MLPs: 2 hidden layers of 1024 units.
DRQ_NET_ARCH = [1024, 1024]


#: ``DrQPolicy(weight_init=...)``: PyTorch's default init of every layer, or DrQ's orthogonal one
WEIGHT_INITS = (None, "orthogonal")
#: The key of an optimizer parameter group's learning-rate factor (the encoder's ``encoder_lr_scale``)
LR_SCALE = "lr_scale"


def orthogonal_init(module: nn.Module) -> None:
    """DrQ's init (``nn.Module.apply`` it): orthogonal weights and zero biases for every linear layer, the
    same with the ReLU gain for 2D convolutions; other layers (LayerNorm) keep theirs."""
    if isinstance(module, nn.Linear | nn.Conv2d):
        gain = nn.init.calculate_gain("relu") if isinstance(module, nn.Conv2d) else 1.0
        nn.init.orthogonal_(module.weight, gain)
        if module.bias is not None:
            nn.init.zeros_(module.bias)


def scale_gradient(tensor: th.Tensor, scale: float) -> th.Tensor:
    """``tensor`` in the forward pass, ``scale`` x its gradient in the backward pass."""
    if scale == 1.0:
        return tensor
    return scale * tensor + (1.0 - scale) * tensor.detach()


def load_encoder_weights(encoder: nn.Module, file: str) -> None:
    """Load a ``state_dict`` file into ``encoder`` (all its keys, shapes checked), with errors that name the
    file."""
    if not Path(file).is_file():
        raise FileNotFoundError(f"encoder_weights: no file {file!r} (a th.save'd state_dict of the encoder)")
    state = th.load(file, map_location="cpu", weights_only=True)
    if not isinstance(state, dict):
        raise TypeError(f"encoder_weights: {file!r} holds a {type(state).__name__}, not a state_dict")
    try:
        encoder.load_state_dict(state)
    except RuntimeError as error:
        raise ValueError(
            f"encoder_weights: {file!r} does not fit the encoder {type(encoder).__name__} (another "
            f"extractor, its sizes or the frame count differ): {error}"
        ) from error


def output_head(encoder: nn.Module) -> nn.Module:
    """The last layer block of ``encoder`` (its Linear + LayerNorm), whose output is the first columns of
    the encoder's features: ``head`` (PointNet, sparse conv, point patches, the DrQ CNN), late fusion's
    ``fusion``, the Dict extractor's visual head (its proprioceptive columns follow)."""
    if isinstance(encoder, PointCloudDictExtractor):
        return output_head(encoder.visual)
    if isinstance(encoder, LateFusionPointNetExtractor):
        return encoder.fusion
    head = getattr(encoder, "head", None)
    if not isinstance(head, nn.Module):
        raise ValueError(
            f"actor_encoder_head needs an encoder that ends in one output head (PointNet, sparse conv, point "
            f"patches, late fusion, the DrQ CNN, or a Dict extractor of these), got {type(encoder).__name__}"
        )
    return head


class ActorEncoderHead(BaseFeaturesExtractor):
    """The actor's view of the shared encoder with an output head of its own, as DrQ's actor has
    (``DrQPolicy(actor_encoder_head=True)``): the shared encoder's trunk, the input of its
    :func:`output_head`, without gradient, then the actor's own copy of that head (fresh weights), trained
    by the actor loss. The critic's features and the actor's come from one pass of the encoder.

    Paper (DrQ): https://arxiv.org/abs/2004.13649

    :param encoder: the shared encoder (the critic's; trained by the critic loss only).
    """

    def __init__(self, encoder: BaseFeaturesExtractor):
        super().__init__(encoder._observation_space, encoder.features_dim)
        self.encoder = encoder
        self.head = copy.deepcopy(output_head(encoder))
        for module in self.head.modules():  # the same architecture, its own init
            if module is not self.head and hasattr(module, "reset_parameters"):
                module.reset_parameters()  # type: ignore[operator]

    def features(self, observations: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """``(critic's features, no gradient; actor's features)`` of preprocessed ``observations``."""
        trunks: list[th.Tensor] = []
        shared_head = output_head(self.encoder)  # derived, not a submodule: the encoder holds it
        hook = shared_head.register_forward_hook(lambda _m, inputs, _out: trunks.append(inputs[0]))
        try:
            with th.no_grad():
                critic_features = self.encoder(observations)
        finally:
            hook.remove()
        if len(trunks) != 1:
            raise RuntimeError(f"the encoder's output head ran {len(trunks)} times in one pass, not once")
        own = self.head(trunks[0].float())
        # the Dict extractor's proprioceptive columns follow the visual head's
        return critic_features, th.cat([own, critic_features[:, own.shape[1] :]], dim=1)

    def forward(self, observations: PyTorchObs) -> th.Tensor:
        return self.features(observations)[1]


class AuxiliaryStreamExtractor(BaseFeaturesExtractor):
    """Two encoders of one class side by side (``DrQPolicy(auxiliary_encoder=True)``): the critic's stream,
    trained by the critic loss as DrQ's encoder is, and an auxiliary stream, trained by the auxiliary losses
    alone (the critic's gradient stops at it). The features are ``[critic stream, auxiliary stream]``: the Q
    heads and the actor read both.

    Paper: https://arxiv.org/abs/2306.06799 (and, for representation learning decoupled from RL,
    https://arxiv.org/abs/2009.08319)

    :param critic_stream: the critic's encoder.
    :param auxiliary_stream: the encoder of the auxiliary losses (same observation space).
    """

    def __init__(self, critic_stream: BaseFeaturesExtractor, auxiliary_stream: BaseFeaturesExtractor):
        super().__init__(
            critic_stream._observation_space, critic_stream.features_dim + auxiliary_stream.features_dim
        )
        self.critic_stream = critic_stream
        self.auxiliary_stream = auxiliary_stream

    @property
    def critic_dim(self) -> int:
        """The number of leading feature columns that the critic's stream gives."""
        return self.critic_stream.features_dim

    def forward(self, observations: PyTorchObs) -> th.Tensor:
        return th.cat([self.critic_stream(observations), self.auxiliary_stream(observations)], dim=1)


class DrQPolicy(PointCloudPolicy):
    """Actor-critic policy with DrQ's gradient routing (see the module docstring).

    The encoder is ``critic.features_extractor`` (also ``actor.features_extractor``, the same object); the
    critic optimizer holds it, the actor optimizer does not. Default extractor: PointNet for point clouds,
    the DrQ CNN for images, :class:`~sb3_pointcloud.common.extractors.PointCloudDictExtractor` for Dicts.

    Paper: https://arxiv.org/abs/2306.06799

    :param net_arch: actor and critic MLPs (default DrQ's ``[1024, 1024]``).
    :param weight_init: ``None`` (PyTorch's default init, the package's default) or ``"orthogonal"``: DrQ's
        init of the encoder (point MLPs, the CNN), the actor and the critic (:func:`orthogonal_init`), as
        DrQ's code does (issue 44 screens it; not a default without evidence on more than one task).
    :param encoder_lr_scale: the encoder's learning rate as a multiple of the Q heads' (default 1: one rate,
        as the paper and DrQ; 0 freezes the encoder at its init, a bound of issue 44). A constant scale on the
        gradient would do nothing under Adam, which normalises it away; the rate is what moves the encoder.
    :param encoder_critic_grad_scale: the factor on the critic loss's gradient where it enters the encoder
        (default 1: DrQ). Under Adam only its ratio to the auxiliary losses' gradient matters: 0 trains the
        encoder by ``self_predictive_coef`` / ``inverse_dynamics_coef`` alone, the Q heads on its features
        (representation learning decoupled from RL, as in https://arxiv.org/abs/2009.08319; issue 44: the
        latent prediction alone teaches the velocities that the critic's gradient erodes). 0 without an
        auxiliary loss is refused: the encoder would not learn (``encoder_lr_scale=0`` freezes it).
    :param encoder_weights: a file holding the encoder's ``state_dict`` (``th.save(extractor.state_dict(),
        file)``, e.g. ``benchmarks/dmc_state_probe.py --save-encoder``), loaded into the encoder before the
        target critic copies it (after ``weight_init``). With ``encoder_lr_scale=0`` the encoder stays as
        pre-trained: issue 44's second bound. The file is read once, when the policy is built; a saved agent
        holds the weights itself and loads without it.
    :param self_predictive_coef: weight of a one-step self-predictive loss on the critic's encoder (SPR,
        https://arxiv.org/abs/2007.05929, and TACO, https://arxiv.org/abs/2306.13229, in its simplest
        form; issue 44), added to the critic loss: a predictor MLP ``g`` maps the online features of
        ``aug(s_t)`` and ``a_t`` to the target encoder's features of ``aug(s_(t+1))``, by cosine distance
        ``2 - 2 cos(g(f(s_t), a_t), sg f'(s_(t+1)))``. It asks the encoder to keep what predicts the next
        observation, the state among it. 0 (default): off, no predictor.
    :param predictor_hidden: the hidden width (one ReLU layer) of the predictor and of the inverse model.
    :param inverse_dynamics_coef: weight of an inverse-dynamics loss on the critic's encoder (as in ICM,
        https://arxiv.org/abs/1705.05363; issue 44), added to the critic loss: an inverse model ``h`` maps the
        online features of ``aug(s_t)`` and the target encoder's features of ``aug(s_(t+1))`` (no gradient)
        to ``a_t``, by mean squared error. The action changes the velocities between the two stacks, so the
        encoder is asked to keep the velocities that the trained critics lose (issue 44's probe), from the
        clouds alone. 0 (default): off, no inverse model.
    :param reward_prediction_coef: weight of a reward-prediction loss on the critic's encoder (as in
        UNREAL, https://arxiv.org/abs/1611.05397, and the reward heads of TACO / DBC; issue 44), added to the
        critic loss: a reward model ``r(f(aug s_t), a_t)``, an MLP of a Q head's architecture (the critic's
        ``net_arch``), fitted to ``r_t`` by mean squared error. A stationary, supervised form of the critic's
        own signal: with ``encoder_critic_grad_scale=0`` it is what keeps a one-step task (Reacher3D, where
        ``Q = r``), which has no dynamics for the latent prediction to learn, in the encoder (there a reward
        model of one 256-unit layer does not: 8.7 m against 2.8 m with 1024 units). 0 (default): off.
    :param actor_encoder_head: give the actor an output head of its own (:class:`ActorEncoderHead`), as
        DrQ's actor has: its own Linear + LayerNorm on the shared encoder's detached trunk, trained by the
        actor loss, so that the actor no longer reads the critic's features (issue 44; default ``False``:
        the paper's shared features).
    :param auxiliary_encoder: give the auxiliary losses an encoder of their own
        (:class:`AuxiliaryStreamExtractor`): a second encoder of the same class, trained by them alone, beside
        the critic's, which the critic loss trains as DrQ's; the Q heads and the actor read both (issue 44:
        the latent prediction alone keeps ball_in_cup's velocities, the critic's gradient what a one-step
        task needs). Needs an auxiliary loss; ``encoder_critic_grad_scale`` then scales the critic's stream.
        Default ``False``: one encoder.
    :param kwargs: the other parameters are those of :class:`~sb3_pointcloud.common.policies.PointCloudPolicy`
        (there is no ``share_features_extractor``: the encoder is always shared, DrQ-style).
    """

    actor: PointCloudActor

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
        log_std_bounds: tuple[float, float] = LOG_STD_BOUNDS,
        mixed_precision: str | None = AUTO_PRECISION,
        weight_init: str | None = None,
        encoder_lr_scale: float = 1.0,
        encoder_critic_grad_scale: float = 1.0,
        encoder_weights: str | None = None,
        self_predictive_coef: float = 0.0,
        predictor_hidden: int = 256,
        actor_encoder_head: bool = False,
        inverse_dynamics_coef: float = 0.0,
        reward_prediction_coef: float = 0.0,
        auxiliary_encoder: bool = False,
    ):
        coefs = {
            "self_predictive_coef": self_predictive_coef,
            "inverse_dynamics_coef": inverse_dynamics_coef,
            "reward_prediction_coef": reward_prediction_coef,
        }
        for name, coef in coefs.items():
            if not coef >= 0:
                raise ValueError(f"{name} must be >= 0, got {coef}")
        self.self_predictive_coef = float(self_predictive_coef)
        self.inverse_dynamics_coef = float(inverse_dynamics_coef)
        self.reward_prediction_coef = float(reward_prediction_coef)
        if not 0 <= encoder_critic_grad_scale <= 1:
            raise ValueError(f"encoder_critic_grad_scale must be in [0, 1], got {encoder_critic_grad_scale}")
        has_auxiliary_loss = any(coef > 0 for coef in coefs.values())
        if encoder_critic_grad_scale == 0 and not has_auxiliary_loss:
            raise ValueError(
                "encoder_critic_grad_scale=0 leaves the encoder no gradient without an auxiliary loss: set "
                f"one of {', '.join(coefs)} > 0, or freeze it with encoder_lr_scale=0"
            )
        self.encoder_critic_grad_scale = float(encoder_critic_grad_scale)
        self.auxiliary_encoder = bool(auxiliary_encoder)
        if self.auxiliary_encoder:
            if not has_auxiliary_loss:
                raise ValueError(
                    "auxiliary_encoder=True needs an auxiliary loss to train it: set one of "
                    f"{', '.join(coefs)} > 0"
                )
            for name, value in (
                ("actor_encoder_head", actor_encoder_head),
                ("encoder_weights", encoder_weights),
            ):
                if value:
                    raise ValueError(
                        f"auxiliary_encoder=True does not combine with {name} (one encoder each)"
                    )
        self.predictor_hidden = int(predictor_hidden)
        if weight_init not in WEIGHT_INITS:
            raise ValueError(f"weight_init must be one of {WEIGHT_INITS}, got {weight_init!r}")
        if not encoder_lr_scale >= 0:
            raise ValueError(f"encoder_lr_scale must be >= 0, got {encoder_lr_scale}")
        self.weight_init = weight_init
        self.actor_encoder_head = bool(actor_encoder_head)
        self.encoder_lr_scale = float(encoder_lr_scale)
        self.encoder_weights = encoder_weights
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=list(DRQ_NET_ARCH) if net_arch is None else net_arch,
            activation_fn=activation_fn,
            use_sde=use_sde,
            log_std_init=log_std_init,
            use_expln=use_expln,
            clip_mean=clip_mean,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            n_critics=n_critics,
            # SB3 semantics "not shared" makes ContinuousCritic backpropagate into its extractor,
            # which is what DrQ wants; the actor then borrows that extractor, detached.
            share_features_extractor=False,
            log_std_bounds=log_std_bounds,
            mixed_precision=mixed_precision,
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.pop("share_features_extractor")  # always shared, DrQ-style
        data.update(
            weight_init=self.weight_init,
            encoder_lr_scale=self.encoder_lr_scale,
            encoder_critic_grad_scale=self.encoder_critic_grad_scale,
            self_predictive_coef=self.self_predictive_coef,
            predictor_hidden=self.predictor_hidden,
            actor_encoder_head=self.actor_encoder_head,
            inverse_dynamics_coef=self.inverse_dynamics_coef,
            reward_prediction_coef=self.reward_prediction_coef,
            auxiliary_encoder=self.auxiliary_encoder,
        )
        return data

    def make_features_extractor(self) -> BaseFeaturesExtractor:
        """The critic's encoder: SB3's, or with ``auxiliary_encoder`` two of them side by side."""
        if not self.auxiliary_encoder:
            return super().make_features_extractor()
        return AuxiliaryStreamExtractor(super().make_features_extractor(), super().make_features_extractor())

    def _build(self, lr_schedule: Schedule) -> None:
        self.critic = self.make_critic(features_extractor=None)
        shared = self.critic.features_extractor
        self.actor = self.make_actor(
            features_extractor=ActorEncoderHead(shared) if self.actor_encoder_head else shared
        )
        if self.weight_init == "orthogonal":  # before the target copies the critic
            self.critic.apply(orthogonal_init)
            self.actor.apply(orthogonal_init)
        if self.encoder_weights is not None:
            load_encoder_weights(self.critic.features_extractor, self.encoder_weights)
        # The auxiliary models are trained with the Q heads, by the critic optimizer, on the auxiliary
        # features
        features_dim, action_dim = (
            self.auxiliary_features(th.zeros(1, self.critic.features_extractor.features_dim)).shape[1],
            get_action_dim(self.action_space),
        )
        self.latent_predictor: nn.Module | None = None
        if self.self_predictive_coef > 0:  # (f(s_t), a_t) -> f'(s_(t+1))
            self.latent_predictor = self.auxiliary_mlp(features_dim + action_dim, features_dim)
        self.inverse_model: nn.Module | None = None
        if self.inverse_dynamics_coef > 0:  # (f(s_t), f'(s_(t+1))) -> a_t
            self.inverse_model = self.auxiliary_mlp(2 * features_dim, action_dim)
        self.reward_model: nn.Module | None = None
        if self.reward_prediction_coef > 0:  # (f(s_t), a_t) -> r_t
            q_arch = cast(list[int], self.critic_kwargs["net_arch"])
            q_head = create_mlp(features_dim + action_dim, 1, q_arch, self.activation_fn)
            self.reward_model = nn.Sequential(*q_head).to(self.device)
        self.actor.optimizer = self.optimizer_class(
            self.actor_head_parameters(),
            lr=lr_schedule(1),  # type: ignore[call-arg]
            **self.optimizer_kwargs,
        )
        # The critic loss trains the Q heads *and* the encoder; with encoder_lr_scale != 1 the encoder is a
        # parameter group of its own, whose LR_SCALE DrQ.train keeps through the learning-rate schedule (one
        # group otherwise, so that models saved before the option load as they were)
        predictor = [
            p
            for model in (self.latent_predictor, self.inverse_model, self.reward_model)
            if model is not None
            for p in model.parameters()
        ]
        critic_parameters: Any = [*self.critic.parameters(), *predictor]
        if self.encoder_lr_scale != 1.0:
            encoder = list(self.critic.features_extractor.parameters())
            critic_parameters = [
                {"params": self.q_head_parameters(self.critic) + predictor, LR_SCALE: 1.0},
                {"params": encoder, LR_SCALE: self.encoder_lr_scale},
            ]
        self.critic.optimizer = self.optimizer_class(
            critic_parameters,
            lr=lr_schedule(1),  # type: ignore[call-arg]
            **self.optimizer_kwargs,
        )
        for group in self.critic.optimizer.param_groups:
            group["lr"] *= group.get(LR_SCALE, 1.0)
        # The target critic has its own encoder copy
        self.critic_target = self.make_critic(features_extractor=None)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.set_training_mode(False)

    def auxiliary_mlp(self, in_dim: int, out_dim: int) -> nn.Module:
        """The predictor's and the inverse model's MLP: one ReLU layer of ``predictor_hidden`` units."""
        return nn.Sequential(
            nn.Linear(in_dim, self.predictor_hidden), nn.ReLU(), nn.Linear(self.predictor_hidden, out_dim)
        ).to(self.device)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> PointCloudActor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        # ActorEncoderHead detaches the shared trunk itself; its own head is trained by the actor loss
        detach = not isinstance(features_extractor, ActorEncoderHead)
        actor = PointCloudActor(**actor_kwargs, log_std_bounds=self.log_std_bounds, detach_features=detach)
        return actor.to(self.device)

    def actor_head_parameters(self) -> list[nn.Parameter]:
        """Actor parameters outside the (shared) encoder: what the actor loss trains (its own encoder head
        among them with ``actor_encoder_head``)."""
        shared = {id(p) for p in self.critic.features_extractor.parameters()}
        return [p for p in self.actor.parameters() if id(p) not in shared]

    @staticmethod
    def q_head_parameters(critic: nn.Module) -> list[nn.Parameter]:
        """Critic parameters outside its encoder (the Q heads)."""
        return [p for name, p in critic.named_parameters() if not name.startswith("features_extractor.")]

    @property
    def encoder(self) -> BaseFeaturesExtractor:
        return self.critic.features_extractor

    @property
    def target_encoder(self) -> BaseFeaturesExtractor:
        return self.critic_target.features_extractor

    def encode(self, obs: PyTorchObs, target: bool = False) -> th.Tensor:
        """Features of ``obs`` from the online (default) or target encoder (with SB3's preprocessing)."""
        critic = self.critic_target if target else self.critic
        return critic.extract_features(obs, critic.features_extractor)

    def encode_for_actor(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """``(critic's features, actor's features)`` of ``obs`` from one pass of the online encoder, which
        gets no gradient: the same tensor twice, or with ``actor_encoder_head`` the actor's own head's
        output (with gradient into that head)."""
        extractor = self.actor.features_extractor
        if not isinstance(extractor, ActorEncoderHead):
            with th.no_grad():
                features = self.encode(obs)
            return features, features
        check_finite_observation(obs, "the policy (DrQ's actor)")
        return extractor.features(preprocess_obs(obs, self.observation_space, self.normalize_images))

    def auxiliary_features(self, features: th.Tensor) -> th.Tensor:
        """The columns of the encoder's ``features`` that the auxiliary losses train and predict: all of them,
        or with ``auxiliary_encoder`` the auxiliary stream's."""
        encoder = self.critic.features_extractor
        if isinstance(encoder, AuxiliaryStreamExtractor):
            return features[:, encoder.critic_dim :]
        return features

    def q_input_features(self, features: th.Tensor) -> th.Tensor:
        """``features`` as the critic loss's Q heads take them: the critic's gradient into the encoder times
        ``encoder_critic_grad_scale``, and with ``auxiliary_encoder`` none into the auxiliary stream."""
        encoder = self.critic.features_extractor
        if not isinstance(encoder, AuxiliaryStreamExtractor):
            return scale_gradient(features, self.encoder_critic_grad_scale)
        critic_part, auxiliary_part = features.split(
            [encoder.critic_dim, features.shape[1] - encoder.critic_dim], 1
        )
        return th.cat(
            [scale_gradient(critic_part, self.encoder_critic_grad_scale), auxiliary_part.detach()], dim=1
        )

    def predict_next_features(self, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """The latent predictor's guess of the target encoder's features of the next observation."""
        assert self.latent_predictor is not None, "self_predictive_coef is 0: the policy has no predictor"
        return self.latent_predictor(th.cat([features, actions], dim=1))

    def predict_action(self, features: th.Tensor, next_features: th.Tensor) -> th.Tensor:
        """The inverse model's guess of the action taken between ``features`` and ``next_features``."""
        assert self.inverse_model is not None, "inverse_dynamics_coef is 0: the policy has no inverse model"
        return self.inverse_model(th.cat([features, next_features], dim=1))

    def predict_reward(self, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """The reward model's guess of ``r_t``, shape ``(B, 1)``."""
        assert self.reward_model is not None, "reward_prediction_coef is 0: the policy has no reward model"
        return self.reward_model(th.cat([features, actions], dim=1))

    def q_values(
        self, features: th.Tensor, actions: th.Tensor, target: bool = False
    ) -> tuple[th.Tensor, ...]:
        """Q estimates of every critic head from precomputed features."""
        critic = self.critic_target if target else self.critic
        q_input = th.cat([features, actions], dim=1)
        return tuple(q_net(q_input) for q_net in critic.q_networks)


class DrQMlpPolicy(DrQPolicy):
    """:class:`DrQPolicy` whose default extractor is SB3's ``FlattenExtractor`` (vector observations).

    Paper: https://arxiv.org/abs/2306.06799
    """

    @staticmethod
    def default_extractor_class(observation_space: spaces.Space) -> type[BaseFeaturesExtractor]:
        return FlattenExtractor


class DrQCnnPolicy(DrQPolicy):
    """:class:`DrQPolicy` whose default extractor is :class:`DrQCNNExtractor` (image observations).

    Paper: https://arxiv.org/abs/2306.06799
    """

    @staticmethod
    def default_extractor_class(observation_space: spaces.Space) -> type[BaseFeaturesExtractor]:
        return DrQCNNExtractor


class DrQMultiInputPolicy(DrQPolicy):
    """:class:`DrQPolicy` whose default extractor is :class:`PointCloudDictExtractor` (Dict observations).

    Paper: https://arxiv.org/abs/2306.06799
    """

    @staticmethod
    def default_extractor_class(observation_space: spaces.Space) -> type[BaseFeaturesExtractor]:
        return PointCloudDictExtractor
