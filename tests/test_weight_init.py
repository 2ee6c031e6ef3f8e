"""DrQ's orthogonal init (``DrQPolicy(weight_init="orthogonal")``, issue 44): applied to the encoder, the
actor and the critic, copied to the target, kept through save and load."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from envs import TINY, RandomCloudEnv, RandomImageEnv
from torch import nn

from sb3_pointcloud.drq import DrQ


def orthonormal_rows(weight: th.Tensor, gain: float = 1.0) -> bool:
    """Rows (or columns, for a tall matrix) orthonormal up to ``gain``."""
    w = weight.detach().reshape(weight.shape[0], -1) / gain
    gram = w @ w.T if w.shape[0] <= w.shape[1] else w.T @ w
    return bool(th.allclose(gram, th.eye(gram.shape[0]), atol=1e-4))


@pytest.mark.parametrize("env_kind", ["cloud", "dict", "image"])
def test_the_orthogonal_init_is_applied_everywhere_and_the_target_copies_it(env_kind, tmp_path):
    env = (
        RandomImageEnv() if env_kind == "image" else RandomCloudEnv(n_points=16, dict_obs=env_kind == "dict")
    )
    policy = "CnnPolicy" if env_kind == "image" else "PointCloudPolicy"
    kwargs = dict(net_arch=[32, 32], weight_init="orthogonal")
    model = DrQ(policy, env, policy_kwargs=kwargs, **TINY)
    layers = [m for m in model.policy.critic.modules() if isinstance(m, nn.Linear | nn.Conv2d)]
    layers += [m for m in model.policy.actor.modules() if isinstance(m, nn.Linear)]
    assert len(layers) > 4
    for layer in layers:
        gain = np.sqrt(2.0) if isinstance(layer, nn.Conv2d) else 1.0
        assert orthonormal_rows(layer.weight, gain), layer
        assert layer.bias is None or not layer.bias.any()
    for (name, p), q in zip(
        model.policy.critic.state_dict().items(),
        model.policy.critic_target.state_dict().values(),
        strict=True,
    ):
        assert th.equal(p, q), name
    default = DrQ(policy, env, policy_kwargs=dict(net_arch=[32, 32]), **TINY)
    assert not orthonormal_rows(
        next(m for m in default.policy.critic.modules() if isinstance(m, nn.Linear)).weight
    )
    # a smoke run, then save and load with the same action
    model.learn(24)
    obs, _ = env.reset(seed=1)
    action = model.predict(obs, deterministic=True)[0]
    model.save(tmp_path / "model")
    loaded = DrQ.load(tmp_path / "model", env=env)
    assert loaded.policy.weight_init == "orthogonal"
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], action, atol=1e-6)


def test_an_unknown_init_is_refused():
    with pytest.raises(ValueError, match="weight_init"):
        DrQ("PointCloudPolicy", RandomCloudEnv(n_points=16), policy_kwargs=dict(weight_init="xavier"), **TINY)


@pytest.mark.parametrize("scale", [0.0, 0.1])
def test_the_encoder_learning_rate_scale_is_kept_through_training_save_and_load(scale, tmp_path):
    """``encoder_lr_scale``: the encoder's parameter group runs at ``scale`` x the heads' rate through every
    update (0: the encoder stays at its init while the heads learn); saved and loaded with the same action."""
    env = RandomCloudEnv(n_points=16)
    model = DrQ("PointCloudPolicy", env, policy_kwargs=dict(net_arch=[16], encoder_lr_scale=scale), **TINY)
    encoder_before = {k: v.clone() for k, v in model.policy.encoder.state_dict().items()}
    heads_before = [p.clone() for p in model.policy.q_head_parameters(model.policy.critic)]
    model.learn(40)
    heads, encoder = model.policy.critic.optimizer.param_groups
    assert heads["lr"] == pytest.approx(model.learning_rate) and encoder["lr"] == pytest.approx(
        scale * heads["lr"]
    )
    heads_after = model.policy.q_head_parameters(model.policy.critic)
    assert all(not th.equal(a, b) for a, b in zip(heads_before, heads_after, strict=True))
    encoder_moved = any(
        not th.equal(v, model.policy.encoder.state_dict()[k]) for k, v in encoder_before.items()
    )
    assert encoder_moved == (scale > 0)
    obs, _ = env.reset(seed=1)
    action = model.predict(obs, deterministic=True)[0]
    model.save(tmp_path / "model")
    loaded = DrQ.load(tmp_path / "model", env=env)
    assert loaded.policy.encoder_lr_scale == scale
    assert loaded.policy.critic.optimizer.param_groups[1]["lr"] == pytest.approx(encoder["lr"])
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], action, atol=1e-6)


def test_one_learning_rate_keeps_one_parameter_group():
    """The default keeps the critic optimizer as it was (models saved before the option load unchanged)."""
    model = DrQ("PointCloudPolicy", RandomCloudEnv(n_points=16), policy_kwargs=dict(net_arch=[16]), **TINY)
    assert len(model.policy.critic.optimizer.param_groups) == 1


def test_pretrained_encoder_weights_are_loaded_copied_to_the_target_and_saved_without_their_file(tmp_path):
    """``encoder_weights``: a ``state_dict`` file loaded into the encoder (and the target's copy); with
    ``encoder_lr_scale=0`` it stays as loaded while the heads learn; the saved agent loads without it."""
    env = RandomCloudEnv(n_points=16)
    source = DrQ("PointCloudPolicy", env, policy_kwargs=dict(net_arch=[16]), **TINY)
    weights = {k: v + 0.5 for k, v in source.policy.encoder.state_dict().items()}  # unlike any init
    file = tmp_path / "encoder.pt"
    th.save(weights, file)
    kwargs = dict(net_arch=[16], encoder_weights=str(file), encoder_lr_scale=0.0)
    model = DrQ("PointCloudPolicy", env, policy_kwargs=kwargs, **TINY)
    for name, value in weights.items():
        assert th.equal(model.policy.encoder.state_dict()[name], value), name
        assert th.equal(model.policy.target_encoder.state_dict()[name], value), name
    model.learn(40)
    for name, value in weights.items():
        assert th.equal(model.policy.encoder.state_dict()[name], value), name
    obs, _ = env.reset(seed=1)
    action = model.predict(obs, deterministic=True)[0]
    model.save(tmp_path / "model")
    file.unlink()
    loaded = DrQ.load(tmp_path / "model", env=env)
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], action, atol=1e-6)
    assert "encoder_weights" not in loaded.policy_kwargs


def test_encoder_weights_that_are_missing_or_do_not_fit_are_refused(tmp_path):
    env = RandomCloudEnv(n_points=16)
    with pytest.raises(FileNotFoundError, match="encoder_weights: no file"):
        DrQ("PointCloudPolicy", env, policy_kwargs=dict(encoder_weights=str(tmp_path / "none.pt")), **TINY)
    small = DrQ(
        "PointCloudPolicy", env, policy_kwargs=dict(features_extractor_kwargs=dict(mlp_dims=[8])), **TINY
    )
    th.save(small.policy.encoder.state_dict(), tmp_path / "small.pt")
    with pytest.raises(ValueError, match="does not fit the encoder"):
        DrQ("PointCloudPolicy", env, policy_kwargs=dict(encoder_weights=str(tmp_path / "small.pt")), **TINY)
