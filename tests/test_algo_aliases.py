"""``"PointCloudPolicy"`` on every SB3 algorithm (and sb3-contrib's): default extractors, tiny learning
runs, and save / load bit-identical in a fresh process."""

from __future__ import annotations

import pytest
import torch as th
from envs import check_fresh_process_load, make_env
from sb3_contrib import TQC, TRPO, CrossQ
from stable_baselines3 import A2C, DDPG, PPO, SAC, TD3

from sb3_pointcloud.common.algo_policies import PointCloudActorCriticPolicy, PointCloudTD3Policy
from sb3_pointcloud.common.contrib_policies import PointCloudCrossQPolicy, PointCloudTQCPolicy
from sb3_pointcloud.common.extractors import PointCloudDictExtractor
from sb3_pointcloud.common.torch_layers import DrQCNNExtractor, PointNetExtractor, SparseConvExtractor
from sb3_pointcloud.policy_aliases import point_cloud_policies, register_policy_aliases

register_policy_aliases()

ON_POLICY = dict(n_steps=16, batch_size=8, n_epochs=1)
OFF_POLICY = dict(learning_starts=16, batch_size=8, buffer_size=100)
#: algorithm, its tiny settings, the policy the alias names
ALGOS = {
    "PPO": (PPO, ON_POLICY, PointCloudActorCriticPolicy),
    "A2C": (A2C, dict(n_steps=8), PointCloudActorCriticPolicy),
    "TRPO": (
        TRPO,
        dict(n_steps=16, batch_size=8, n_critic_updates=1, cg_max_steps=2),
        PointCloudActorCriticPolicy,
    ),
    "TD3": (TD3, OFF_POLICY, PointCloudTD3Policy),
    "DDPG": (DDPG, OFF_POLICY, PointCloudTD3Policy),
    "TQC": (TQC, OFF_POLICY, PointCloudTQCPolicy),
    "CrossQ": (CrossQ, OFF_POLICY, PointCloudCrossQPolicy),
}
NET = dict(net_arch=[16])


#: (algorithm, space kind) pairs that must work: sb3-contrib's CrossQ takes Box observations only (its
#: refusal of Dict spaces is tested on its own)
SUPPORTED = [(name, kind) for name in ALGOS for kind in ("box", "dict") if (name, kind) != ("CrossQ", "dict")]
EXTRACTORS = {"box": PointNetExtractor, "dict": PointCloudDictExtractor, "image": DrQCNNExtractor}


def make(name: str, kind: str, **policy_kwargs):
    algo, settings, _ = ALGOS[name]
    return algo(
        "PointCloudPolicy", make_env(kind), policy_kwargs={**NET, **policy_kwargs}, seed=0, **settings
    )


def extractor_of(model) -> th.nn.Module:
    policy = model.policy
    return getattr(policy, "features_extractor", None) or policy.actor.features_extractor


def test_crossq_refuses_dict_observations():
    with pytest.raises(ValueError, match="CrossQ does not support Dict observations"):
        CrossQ("PointCloudPolicy", make_env("dict"), **OFF_POLICY)


def test_every_algorithm_has_the_alias():
    policies = point_cloud_policies()
    for algo, _, policy in ALGOS.values():
        assert algo.policy_aliases["PointCloudPolicy"] is policy is policies[algo]
    assert "policy_aliases" in vars(DDPG)  # its own dict: registering on DDPG does not write into TD3's
    assert "PointCloudPolicy" in SAC.policy_aliases and "MlpPolicy" in PPO.policy_aliases  # stock ones kept


# images: one algorithm is enough (every class resolves the extractor through the same mixin)
@pytest.mark.parametrize("name,kind", [*SUPPORTED, ("PPO", "image")])
def test_default_extractor_per_space(name, kind):
    assert isinstance(extractor_of(make(name, kind)), EXTRACTORS[kind])


def test_extractor_by_name():
    model = make(
        "PPO",
        "box",
        features_extractor_class="sparseconv",
        features_extractor_kwargs=dict(voxel_size=0.25, point_mlp_dims=(8, 8), conv_dims=(8, 8, 8)),
    )
    assert isinstance(extractor_of(model), SparseConvExtractor)


@pytest.mark.parametrize("name,kind", SUPPORTED)
def test_smoke_run_updates_the_parameters(name, kind):
    """A smoke run: an optimizer step moved a trainable parameter. Buffers do not count (CrossQ's
    BatchRenorm statistics change in a forward pass alone, without any optimizer step)."""
    model = make(name, kind)
    before = {k: v.detach().clone() for k, v in model.policy.named_parameters()}
    model.learn(total_timesteps=32)
    after = dict(model.policy.named_parameters())
    assert any(not th.equal(v, after[k]) for k, v in before.items())


@pytest.mark.parametrize("name", list(ALGOS))
def test_save_load_in_a_fresh_process(name, tmp_path):
    models = {}
    for kind in ("box",) if name == "CrossQ" else ("box", "dict"):
        models[kind] = make(name, kind)
        models[kind].learn(total_timesteps=16)
    algo = ALGOS[name][0]
    check_fresh_process_load(models, tmp_path, algo.__module__.rsplit(".", 1)[0], algo.__name__)
    loaded = algo.load(tmp_path / "box.zip", device="cpu")
    assert type(loaded.policy) is ALGOS[name][2]
    for key, value in models["box"].policy.state_dict().items():
        assert th.equal(value, loaded.policy.state_dict()[key]), key
