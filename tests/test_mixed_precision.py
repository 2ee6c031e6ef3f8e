"""bf16 mixed precision of the encoders: fp32 master weights and outputs, close to fp32, clear errors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from envs import TINY, RandomCloudEnv, RandomImageEnv, make_env, projection_loss
from gymnasium import spaces
from stable_baselines3 import SAC

from sb3_pointcloud.common import precision
from sb3_pointcloud.common.torch_layers import DrQCNNExtractor, PointNetExtractor, SparseConvExtractor
from sb3_pointcloud.drq import DrQ
from sb3_pointcloud.pointcloud.layout import PointCloudBox, PointCloudLayout

SPACE = PointCloudBox(PointCloudLayout(("x", "y", "z", "r", "g", "b"), 64), low=-2, high=2)


def cloud(b: int = 4) -> th.Tensor:
    return th.rand(b, 64, 6, generator=th.Generator().manual_seed(0)) * 2 - 1


@pytest.mark.parametrize("fused_pool", [True, False])
def test_pointnet_bf16_is_close_to_fp32_with_fp32_weights_and_outputs(fused_pool):
    th.manual_seed(0)
    fp32 = PointNetExtractor(SPACE, fused_pool=fused_pool)
    bf16 = PointNetExtractor(SPACE, fused_pool=fused_pool, mixed_precision="bf16")
    bf16.load_state_dict(fp32.state_dict())
    x = cloud()
    out32, out16 = fp32(x), bf16(x)
    assert out16.dtype == th.float32 and all(p.dtype == th.float32 for p in bf16.parameters())
    assert not th.equal(out32, out16)  # it did run in bf16
    th.testing.assert_close(out16, out32, atol=0.1, rtol=0.05)  # LayerNorm'd features: O(1) values
    projection_loss(out16).backward()
    assert all(
        p.grad is not None and p.grad.dtype == th.float32 and p.grad.abs().sum() > 0
        for p in bf16.parameters()
    )


def test_fused_pool_matches_reference_in_bf16_too():
    th.manual_seed(1)
    fused = PointNetExtractor(SPACE, mixed_precision="bf16")
    reference = PointNetExtractor(SPACE, fused_pool=False, mixed_precision="bf16")
    reference.load_state_dict(fused.state_dict())
    x = cloud()
    th.testing.assert_close(fused(x), reference(x), atol=0.05, rtol=0.05)
    with th.no_grad():
        th.testing.assert_close(fused(x), reference(x), atol=0.05, rtol=0.05)


def test_cnn_bf16_and_drq_on_images():
    image = spaces.Box(0, 255, (3, 40, 40), np.uint8)
    out = DrQCNNExtractor(image, mixed_precision="bf16")(th.rand(2, 3, 40, 40))
    assert out.dtype == th.float32 and out.shape == (2, 50)
    model = DrQ(
        "CnnPolicy", RandomImageEnv(), policy_kwargs=dict(net_arch=[16], mixed_precision="bf16"), **TINY
    )
    model.learn(total_timesteps=24)


@pytest.mark.parametrize("algo", [SAC, DrQ])
@pytest.mark.parametrize("kind", ["box", "dict"])
def test_policies_smoke_run_and_reload_in_bf16(algo, kind, tmp_path):
    model = algo(
        "PointCloudPolicy", make_env(kind), policy_kwargs=dict(net_arch=[16], mixed_precision="bf16"), **TINY
    )
    encoder = model.actor.features_extractor
    visual = getattr(encoder, "visual", encoder)
    assert visual.mixed_precision == "bf16"
    model.learn(total_timesteps=32)
    model.save(tmp_path / "m.zip")
    loaded = algo.load(tmp_path / "m.zip", device="cpu")
    assert (
        getattr(loaded.actor.features_extractor, "visual", loaded.actor.features_extractor).mixed_precision
        == "bf16"
    )
    obs = model.observation_space.sample()
    assert (model.predict(obs, deterministic=True)[0] == loaded.predict(obs, deterministic=True)[0]).all()


def test_unsupported_mixed_precision_is_refused():
    with pytest.raises(ValueError, match="mixed_precision must be"):
        PointNetExtractor(SPACE, mixed_precision="fp8")
    with pytest.raises(ValueError, match="needs backend='torch'"):
        SparseConvExtractor(SPACE, backend="spconv", mixed_precision="bf16")
    with pytest.raises(ValueError, match="needs an extractor that supports it"):
        DrQ("MlpPolicy", gym.make("Pendulum-v1"), policy_kwargs=dict(mixed_precision="bf16"), **TINY)


def test_auto_precision_is_bf16_for_pointnet_on_a_cpu_with_bf16_units(monkeypatch, tmp_path):
    model = DrQ("PointCloudPolicy", make_env("box"), policy_kwargs=dict(net_arch=[16]), **TINY)
    assert model.policy.mixed_precision == "auto"
    encoder = model.critic.features_extractor
    assert encoder.requested_precision == "auto"
    units, compiler = precision.cpu_has_bf16_units(), precision.have_cpp_compiler()
    expected = ("bf16", compiler) if units else (None, False)
    assert (encoder.mixed_precision, encoder.compile_passes) == expected
    model.learn(total_timesteps=32)
    # the choice is made per batch device: fp32 on GPUs and on CPUs without the units
    assert precision.resolve_auto_precision(th.device("cuda")) == (None, False)
    monkeypatch.setattr(precision, "cpu_has_bf16_units", lambda: False)
    encoder(th.as_tensor(model.observation_space.sample()[None]))
    assert (encoder.mixed_precision, encoder.compile_passes) == (None, False)
    model.save(tmp_path / "m.zip")
    loaded = DrQ.load(tmp_path / "m.zip", device="cpu")
    assert loaded.critic.features_extractor.requested_precision == "auto"


def test_auto_precision_is_bf16_for_the_drq_cnn_on_a_cpu_with_bf16_units(monkeypatch, tmp_path):
    model = DrQ("CnnPolicy", RandomImageEnv(), policy_kwargs=dict(net_arch=[16]), **TINY)
    encoder = model.critic.features_extractor
    assert isinstance(encoder, DrQCNNExtractor) and encoder.requested_precision == "auto"
    model.learn(total_timesteps=8)
    obs = th.as_tensor(model.observation_space.sample()[None]).float()
    encoder(obs)
    assert encoder.mixed_precision == ("bf16" if precision.cpu_has_bf16_units() else None)
    for units, expected in ((True, "bf16"), (False, None)):  # chosen per batch, by the CPU's units
        monkeypatch.setattr(precision, "cpu_has_bf16_units", lambda units=units: units)
        assert encoder(obs).dtype == th.float32 and encoder.mixed_precision == expected
    model.save(tmp_path / "cnn.zip")
    assert (
        DrQ.load(tmp_path / "cnn.zip", device="cpu").critic.features_extractor.requested_precision == "auto"
    )


def test_auto_precision_reaches_late_fusion_frame_encoder(monkeypatch):
    """Late fusion's per-frame PointNet gets ``"auto"`` (bf16 on a CPU with bf16 units); motion features do
    not (no bf16 learning run of them)."""
    env = RandomCloudEnv(frame_stack=2, n_points=16)
    kwargs = dict(features_extractor_class="pointnet_late", net_arch=[16])
    model = DrQ("PointCloudPolicy", env, policy_kwargs=kwargs, **TINY)
    frame_encoder = model.critic.features_extractor.frame_encoder
    assert frame_encoder.requested_precision == "auto"
    model.learn(total_timesteps=8)
    obs = th.as_tensor(model.observation_space.sample()[None]).float()
    for units, expected in ((True, "bf16"), (False, None)):
        monkeypatch.setattr(precision, "cpu_has_bf16_units", lambda units=units: units)
        assert model.critic.features_extractor(obs).dtype == th.float32
        assert frame_encoder.mixed_precision == expected
    motion_kwargs = dict(features_extractor_class="pointnet_motion", net_arch=[16])
    motion = DrQ("PointCloudPolicy", env, policy_kwargs=motion_kwargs, **TINY)
    assert motion.critic.features_extractor.encoder.mixed_precision is None


def test_auto_precision_leaves_other_extractors_and_explicit_choices_alone():
    sparse_kwargs = dict(features_extractor_class="sparseconv", net_arch=[16])
    sparse = DrQ("PointCloudPolicy", make_env("box"), policy_kwargs=sparse_kwargs, **TINY)
    assert sparse.critic.features_extractor.mixed_precision is None  # bf16 parity not measured there
    for policy_kwargs in (
        dict(mixed_precision=None),
        dict(features_extractor_kwargs=dict(mixed_precision=None)),
    ):
        image = DrQ("CnnPolicy", RandomImageEnv(), policy_kwargs=dict(net_arch=[16], **policy_kwargs), **TINY)
        image.learn(total_timesteps=24)  # past learning_starts: a DrQ update in fp32
        assert image.critic.features_extractor.mixed_precision is None
    for policy_kwargs in (
        dict(mixed_precision=None),
        dict(features_extractor_kwargs=dict(mixed_precision=None)),
    ):
        fp32 = DrQ("PointCloudPolicy", make_env("box"), policy_kwargs=policy_kwargs, **TINY)
        assert fp32.critic.features_extractor.mixed_precision is None
        assert fp32.critic.features_extractor.compile_passes is False
    eager = PointNetExtractor(SPACE, mixed_precision="auto", compile_passes=False)
    assert eager.compile_passes is False
    with pytest.raises(ValueError, match="mixed_precision must be"):
        SparseConvExtractor(SPACE, mixed_precision="auto")
