"""``DrQPolicy(encoder_critic_grad_scale=s)`` (issue 44): the critic loss's gradient reaches the encoder times
``s`` and the Q heads unscaled; at 0 the encoder learns from the auxiliary losses alone; bad settings are
refused; the setting saves and loads."""

from __future__ import annotations

import pytest
import torch as th
from envs import TINY, filled_drq, make_env

from sb3_pointcloud.drq import DrQ
from sb3_pointcloud.drq.policies import scale_gradient


def filled(**policy_kwargs) -> DrQ:
    kwargs = dict(net_arch=[16], self_predictive_coef=1.0, predictor_hidden=16, **policy_kwargs)
    return filled_drq("box", kwargs, updates=4)


def critic_grads(model: DrQ, scale: float, obs_copies, actions) -> tuple[list[th.Tensor], list[th.Tensor]]:
    """The encoder's and the Q heads' gradients of the critic loss alone on one batch, at ``scale``."""
    model.policy.encoder_critic_grad_scale = scale
    model.policy.zero_grad(set_to_none=False)
    loss, _ = model.critic_loss(obs_copies, actions, th.zeros(len(actions), 1))
    loss.backward()
    encoder = [p.grad.clone() for p in model.policy.encoder.parameters()]
    heads = [p.grad.clone() for p in model.policy.q_head_parameters(model.critic)]
    return encoder, heads


def test_the_critic_gradient_into_the_encoder_is_scaled_and_the_heads_are_not():
    model = filled()
    data = model.replay_buffer.sample(8)
    batch = (model.augment_copies(data.observations, model.n_estimate_copies), data.actions)  # one draw
    encoder_full, heads_full = critic_grads(model, 1.0, *batch)
    encoder_half, heads_half = critic_grads(model, 0.5, *batch)
    encoder_none, heads_none = critic_grads(model, 0.0, *batch)
    assert any(g.abs().sum() > 0 for g in encoder_full)
    for full, half, none in zip(encoder_full, encoder_half, encoder_none, strict=True):
        th.testing.assert_close(half, 0.5 * full)
        assert none.abs().sum() == 0
    for full, half, none in zip(heads_full, heads_half, heads_none, strict=True):
        th.testing.assert_close(half, full)
        th.testing.assert_close(none, full)


def test_scale_gradient_is_the_identity_forward():
    x = th.randn(4, 3, requires_grad=True)
    y = scale_gradient(x, 0.25)
    th.testing.assert_close(y, x)
    y.sum().backward()
    th.testing.assert_close(x.grad, th.full((4, 3), 0.25))


def test_at_zero_the_auxiliary_loss_alone_trains_the_encoder_and_the_setting_saves(tmp_path):
    model = filled(encoder_critic_grad_scale=0.0)
    before = [p.clone() for p in model.policy.encoder.parameters()]
    model.learn(8, reset_num_timesteps=False)
    assert any(not th.equal(a, b) for a, b in zip(before, model.policy.encoder.parameters(), strict=True))
    model.save(tmp_path / "model")
    assert DrQ.load(tmp_path / "model").policy.encoder_critic_grad_scale == 0.0


@pytest.mark.parametrize(
    ("policy_kwargs", "message"),
    [
        (dict(encoder_critic_grad_scale=1.5), r"must be in \[0, 1\]"),
        (dict(encoder_critic_grad_scale=0.0), "leaves the encoder no gradient without an auxiliary loss"),
    ],
)
def test_bad_settings_are_refused(policy_kwargs, message):
    with pytest.raises(ValueError, match=message):
        DrQ("PointCloudPolicy", make_env("box"), policy_kwargs=policy_kwargs, **TINY)
