"""The actor's own encoder head (``DrQPolicy(actor_encoder_head=True)``, issue 44): DrQ's actor reads the
shared encoder's trunk without gradient through its own Linear + LayerNorm, trained by the actor loss."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch as th
from envs import SMALL_SPARSE, TINY, RandomCloudEnv, RandomImageEnv, check_fresh_process_load

from sb3_pointcloud.drq import DrQ
from sb3_pointcloud.drq.policies import ActorEncoderHead, output_head

SMALL_PATCH = dict(num_patches=6, patch_size=5, width=16, heads=2, layers=1, mlp_dims=(8,))

#: (env, policy, policy kwargs) for each encoder kind the option supports
CASES = {
    "pointnet": (lambda: RandomCloudEnv(n_points=16), "PointCloudPolicy", {}),
    "sparseconv": (
        lambda: RandomCloudEnv(n_points=16),
        "PointCloudPolicy",
        dict(features_extractor_class="sparseconv", features_extractor_kwargs=SMALL_SPARSE),
    ),
    "pointpatch": (
        lambda: RandomCloudEnv(n_points=16),
        "PointCloudPolicy",
        dict(features_extractor_class="pointpatch", features_extractor_kwargs=SMALL_PATCH),
    ),
    "pointnet_late": (
        lambda: RandomCloudEnv(n_points=16, frame_stack=2),
        "PointCloudPolicy",
        dict(features_extractor_class="pointnet_late", features_extractor_kwargs=dict(mlp_dims=(8, 16))),
    ),
    "dict": (lambda: RandomCloudEnv(n_points=16, dict_obs=True, frame_stack=2), "PointCloudPolicy", {}),
    "cnn": (lambda: RandomImageEnv(size=40), "CnnPolicy", {}),
}


def make_model(case: str = "pointnet", **kwargs) -> DrQ:
    env, policy, policy_kwargs = CASES[case]
    policy_kwargs = dict(net_arch=[32, 32], actor_encoder_head=True, **policy_kwargs)
    return DrQ(policy, env(), policy_kwargs=policy_kwargs, **{**TINY, **kwargs})


def filled(model: DrQ, steps: int = 20) -> DrQ:
    model.learning_starts = 10_000
    model.learn(total_timesteps=steps)
    return model


def grad_norms(parameters) -> list[float]:
    return [0.0 if p.grad is None else float(p.grad.abs().sum()) for p in parameters]


def test_the_actor_head_is_its_own_and_trained_by_the_actor_optimizer_only():
    policy = make_model().policy
    extractor = policy.actor.features_extractor
    assert isinstance(extractor, ActorEncoderHead) and extractor.encoder is policy.encoder
    own = list(extractor.head.parameters())
    encoder = {id(p) for p in policy.encoder.parameters()}
    actor_opt = {id(p) for g in policy.actor.optimizer.param_groups for p in g["params"]}
    critic_opt = {id(p) for g in policy.critic.optimizer.param_groups for p in g["params"]}
    assert {id(p) for p in own} <= actor_opt and not {id(p) for p in own} & critic_opt
    assert not encoder & actor_opt and encoder <= critic_opt
    # the same architecture as the critic's head, not its weights
    shared = list(output_head(policy.encoder).parameters())
    assert [p.shape for p in own] == [p.shape for p in shared]
    assert not th.equal(own[0], shared[0])


def test_the_actor_and_the_critic_read_one_encoder_pass_and_the_gradients_go_where_they_should():
    model = filled(make_model(augmentations=None))
    policy = model.policy
    obs = model.replay_buffer.sample(8).observations
    critic_features, actor_features = policy.encode_for_actor(obs)
    with th.no_grad():
        th.testing.assert_close(critic_features, policy.encode(obs))
        expected = policy.actor.features_extractor.head(_trunk(policy, obs))
    th.testing.assert_close(actor_features, expected)
    assert not critic_features.requires_grad and actor_features.requires_grad
    # predict() takes the actor's own path
    with th.no_grad():
        th.testing.assert_close(policy.actor.extract_features(obs, policy.actor.features_extractor), expected)

    policy.zero_grad(set_to_none=True)
    loss, _ = model.actor_loss(critic_features, model._current_ent_coef(), actor_features)
    loss.backward()
    assert all(g > 0 for g in grad_norms(policy.actor.features_extractor.head.parameters()))
    assert not any(grad_norms(policy.encoder.parameters()))

    policy.zero_grad(set_to_none=True)
    obs_copies = model.augment_copies(obs, model.n_estimate_copies)
    target = th.zeros(8, 1)
    critic_loss, _ = model.critic_loss(obs_copies, model.replay_buffer.sample(8).actions, target)
    critic_loss.backward()
    assert not any(grad_norms(policy.actor.features_extractor.head.parameters()))
    assert any(grad_norms(policy.encoder.parameters()))


def _trunk(policy, obs) -> th.Tensor:
    """The input of the shared encoder's output head, captured by a hook on a copy of the encoder."""
    encoder = copy.deepcopy(policy.encoder)
    head = output_head(encoder)
    captured = []
    head.register_forward_hook(lambda _m, inputs, _o: captured.append(inputs[0]))
    encoder(obs)
    return captured[0].float()


def test_training_moves_the_actor_head_and_keeps_the_critic_heads_own():
    model = filled(make_model())
    head = model.policy.actor.features_extractor.head
    before = copy.deepcopy(head.state_dict())
    critic_head = copy.deepcopy(output_head(model.policy.encoder).state_dict())
    model.train(gradient_steps=2, batch_size=8)
    assert all(not th.equal(v, head.state_dict()[k]) for k, v in before.items())
    after = output_head(model.policy.encoder).state_dict()
    assert all(not th.equal(v, after[k]) for k, v in critic_head.items())


@pytest.mark.parametrize("case", list(CASES))
def test_learn_with_each_encoder_kind(case):
    model = make_model(case)
    model.learn(total_timesteps=24)
    assert model.logger.name_to_value["train/n_updates"] == 8
    assert np.isfinite(model.logger.name_to_value["train/actor_loss"])


def test_save_and_load_in_a_fresh_process_keeps_the_actions(tmp_path):
    models = {case: make_model(case) for case in ("pointnet", "dict")}
    for model in models.values():
        model.learn(total_timesteps=24)
    check_fresh_process_load(models, tmp_path, "sb3_pointcloud.drq", "DrQ")
    loaded = DrQ.load(tmp_path / "pointnet.zip")
    assert loaded.policy.actor_encoder_head
    assert loaded.policy.actor.features_extractor.encoder is loaded.policy.encoder
    th.testing.assert_close(
        loaded.policy.actor.features_extractor.head.state_dict(),
        models["pointnet"].policy.actor.features_extractor.head.state_dict(),
    )


def test_unsupported_encoders_and_combinations_are_refused():
    env = RandomCloudEnv(n_points=16, frame_stack=2)
    kwargs = dict(net_arch=[16], actor_encoder_head=True, features_extractor_class="pointnet_keypoints")
    with pytest.raises(ValueError, match="actor_encoder_head needs an encoder that ends in one output head"):
        DrQ("PointCloudPolicy", env, policy_kwargs=kwargs, **TINY)
    with pytest.raises(ValueError, match="use actor_on_critic_features=False"):
        make_model(actor_on_critic_features=True)
