"""The one-step self-predictive loss on the critic's encoder (``DrQPolicy(self_predictive_coef=...)``,
issue 44): its gradient reaches the online encoder and the predictor, not the target; it trains with the
critic, is logged, and saves and loads with the same action."""

from __future__ import annotations

import pytest
import torch as th
from envs import TINY, filled_drq, make_env, saved_and_loaded

from sb3_pointcloud.drq import DrQ

KWARGS = dict(net_arch=[16], self_predictive_coef=1.0, predictor_hidden=32)


def filled(kind: str = "box", **policy_kwargs) -> DrQ:
    return filled_drq(kind, {**KWARGS, **policy_kwargs})


@pytest.mark.parametrize("kind", ["box", "dict"])
def test_the_prediction_loss_trains_the_online_encoder_and_the_predictor_only(kind):
    model = filled(kind)
    data = model.replay_buffer.sample(8)
    features = model.policy.encode(model.augment_copies(data.observations, 1))
    model.policy.zero_grad(set_to_none=True)
    loss = model.self_prediction_loss(
        features, data.actions, model.next_target_features(data.next_observations)
    )
    assert loss.shape == () and 0 <= loss.item() <= 4  # 2 - 2 cos
    loss.backward()
    assert all(
        p.grad is not None and p.grad.abs().sum() > 0 for p in model.policy.latent_predictor.parameters()
    )
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.policy.encoder.parameters())
    assert all(p.grad is None for p in model.policy.target_encoder.parameters())
    # the predictor is in the critic optimizer, at the heads' rate
    optimized = {id(p) for group in model.critic.optimizer.param_groups for p in group["params"]}
    assert {id(p) for p in model.policy.latent_predictor.parameters()} <= optimized


def test_training_logs_the_prediction_loss_and_saves_and_loads(tmp_path):
    model = filled(encoder_lr_scale=0.5)  # the predictor joins the heads' parameter group
    predictor_before = [p.clone() for p in model.policy.latent_predictor.parameters()]
    model.learn(16, reset_num_timesteps=False)
    assert "train/self_prediction_loss" in model.logger.name_to_value
    moved = [
        not th.equal(a, b)
        for a, b in zip(predictor_before, model.policy.latent_predictor.parameters(), strict=True)
    ]
    assert all(moved)
    loaded = saved_and_loaded(model, tmp_path, "latent_predictor")
    assert loaded.policy.self_predictive_coef == 1.0


def test_off_by_default_and_bad_settings_are_refused():
    model = DrQ("PointCloudPolicy", make_env("box"), policy_kwargs=dict(net_arch=[16]), **TINY)
    assert model.policy.latent_predictor is None
    with pytest.raises(ValueError, match="self_predictive_coef must be >= 0"):
        DrQ("PointCloudPolicy", make_env("box"), policy_kwargs=dict(self_predictive_coef=-1.0), **TINY)
    with pytest.raises(
        ValueError, match="self_predictive_coef relates one step to one action: it needs n_steps=1"
    ):
        DrQ("PointCloudPolicy", make_env("box"), n_steps=3, policy_kwargs=KWARGS, **TINY)
