"""``DrQPolicy(auxiliary_encoder=True)`` (issue 44): a second encoder beside the critic's, trained by the
auxiliary losses alone. The critic loss's gradient reaches the critic's stream only, the auxiliary losses'
the auxiliary stream only; the Q heads read both; it learns, is diagnosed, saves and loads with the same
action; bad settings are refused."""

from __future__ import annotations

import pytest
import torch as th
from envs import TINY, RandomCloudEnv, filled_drq, make_env, saved_and_loaded

from sb3_pointcloud.common.diagnostics import EncoderDiagnosticsCallback
from sb3_pointcloud.drq import DrQ
from sb3_pointcloud.drq.policies import AuxiliaryStreamExtractor

KWARGS = dict(net_arch=[16], auxiliary_encoder=True, self_predictive_coef=1.0, predictor_hidden=16)


def filled(kind: str = "box", **policy_kwargs) -> DrQ:
    return filled_drq(kind, {**KWARGS, **policy_kwargs}, updates=4)


def grads(module: th.nn.Module) -> float:
    return float(sum(p.grad.abs().sum() for p in module.parameters() if p.grad is not None))


@pytest.mark.parametrize("kind", ["box", "dict"])
def test_two_encoders_side_by_side_and_the_auxiliary_models_on_the_second(kind):
    model = filled(kind, reward_prediction_coef=1.0)
    encoder = model.policy.encoder
    assert isinstance(encoder, AuxiliaryStreamExtractor)
    assert encoder.features_dim == encoder.critic_dim + encoder.auxiliary_stream.features_dim
    assert type(encoder.critic_stream) is type(encoder.auxiliary_stream)
    assert isinstance(model.policy.target_encoder, AuxiliaryStreamExtractor)  # its EMA copy
    aux_dim = encoder.auxiliary_stream.features_dim
    assert model.policy.latent_predictor[-1].out_features == aux_dim
    assert model.policy.latent_predictor[0].in_features == aux_dim + model.action_space.shape[0]
    assert model.critic.q_networks[0][0].in_features == encoder.features_dim + model.action_space.shape[0]
    data = model.replay_buffer.sample(4)
    assert model.next_target_features(data.next_observations).shape == (4, aux_dim)


def test_the_critic_loss_trains_the_critic_stream_and_the_auxiliary_loss_the_other():
    model = filled()
    encoder = model.policy.encoder
    data = model.replay_buffer.sample(8)
    copies = model.augment_copies(data.observations, model.n_estimate_copies)
    model.policy.zero_grad(set_to_none=True)
    critic_loss, _ = model.critic_loss(copies, data.actions, th.ones(8, 1))
    critic_loss.backward()
    assert grads(encoder.critic_stream) > 0 and grads(encoder.auxiliary_stream) == 0
    assert grads(model.critic.q_networks[0]) > 0
    model.policy.zero_grad(set_to_none=True)
    features = model.policy.encode(model.augment_copies(data.observations, 1))
    losses = model.auxiliary_losses(features, data.actions, data.next_observations, data.rewards)
    sum(coef * loss for coef, loss in losses.values()).backward()
    assert grads(encoder.auxiliary_stream) > 0 and grads(encoder.critic_stream) == 0


def test_it_learns_is_diagnosed_and_saves_and_loads(tmp_path):
    model = DrQ("PointCloudPolicy", RandomCloudEnv(n_points=16, frame_stack=2), policy_kwargs=KWARGS, **TINY)
    callback = EncoderDiagnosticsCallback(every=8, batch_size=8)
    model.learn(TINY["learning_starts"] + 16, callback=callback)
    assert callback.measurements and "maxpool_share_ground" in callback.measurements[-1]
    model = filled()
    before = [p.clone() for p in model.policy.encoder.parameters()]
    model.learn(16, reset_num_timesteps=False)
    assert "train/self_prediction_loss" in model.logger.name_to_value
    changed = [not th.equal(a, b) for a, b in zip(before, model.policy.encoder.parameters(), strict=True)]
    assert any(changed)
    loaded = saved_and_loaded(model, tmp_path, "encoder")
    assert loaded.policy.auxiliary_encoder and isinstance(loaded.policy.encoder, AuxiliaryStreamExtractor)


def test_off_by_default_and_bad_settings_are_refused():
    model = DrQ("PointCloudPolicy", make_env("box"), policy_kwargs=dict(net_arch=[16]), **TINY)
    assert not isinstance(model.policy.encoder, AuxiliaryStreamExtractor)
    with pytest.raises(ValueError, match="auxiliary_encoder=True needs an auxiliary loss"):
        DrQ("PointCloudPolicy", make_env("box"), policy_kwargs=dict(auxiliary_encoder=True), **TINY)
    for extra in (dict(actor_encoder_head=True), dict(encoder_weights="encoder.pt")):
        with pytest.raises(ValueError, match="does not combine with"):
            DrQ("PointCloudPolicy", make_env("box"), policy_kwargs={**KWARGS, **extra}, **TINY)
