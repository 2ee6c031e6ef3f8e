"""DrQ: gradient routing, K/M semantics, soft updates, learning, save/load."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch as th
from envs import (
    SMALL_SPARSE,
    TINY,
    RandomCloudEnv,
    RandomImageEnv,
    check_fresh_process_load,
    extractor_kwargs,
    make_env,
)
from stable_baselines3 import SAC

from sb3_pointcloud.common.augmentations import RandomShift2D, RandomShift3D, RandomZRotation
from sb3_pointcloud.common.torch_layers import DrQCNNExtractor, PointNetExtractor
from sb3_pointcloud.drq import DrQ, DrQCnnPolicy, DrQMlpPolicy, DrQMultiInputPolicy, DrQPolicy
from sb3_pointcloud.drq.drq import repeat_obs


def make_model(env=None, **kwargs) -> DrQ:
    kwargs = {**TINY, **kwargs}
    policy_kwargs = kwargs.pop("policy_kwargs", dict(net_arch=[32, 32]))
    return DrQ("PointCloudPolicy", env or RandomCloudEnv(), policy_kwargs=policy_kwargs, **kwargs)


def filled(model: DrQ, steps: int = 20) -> DrQ:
    """Collect ``steps`` transitions without training (and set up the logger)."""
    model.learning_starts = 10_000
    model.learn(total_timesteps=steps)
    return model


def test_defaults_and_aliases():
    model = DrQ("PointCloudPolicy", RandomCloudEnv(), seed=0)
    assert isinstance(model.policy, DrQPolicy)
    assert model.learning_rate == 1e-3 and model.tau == 0.01 and model.encoder_tau == 0.05
    assert model.batch_size == 256 and model.buffer_size == 100_000 and model.learning_starts == 1000
    assert model.gamma == 0.99 and model.actor_update_interval == 2 and model.target_update_interval == 2
    assert model.K == 2 and model.M == 2
    assert th.isclose(model.log_ent_coef.exp(), th.tensor(0.1))
    assert model.actor.log_std_bounds == (-10.0, 2.0)
    assert model.policy.net_arch == [1024, 1024]
    assert [type(a) for a in model.augment.augmentations] == [RandomShift3D]  # shift *or* rotate
    assert model.ent_coef_optimizer.defaults["betas"] == (0.5, 0.999)  # DrQ's temperature optimizer
    assert model.actor.optimizer.defaults["betas"] == (0.9, 0.999)
    rotate = DrQ("PointCloudPolicy", RandomCloudEnv(), augmentations="rotate", **TINY)
    assert [type(a) for a in rotate.augment.augmentations] == [RandomZRotation]
    assert DrQ.policy_aliases == {
        "PointCloudPolicy": DrQPolicy,
        "MlpPolicy": DrQMlpPolicy,
        "CnnPolicy": DrQCnnPolicy,
        "MultiInputPolicy": DrQMultiInputPolicy,
    }
    image_model = DrQ("CnnPolicy", RandomImageEnv(), policy_kwargs=dict(net_arch=[16]), **TINY)
    assert [type(a) for a in image_model.augment.augmentations] == [RandomShift2D]
    assert isinstance(image_model.policy.encoder, DrQCNNExtractor)
    with pytest.raises(TypeError, match="DrQPolicy"):
        DrQ(SAC.policy_aliases["MlpPolicy"], RandomCloudEnv(), **TINY)


def test_point_cloud_obs_use_the_memory_light_buffer_by_default():
    from stable_baselines3.common.buffers import ReplayBuffer

    from sb3_pointcloud.common.buffers import PointCloudReplayBuffer

    for kind in ("box", "dict"):
        assert type(DrQ("PointCloudPolicy", make_env(kind), **TINY).replay_buffer) is PointCloudReplayBuffer
    image = DrQ("CnnPolicy", RandomImageEnv(), policy_kwargs=dict(net_arch=[16]), **TINY)
    assert type(image.replay_buffer) is ReplayBuffer
    explicit = DrQ("PointCloudPolicy", RandomCloudEnv(), replay_buffer_class=ReplayBuffer, **TINY)
    assert type(explicit.replay_buffer) is ReplayBuffer


def test_encoder_sharing_and_optimizers():
    policy = make_model().policy
    encoder = policy.encoder
    assert isinstance(encoder, PointNetExtractor)
    assert policy.actor.features_extractor is encoder
    assert policy.target_encoder is not encoder
    critic_params = {id(p) for g in policy.critic.optimizer.param_groups for p in g["params"]}
    actor_params = {id(p) for g in policy.actor.optimizer.param_groups for p in g["params"]}
    enc_params = {id(p) for p in encoder.parameters()}
    assert enc_params <= critic_params and not enc_params & actor_params
    assert {id(p) for p in policy.actor_head_parameters()} == actor_params


def grads(module: th.nn.Module) -> dict[str, bool]:
    return {n: p.grad is not None and bool(p.grad.abs().sum() > 0) for n, p in module.named_parameters()}


def test_gradient_routing():
    """Critic loss -> encoder and Q heads; actor loss -> actor heads only, never the encoder."""
    model = filled(make_model())
    policy = model.policy
    data = model.replay_buffer.sample(8)
    ent_coef = model._current_ent_coef()
    target = model.compute_target(data.next_observations, data.rewards, data.dones, model.gamma, ent_coef)
    assert not target.requires_grad

    policy.zero_grad(set_to_none=True)
    obs_copies = model.augment_copies(data.observations, model.n_estimate_copies)
    critic_loss, critic_features = model.critic_loss(obs_copies, data.actions, target)
    assert critic_features.shape == (2 * 8, model.policy.encoder.features_dim)
    critic_loss.backward()
    g = grads(policy.critic)
    assert all(v for n, v in g.items() if n.startswith("features_extractor."))
    assert any(v for n, v in g.items() if n.startswith("qf"))
    assert not any(grads(policy.critic_target).values())
    assert not any(v for n, v in grads(policy.actor).items() if not n.startswith("features_extractor."))

    policy.zero_grad(set_to_none=True)
    features, policy_features = model.actor_features(obs_copies[:8])
    assert not features.requires_grad and policy_features is features
    actor_loss, log_prob = model.actor_loss(features, ent_coef, policy_features)
    actor_loss.backward()
    assert not any(grads(policy.encoder).values())
    assert all(grads(policy.actor)[n] for n in grads(policy.actor) if not n.startswith("features_extractor."))
    assert not any(grads(policy.critic_target).values())

    # DrQ's temperature loss reaches log alpha only
    policy.zero_grad(set_to_none=True)
    model.ent_coef_loss(log_prob).backward()
    assert model.log_ent_coef.grad is not None and not any(grads(policy).values())

    # the actor's own forward pass (used when acting and by stock SAC.train) is detached too
    policy.zero_grad(set_to_none=True)
    model.actor.action_log_prob(data.observations)[1].sum().backward()
    assert not any(grads(policy.encoder).values())


def test_target_is_mean_over_k_augmentations():
    model = filled(make_model(K=2, M=2))
    data = model.replay_buffer.sample(8)
    ent_coef = model._current_ent_coef()
    args = (data.rewards, data.dones, model.gamma, ent_coef)
    th.manual_seed(1)
    target = model.compute_target(data.next_observations, *args)
    # same random stream: K augmented copies, per-copy targets, then their mean
    th.manual_seed(1)
    aug = model.augment_copies(data.next_observations, 2)
    per_copy = model.target_q_values(aug, *(repeat_obs(a, 2) for a in args[:2]), *args[2:]).reshape(2, 8, 1)
    th.testing.assert_close(target, per_copy.mean(0))
    assert not th.allclose(per_copy[0], per_copy[1])  # the copies are differently augmented
    assert not th.equal(aug[:8], aug[8:])
    # without augmentation K = M = 1 and the target is SAC's
    plain = make_model(augmentations=None)
    assert plain.n_target_copies == 1 and plain.n_estimate_copies == 1 and len(plain.augment) == 0


@pytest.mark.parametrize("kind", ["box", "dict"])
def test_n_step_returns_reach_the_point_cloud_buffer_and_the_target(kind, tmp_path, recwarn, monkeypatch):
    """``DrQ(n_steps=3)``: the point-cloud buffer sums 3 rewards and discounts the bootstrap by gamma^m
    (DrQ-v2's n-step return), without SB3's warning that n_steps is ignored; saved and loaded alike."""
    env = make_env(kind)
    model = DrQ("PointCloudPolicy", env, n_steps=3, gamma=0.9, policy_kwargs=dict(net_arch=[16]), **TINY)
    assert (model.replay_buffer.n_steps, model.replay_buffer.gamma) == (3, 0.9)
    assert not [w for w in recwarn if "n_steps" in str(w.message)]
    targets = []
    compute_target = model.compute_target
    monkeypatch.setattr(
        model,
        "compute_target",
        lambda *a: targets.append(a[3]) or compute_target(*a),  # (.., discounts, ..)
    )
    model.learn(40)
    assert targets and all(isinstance(d, th.Tensor) and d.shape == (TINY["batch_size"], 1) for d in targets)
    steps = np.log(th.cat(targets).numpy()) / np.log(0.9)
    np.testing.assert_allclose(steps, steps.round(), atol=1e-5)
    assert set(steps.round().flatten()) <= {1, 2, 3} and 3 in steps.round()
    obs, _ = env.reset(seed=1)
    action = model.predict(obs, deterministic=True)[0]
    model.save(tmp_path / "model")
    loaded = DrQ.load(tmp_path / "model", env=env)
    assert loaded.replay_buffer.n_steps == 3
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], action, atol=1e-6)


def test_target_of_an_all_terminal_batch_is_the_reward(monkeypatch):
    """A batch whose every transition ends its episode (a bandit) gets eq. 3's value, r, without any
    next-state pass; one non-terminal row brings the K passes back."""
    model = filled(make_model(K=2, M=2))
    data = model.replay_buffer.sample(8)
    ent_coef = model._current_ent_coef()
    terminal = th.ones_like(data.dones)
    full = model.averaged_target(data.next_observations, data.rewards, terminal, model.gamma, ent_coef)
    th.testing.assert_close(full, data.rewards)  # (1 - d) = 0: the bootstrap term vanishes

    encodes = []
    encode = model.policy.encode
    monkeypatch.setattr(model.policy, "encode", lambda *a, **k: encodes.append(1) or encode(*a, **k))
    target = model.compute_target(data.next_observations, data.rewards, terminal, model.gamma, ent_coef)
    assert th.equal(target, data.rewards) and not target.requires_grad and not encodes
    one_open = terminal.clone()
    one_open[0] = 0
    th.manual_seed(1)
    target = model.compute_target(data.next_observations, data.rewards, one_open, model.gamma, ent_coef)
    assert encodes  # the online and target encoders ran on the K copies
    th.manual_seed(1)
    expected = model.averaged_target(data.next_observations, data.rewards, one_open, model.gamma, ent_coef)
    th.testing.assert_close(target, expected)
    assert not th.equal(target[0], data.rewards[0])


def test_critic_loss_is_mean_over_m_augmentations():
    model = filled(make_model(M=3))
    data = model.replay_buffer.sample(8)
    target = th.randn(8, 1)
    aug = model.augment_copies(data.observations, 3)
    loss, _ = model.critic_loss(aug, data.actions, target)
    per_copy = []
    for m in range(3):
        qs = model.policy.q_values(model.policy.encode(aug[m * 8 : (m + 1) * 8]), data.actions)
        per_copy.append(0.5 * sum(th.nn.functional.mse_loss(q, target) for q in qs))
    th.testing.assert_close(loss, th.stack(per_copy).mean())


def test_temperature_loss_is_drqs():
    """alpha * (-log pi - target_entropy): d/d(log alpha) = alpha * mean(-log pi - H_target)."""
    model = filled(make_model())
    log_prob = th.tensor([[0.5], [-1.5], [2.0]])
    model.log_ent_coef.grad = None
    loss = model.ent_coef_loss(log_prob)
    alpha = model.log_ent_coef.exp().detach()
    expected = alpha * (-log_prob - model.target_entropy).mean()
    th.testing.assert_close(loss.detach(), expected.reshape(()))
    loss.backward()
    th.testing.assert_close(model.log_ent_coef.grad, expected.reshape(1))


def test_actor_step_re_encodes_after_the_critic_step(monkeypatch):
    """DrQ's update_actor_and_alpha: the actor's features come from the encoder the critic step updated,
    on the first augmented copy of the batch, without gradient."""
    model = filled(make_model(augmentations=None))  # deterministic copies: features are reproducible
    model._n_updates = 0
    seen = {}
    original = model.actor_loss

    def spy(features, ent_coef, policy_features):
        seen["features"], seen["encoder"] = features, copy.deepcopy(model.policy.encoder.state_dict())
        return original(features, ent_coef, policy_features)

    monkeypatch.setattr(model, "actor_loss", spy)
    np_state = np.random.get_state()
    before = copy.deepcopy(model.policy.encoder.state_dict())
    model.train(gradient_steps=1, batch_size=8)
    assert not seen["features"].requires_grad
    changed = [k for k, v in before.items() if not th.equal(v, seen["encoder"][k])]
    assert changed  # the critic step ran before the actor's features were computed
    np.random.set_state(np_state)
    data = model.replay_buffer.sample(8)
    encoder = copy.deepcopy(model.policy.encoder)
    encoder.load_state_dict(seen["encoder"])
    with th.no_grad():
        expected = model.policy.critic.extract_features(data.observations, encoder)
    th.testing.assert_close(seen["features"], expected)


def test_actor_on_critic_features_uses_the_pre_update_features(monkeypatch):
    model = filled(make_model(augmentations=None, actor_on_critic_features=True))
    model._n_updates = 0
    seen = {}
    original_loss, original_actor_loss = model.critic_loss, model.actor_loss

    def critic_spy(obs, actions, target):
        loss, features = original_loss(obs, actions, target)
        seen["critic"] = features.detach().clone()
        return loss, features

    def actor_spy(features, ent_coef, policy_features):
        seen["actor"] = features
        return original_actor_loss(features, ent_coef, policy_features)

    monkeypatch.setattr(model, "critic_loss", critic_spy)
    monkeypatch.setattr(model, "actor_loss", actor_spy)
    monkeypatch.setattr(model, "actor_features", lambda obs: pytest.fail("re-encoded"))
    model.train(gradient_steps=1, batch_size=8)
    th.testing.assert_close(seen["actor"], seen["critic"][:8])
    assert not seen["actor"].requires_grad


@pytest.mark.parametrize("value", [2.0, 3])
def test_whole_number_k_and_m_are_accepted(value):
    model = make_model(K=value, M=value)
    assert model.K == model.M == int(value) and isinstance(model.K, int)
    model.learn(total_timesteps=24)


@pytest.mark.parametrize("value", [2.5, 0, -1, "2", True, None])
def test_other_k_and_m_are_refused(value):
    with pytest.raises(ValueError, match="K must be a whole number"):
        make_model(K=value)
    with pytest.raises(ValueError, match="M must be a whole number"):
        make_model(M=value)


@pytest.mark.parametrize("kind", ["box", "dict"])
def test_non_finite_observations_are_refused(kind):
    from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer

    env = make_env(kind)
    model = make_model(env)
    obs, _ = env.reset(seed=0)
    bad = copy.deepcopy(obs)
    (bad["points"] if kind == "dict" else bad)[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN/inf values"):
        model.predict(bad)
    with pytest.raises(ValueError, match="NaN/inf values"):
        SAC("PointCloudPolicy", env, **TINY).predict(bad)
    # learn(): a NaN stored by a plain SB3 buffer is caught in the first replay batch
    buffer_class = DictReplayBuffer if kind == "dict" else ReplayBuffer
    for algo in (DrQ, SAC):
        model = algo("PointCloudPolicy", env, replay_buffer_class=buffer_class, **TINY)
        model.learn(total_timesteps=12)
        stored = model.replay_buffer.observations
        (stored["points"] if kind == "dict" else stored)[:] = np.inf
        with pytest.raises(ValueError, match="NaN/inf values"):
            model.train(gradient_steps=1, batch_size=8)


def test_soft_updates_with_two_taus():
    model = filled(make_model(target_update_interval=1, tau=0.01, encoder_tau=0.05))
    policy = model.policy
    old_target = copy.deepcopy(policy.critic_target.state_dict())
    model.train(gradient_steps=1, batch_size=8)
    online, target = policy.critic.state_dict(), policy.critic_target.state_dict()
    for name, value in target.items():
        if "running_" in name or "num_batches" in name:
            continue
        tau = 0.05 if name.startswith("features_extractor.") else 0.01
        th.testing.assert_close(value, (1 - tau) * old_target[name] + tau * online[name], msg=name)


def test_actor_update_interval():
    model = filled(make_model(actor_update_interval=2))
    actor_before = copy.deepcopy(model.actor.state_dict())
    critic_before = copy.deepcopy(model.critic.state_dict())
    model._n_updates = 1  # odd step: critic only
    model.train(gradient_steps=1, batch_size=8)
    assert all(
        th.equal(v, model.actor.state_dict()[k])
        for k, v in actor_before.items()
        if "features_extractor" not in k
    )
    assert not all(th.equal(v, model.critic.state_dict()[k]) for k, v in critic_before.items())
    assert "train/actor_loss" not in model.logger.name_to_value
    model.train(gradient_steps=1, batch_size=8)  # even step: actor too
    assert not all(th.equal(v, model.actor.state_dict()[k]) for k, v in actor_before.items())
    assert {"train/actor_loss", "train/critic_loss", "train/ent_coef", "train/n_updates"} <= set(
        model.logger.name_to_value
    )


@pytest.mark.parametrize(
    "kind,extractor",
    [("box", "pointnet"), ("box", "sparseconv"), ("dict", "pointnet"), ("dict", "sparseconv")],
)
def test_drq_smoke_run(kind, extractor):
    policy_kwargs = dict(net_arch=[32, 32], **extractor_kwargs(kind, extractor))
    model = make_model(make_env(kind), policy_kwargs=policy_kwargs)
    model.learn(total_timesteps=64)
    assert model.logger.name_to_value["train/n_updates"] == 48


@pytest.mark.parametrize("policy", ["CnnPolicy", "PointCloudPolicy"])
def test_drq_smoke_run_image(policy):
    """A smoke run on images: 32 updates happen and move the critic's encoder (no learning measured)."""
    model = DrQ(policy, RandomImageEnv(), policy_kwargs=dict(net_arch=[16]), **TINY)
    assert isinstance(model.policy.encoder, DrQCNNExtractor)
    before = {k: v.clone() for k, v in model.policy.encoder.named_parameters()}
    model.learn(total_timesteps=48)
    assert model.logger.name_to_value["train/n_updates"] == 32
    assert any(not th.equal(v, before[k]) for k, v in model.policy.encoder.named_parameters())


def test_drq_mlp_policy_vector_obs():
    import gymnasium as gym

    model = DrQ("MlpPolicy", gym.make("Pendulum-v1"), policy_kwargs=dict(net_arch=[16]), **TINY)
    assert len(model.augment) == 0 and model.n_target_copies == 1  # no default augmentation for states
    model.learn(total_timesteps=32)


def test_drq_sparse_conv_small_budget():
    """Sparse conv encoder trains through DrQ's critic loss (voxel size coarse enough to have neighbours)."""
    policy_kwargs = dict(
        net_arch=[16], features_extractor_class="sparseconv", features_extractor_kwargs=SMALL_SPARSE
    )
    model = filled(make_model(policy_kwargs=policy_kwargs))
    before = copy.deepcopy(model.policy.encoder.state_dict())
    model.train(gradient_steps=2, batch_size=8)
    assert not all(th.equal(v, model.policy.encoder.state_dict()[k]) for k, v in before.items())


def test_drq_save_load_fresh_process(tmp_path):
    models = {}
    for kind in ("box", "dict"):
        kwargs = dict(policy_kwargs=dict(net_arch=[16]), augmentations=["shift", "dropout"], K=3)
        models[kind] = make_model(make_env(kind), **kwargs)
        models[kind].learn(total_timesteps=24)
    check_fresh_process_load(models, tmp_path, "sb3_pointcloud.drq", "DrQ")
    loaded = DrQ.load(tmp_path / "box.zip")
    assert loaded.K == 3 and loaded.augmentations == ["shift", "dropout"] and len(loaded.augment) == 2
    th.testing.assert_close(loaded.policy.encoder.state_dict(), models["box"].policy.encoder.state_dict())
    assert loaded.policy.actor.features_extractor is loaded.policy.encoder
