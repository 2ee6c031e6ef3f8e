"""The reward-prediction loss on the critic's encoder (``DrQPolicy(reward_prediction_coef=...)``, issue 44):
its gradient reaches the online encoder and the reward model, not the target; it is the squared error to the
reward received; it trains with the critic, is logged, keeps the encoder learning when the critic's gradient
is stopped, and saves and loads with the same action."""

from __future__ import annotations

import pytest
import torch as th
from envs import TINY, filled_drq, make_env, saved_and_loaded

from sb3_pointcloud.drq import DrQ

KWARGS = dict(net_arch=[16], reward_prediction_coef=1.0, predictor_hidden=32)


def filled(kind: str = "box", **policy_kwargs) -> DrQ:
    return filled_drq(kind, {**KWARGS, **policy_kwargs})


@pytest.mark.parametrize("kind", ["box", "dict"])
def test_the_reward_loss_trains_the_online_encoder_and_the_reward_model_only(kind):
    model = filled(kind)
    data = model.replay_buffer.sample(8)
    features = model.policy.encode(model.augment_copies(data.observations, 1))
    model.policy.zero_grad(set_to_none=True)
    loss = model.reward_prediction_loss(features, data.actions, data.rewards)
    assert loss.shape == () and loss.item() >= 0
    loss.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.policy.reward_model.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.policy.encoder.parameters())
    assert all(p.grad is None for p in model.policy.target_encoder.parameters())
    optimized = {id(p) for group in model.critic.optimizer.param_groups for p in group["params"]}
    assert {id(p) for p in model.policy.reward_model.parameters()} <= optimized


def test_the_reward_model_has_a_q_heads_architecture():
    model = DrQ("PointCloudPolicy", make_env("box"), policy_kwargs={**KWARGS, "net_arch": [24, 12]}, **TINY)

    def linear(net):
        return [(m.in_features, m.out_features) for m in net.modules() if isinstance(m, th.nn.Linear)]

    assert linear(model.policy.reward_model) == linear(model.critic.q_networks[0])


def test_the_loss_is_the_squared_error_to_the_reward_received():
    model = filled()
    data = model.replay_buffer.sample(16)
    features = model.policy.encode(data.observations)
    predicted = model.policy.predict_reward(features, data.actions)
    assert predicted.shape == data.rewards.shape == (16, 1)
    loss = model.reward_prediction_loss(features, data.actions, data.rewards)
    th.testing.assert_close(loss, ((predicted - data.rewards) ** 2).mean())
    shifted = model.reward_prediction_loss(features, data.actions, predicted.detach() + 2.0)
    assert shifted.item() == pytest.approx(4.0, rel=1e-5)
    # the rewards reach the loss: only the reward loss is returned, without a target-encoder pass
    losses = model.auxiliary_losses(features, data.actions, data.next_observations, data.rewards)
    assert list(losses) == ["reward_prediction_loss"] and losses["reward_prediction_loss"][0] == 1.0


def test_with_the_critic_gradient_stopped_the_reward_loss_alone_moves_the_encoder(tmp_path):
    model = filled(encoder_critic_grad_scale=0.0, self_predictive_coef=0.5)
    encoder_before = [p.clone() for p in model.policy.encoder.parameters()]
    reward_before = [p.clone() for p in model.policy.reward_model.parameters()]
    model.learn(16, reset_num_timesteps=False)
    logged = model.logger.name_to_value
    assert "train/reward_prediction_loss" in logged and "train/self_prediction_loss" in logged
    for before, after in ((encoder_before, model.policy.encoder), (reward_before, model.policy.reward_model)):
        assert any(not th.equal(a, b) for a, b in zip(before, after.parameters(), strict=True))
    loaded = saved_and_loaded(model, tmp_path, "reward_model")
    assert loaded.policy.reward_prediction_coef == 1.0


def test_the_reward_loss_alone_is_enough_for_a_stopped_critic_gradient():
    """0 critic gradient with only the reward loss is allowed (the encoder learns from it)."""
    model = filled(encoder_critic_grad_scale=0.0)
    assert model.policy.latent_predictor is None and model.policy.reward_model is not None


def test_off_by_default_and_bad_settings_are_refused():
    model = DrQ("PointCloudPolicy", make_env("box"), policy_kwargs=dict(net_arch=[16]), **TINY)
    assert model.policy.reward_model is None
    with pytest.raises(ValueError, match="reward_prediction_coef must be >= 0"):
        DrQ("PointCloudPolicy", make_env("box"), policy_kwargs=dict(reward_prediction_coef=-1.0), **TINY)
    with pytest.raises(ValueError, match="reward_prediction_coef relates one step to one action"):
        DrQ("PointCloudPolicy", make_env("box"), n_steps=3, policy_kwargs=KWARGS, **TINY)
