"""PointCloudPolicy with stock SB3 SAC: aliases, defaults, learning, save/load in a fresh process."""

from __future__ import annotations

import pytest
import torch as th
from envs import TINY, check_fresh_process_load, extractor_kwargs, make_env
from stable_baselines3 import SAC

from sb3_pointcloud.common.extractors import PointCloudDictExtractor
from sb3_pointcloud.common.policies import PointCloudActor, PointCloudPolicy
from sb3_pointcloud.common.torch_layers import DrQCNNExtractor, PointNetExtractor, SparseConvExtractor
from sb3_pointcloud.policy_aliases import register_policy_aliases

register_policy_aliases()


def test_alias_registered():
    assert SAC.policy_aliases["PointCloudPolicy"] is PointCloudPolicy
    register_policy_aliases()  # idempotent
    assert SAC.policy_aliases["MlpPolicy"] is not PointCloudPolicy


@pytest.mark.parametrize(
    "kind,expected",
    [("box", PointNetExtractor), ("dict", PointCloudDictExtractor), ("image", DrQCNNExtractor)],
)
def test_default_extractor(kind, expected):
    model = SAC("PointCloudPolicy", make_env(kind), policy_kwargs=dict(net_arch=[16]), **TINY)
    assert isinstance(model.actor, PointCloudActor)
    assert isinstance(model.actor.features_extractor, expected)
    assert model.actor.features_extractor is not model.critic.features_extractor  # SB3 default: not shared
    assert model.actor.log_std_bounds == (-10.0, 2.0)


def test_log_std_bounds():
    model = SAC(
        "PointCloudPolicy", make_env("box"), policy_kwargs=dict(net_arch=[16], log_std_bounds=(-5, 1)), **TINY
    )
    with th.no_grad():
        model.actor.log_std.bias.fill_(100.0)
    obs = th.as_tensor(model.observation_space.sample()[None])
    _, log_std, _ = model.actor.get_action_dist_params(obs)
    assert th.all(log_std == 1.0)
    with pytest.raises(ValueError, match="log_std_bounds"):
        SAC("PointCloudPolicy", make_env("box"), policy_kwargs=dict(log_std_bounds=(2, -10)), **TINY)


def test_share_features_extractor():
    model = SAC(
        "PointCloudPolicy",
        make_env("box"),
        policy_kwargs=dict(net_arch=[16], share_features_extractor=True),
        **TINY,
    )
    assert model.actor.features_extractor is model.critic.features_extractor


def _optimizer_flags(model) -> set[tuple]:
    optimizers = [model.actor.optimizer, model.critic.optimizer]
    return {(g.get("fused"), g.get("foreach")) for o in optimizers for g in o.param_groups}


def test_adam_is_fused_unless_the_user_says_otherwise():
    def sac(**policy_kwargs):
        return SAC(
            "PointCloudPolicy", make_env("box"), policy_kwargs=dict(net_arch=[16], **policy_kwargs), **TINY
        )

    model = sac()
    assert _optimizer_flags(model) == {(True, None)}
    model.learn(8)  # the fused step runs (on this device)
    assert _optimizer_flags(sac(optimizer_kwargs=dict(fused=False))) == {(False, None)}
    assert _optimizer_flags(sac(optimizer_kwargs=dict(foreach=True))) == {(None, True)}
    # other optimizers get nothing they may not accept
    assert _optimizer_flags(sac(optimizer_class=th.optim.SGD)) == {(None, None)}


def test_the_fused_adam_step_is_the_per_tensor_step():
    from sb3_pointcloud.common.policies import fused_adam_kwargs

    th.manual_seed(0)
    params = [th.randn(s, requires_grad=True) for s in [(7, 5), (5,), (64, 33), (1,)]]
    copies = [p.detach().clone().requires_grad_() for p in params]
    fused = th.optim.Adam(params, lr=1e-2, **fused_adam_kwargs(th.optim.Adam, None))
    plain = th.optim.Adam(copies, lr=1e-2, foreach=False)
    for _ in range(5):
        grads = [th.randn_like(p) for p in params]
        for group, optimizer in ((params, fused), (copies, plain)):
            for p, g in zip(group, grads, strict=True):
                p.grad = g.clone()
            optimizer.step()
    for p, q in zip(params, copies, strict=True):
        th.testing.assert_close(p, q, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize(
    "kind,extractor",
    [("box", "pointnet"), ("box", "sparseconv"), ("dict", "pointnet"), ("dict", "sparseconv")],
)
def test_sac_smoke_run(kind, extractor):
    policy_kwargs = dict(net_arch=[32, 32], **extractor_kwargs(kind, extractor))
    model = SAC("PointCloudPolicy", make_env(kind), policy_kwargs=policy_kwargs, **TINY)
    model.learn(total_timesteps=64)
    assert model.logger.name_to_value["train/n_updates"] > 0
    if extractor == "sparseconv":
        visual = model.actor.features_extractor
        visual = getattr(visual, "visual", visual)
        assert isinstance(visual, SparseConvExtractor)


def test_sac_smoke_run_image():
    """A smoke run on images: 16 updates happen and move the critic (learning is not measured here)."""
    model = SAC("PointCloudPolicy", make_env("image"), policy_kwargs=dict(net_arch=[32]), **TINY)
    before = {k: v.clone() for k, v in model.critic.named_parameters()}
    model.learn(total_timesteps=32)
    assert model.logger.name_to_value["train/n_updates"] == 16
    assert all(not th.equal(v, before[k]) for k, v in model.critic.named_parameters() if "qf" in k)


def test_sac_save_load_fresh_process(tmp_path):
    models = {}
    for kind in ("box", "dict"):
        models[kind] = SAC("PointCloudPolicy", make_env(kind), policy_kwargs=dict(net_arch=[16]), **TINY)
        models[kind].learn(total_timesteps=24)
    check_fresh_process_load(models, tmp_path, "stable_baselines3", "SAC")
