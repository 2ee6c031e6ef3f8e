"""The inverse-dynamics loss on the critic's encoder (``DrQPolicy(inverse_dynamics_coef=...)``, issue 44):
its gradient reaches the online encoder and the inverse model, not the target; it is the squared error to
the action taken; it trains with the critic, is logged, and saves and loads with the same action."""

from __future__ import annotations

import pytest
import torch as th
from envs import TINY, filled_drq, make_env, saved_and_loaded

from sb3_pointcloud.drq import DrQ

KWARGS = dict(net_arch=[16], inverse_dynamics_coef=1.0, predictor_hidden=32)


def filled(kind: str = "box", **policy_kwargs) -> DrQ:
    return filled_drq(kind, {**KWARGS, **policy_kwargs})


@pytest.mark.parametrize("kind", ["box", "dict"])
def test_the_inverse_loss_trains_the_online_encoder_and_the_inverse_model_only(kind):
    model = filled(kind)
    data = model.replay_buffer.sample(8)
    features = model.policy.encode(model.augment_copies(data.observations, 1))
    model.policy.zero_grad(set_to_none=True)
    loss = model.inverse_dynamics_loss(
        features, data.actions, model.next_target_features(data.next_observations)
    )
    assert loss.shape == () and loss.item() >= 0
    loss.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.policy.inverse_model.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.policy.encoder.parameters())
    assert all(p.grad is None for p in model.policy.target_encoder.parameters())
    optimized = {id(p) for group in model.critic.optimizer.param_groups for p in group["params"]}
    assert {id(p) for p in model.policy.inverse_model.parameters()} <= optimized


def test_the_loss_is_the_squared_error_to_the_action_taken():
    model = filled()
    data = model.replay_buffer.sample(16)
    features = model.policy.encode(data.observations)
    next_features = model.next_target_features(data.next_observations)
    predicted = model.policy.predict_action(features, next_features)
    loss = model.inverse_dynamics_loss(features, data.actions, next_features)
    th.testing.assert_close(loss, ((predicted - data.actions) ** 2).mean())
    # an action the model would have to guess costs more than the one it predicts
    wrong = model.inverse_dynamics_loss(features, predicted.detach() + 1.0, next_features)
    assert wrong.item() > loss.item() - 1e-6 and wrong.item() == pytest.approx(
        ((predicted - predicted.detach() - 1.0) ** 2).mean().item(), rel=1e-5
    )


def test_training_logs_the_loss_moves_the_model_and_saves_and_loads(tmp_path):
    model = filled(encoder_lr_scale=0.5, self_predictive_coef=1.0)  # both losses, one next-feature pass
    before = [p.clone() for p in model.policy.inverse_model.parameters()]
    model.learn(16, reset_num_timesteps=False)
    assert "train/inverse_dynamics_loss" in model.logger.name_to_value
    assert "train/self_prediction_loss" in model.logger.name_to_value
    assert all(
        not th.equal(a, b) for a, b in zip(before, model.policy.inverse_model.parameters(), strict=True)
    )
    loaded = saved_and_loaded(model, tmp_path, "inverse_model")
    assert loaded.policy.inverse_dynamics_coef == 1.0


def test_off_by_default_and_bad_settings_are_refused():
    model = DrQ("PointCloudPolicy", make_env("box"), policy_kwargs=dict(net_arch=[16]), **TINY)
    assert model.policy.inverse_model is None
    with pytest.raises(ValueError, match="inverse_dynamics_coef must be >= 0"):
        DrQ("PointCloudPolicy", make_env("box"), policy_kwargs=dict(inverse_dynamics_coef=-1.0), **TINY)
    with pytest.raises(ValueError, match="inverse_dynamics_coef relates one step to one action"):
        DrQ("PointCloudPolicy", make_env("box"), n_steps=3, policy_kwargs=KWARGS, **TINY)
