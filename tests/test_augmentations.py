"""Augmentations: one draw per sample (shared by its points and frames), different across the batch."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_pointcloud.common.augmentations import (
    Augmentation,
    ColorJitter,
    PointDropout,
    PointJitter,
    RandomShift2D,
    RandomShift3D,
    RandomZRotation,
    default_augmentations,
    make_augmentation,
)
from sb3_pointcloud.pointcloud.layout import PointCloudBox, PointCloudLayout

SPACE = PointCloudBox(PointCloudLayout(("x", "y", "z", "r", "g", "b"), 16, 2))
IMAGE = spaces.Box(0, 255, (6, 12, 10), np.uint8)


def clouds(b: int = 4, seed: int = 0) -> th.Tensor:
    g = th.Generator().manual_seed(seed)
    x = th.rand(b, *SPACE.shape, generator=g)
    x[..., :3] = x[..., :3] * 2 - 1
    x[..., 6:] = th.repeat_interleave(th.eye(2), 16, dim=0)  # frame ids
    return x


def test_shift_same_within_sample_different_across_batch():
    x = clouds()
    y = RandomShift3D(SPACE)(x)
    delta = y[..., :3] - x[..., :3]
    th.testing.assert_close(delta, delta[:, :1].expand_as(delta))  # all points and frames of a sample
    assert (delta[:, 0].abs() <= 0.15).all()
    assert not th.allclose(delta[0, 0], delta[1, 0])
    assert th.equal(y[..., 3:], x[..., 3:])


def test_rotation_about_z():
    x = clouds()
    y = RandomZRotation(SPACE, c=0.15)(x)
    angle = th.atan2(y[..., 1], y[..., 0]) - th.atan2(x[..., 1], x[..., 0])
    angle = (angle + th.pi) % (2 * th.pi) - th.pi
    th.testing.assert_close(angle, angle[:, :1].expand_as(angle), atol=1e-5, rtol=0)
    assert (angle.abs() <= 0.15 + 1e-5).all() and not th.allclose(angle[0, 0], angle[1, 0])
    th.testing.assert_close(th.linalg.norm(y[..., :2], dim=-1), th.linalg.norm(x[..., :2], dim=-1))
    assert th.equal(y[..., 2:], x[..., 2:])


def test_jitter_per_point():
    x = clouds()
    noise = PointJitter(SPACE, sigma=0.01)(x)[..., :3] - x[..., :3]
    assert (noise.abs() <= 0.01 + 1e-6).all() and (noise < 0).any() and (noise > 0).any()
    assert not th.allclose(noise[0, 0], noise[0, 1])
    # symmetric (the paper's code): the cloud is not moved on average (one-sided would move it 5 mm)
    many = PointJitter(SPACE, sigma=0.01)(th.zeros(64, 256, 6))[..., :3]
    assert many.mean().abs() < 2e-4


def test_color_jitter():
    x = clouds()
    y = ColorJitter(SPACE)(x)
    assert th.equal(y[..., :3], x[..., :3]) and th.equal(y[..., 6:], x[..., 6:])
    assert (y[..., 3:6] >= 0).all() and (y[..., 3:6] <= 1).all() and not th.allclose(y, x)
    # the same point colour in two frames of one sample is mapped identically
    x2 = x.clone()
    x2[:, 16:, 3:6] = x2[:, :16, 3:6]
    y2 = ColorJitter(SPACE, contrast=0.0)(x2)
    th.testing.assert_close(y2[:, 16:, 3:6], y2[:, :16, 3:6])
    # no rgb channels: a no-op
    xyz_space = PointCloudBox(PointCloudLayout(("x", "y", "z"), 8))
    z = th.rand(2, 8, 3)
    assert th.equal(ColorJitter(xyz_space)(z), z)


def test_hue_roundtrip():
    from sb3_pointcloud.common.augmentations import _hsv_to_rgb, _rgb_to_hsv

    rgb = th.rand(50, 3)
    th.testing.assert_close(_hsv_to_rgb(_rgb_to_hsv(rgb)), rgb, atol=1e-5, rtol=0)


def test_dropout_keeps_shape_and_repeats_existing_points():
    x = clouds()
    y = PointDropout(SPACE, p=0.25)(x)
    assert y.shape == x.shape
    for b in range(x.shape[0]):
        for f in range(2):  # per frame: only points of that frame, 25% of them gone
            xs, ys = x[b, f * 16 : (f + 1) * 16], y[b, f * 16 : (f + 1) * 16]
            match = (ys[:, None] == xs[None]).all(-1)
            assert match.any(1).all()  # every output point is an input point of the same frame
            assert match.any(0).sum() == 12


@pytest.mark.parametrize("name", ["shift", "rotate", "jitter", "color", "dropout"])
def test_seeded_determinism_and_generator(name):
    x = clouds()
    aug = make_augmentation(name, SPACE)
    th.manual_seed(3)
    a = aug(x)
    th.manual_seed(3)
    assert th.equal(a, aug(x))
    gen_aug = make_augmentation(name, SPACE, generator=th.Generator().manual_seed(5))
    b = gen_aug(x)
    gen_aug2 = make_augmentation(name, SPACE, generator=th.Generator().manual_seed(5))
    assert th.equal(b, gen_aug2(x)) and not th.equal(b, x)


def test_dict_obs_only_points_change():
    space = spaces.Dict({"points": SPACE, "state": spaces.Box(-1, 1, (3,))})
    obs = {"points": clouds(), "state": th.rand(4, 3)}
    out = make_augmentation(["shift", "rotate"], space)(obs)
    assert out["state"] is obs["state"] and not th.equal(out["points"], obs["points"])


def test_shift2d():
    img = th.randint(0, 256, (5, *IMAGE.shape), dtype=th.uint8)
    th.manual_seed(0)
    out = RandomShift2D(IMAGE, pad=4)(img)
    assert out.shape == img.shape and out.is_floating_point()
    padded = th.nn.functional.pad(img.float(), (4, 4, 4, 4), mode="replicate")
    shifts = []
    for b in range(5):  # each sample is one integer crop of its padded image, shared by all channels
        found = [
            (i, j)
            for i in range(9)
            for j in range(9)
            if th.equal(padded[b, :, i : i + 12, j : j + 10], out[b])
        ]
        assert found
        shifts.append(found[0])
    assert len(set(shifts)) > 1
    dict_space = spaces.Dict({"rgb": IMAGE, "state": spaces.Box(-1, 1, (3,))})
    obs = {"rgb": img, "state": th.rand(5, 3)}
    assert make_augmentation("default", dict_space)(obs)["rgb"].shape == img.shape


def test_factory():
    assert default_augmentations(SPACE) == ["shift"]  # the paper shifts *or* rotates
    assert [type(a) for a in make_augmentation("default", SPACE).augmentations] == [RandomShift3D]
    assert [type(a) for a in make_augmentation("rotate", SPACE).augmentations] == [RandomZRotation]
    assert default_augmentations(IMAGE) == ["shift2d"]
    assert default_augmentations(spaces.Box(-1, 1, (4,))) == []
    assert default_augmentations(spaces.Dict({"state": spaces.Box(-1, 1, (4,))})) == []
    aug = make_augmentation("shift+rotate", SPACE)
    assert [type(a) for a in aug.augmentations] == [RandomShift3D, RandomZRotation]
    aug = make_augmentation({"shift": {"c": 0.5}, "dropout": {"p": 0.1}}, SPACE)
    assert aug.augmentations[0].c == 0.5 and aug.augmentations[1].p == 0.1
    assert len(make_augmentation(None)) == 0 and len(make_augmentation([])) == 0
    assert isinstance(make_augmentation(RandomShift3D()), Augmentation)
    with pytest.raises(ValueError, match="Unknown augmentation"):
        make_augmentation("mixup", SPACE)


@pytest.mark.parametrize("dict_obs", [False, True])
def test_augmented_replay_buffer_with_sac(dict_obs):
    from envs import TINY, RandomCloudEnv
    from stable_baselines3 import SAC

    from sb3_pointcloud.common.augmentations import AugmentedDictReplayBuffer, AugmentedReplayBuffer
    from sb3_pointcloud.common.policies import PointCloudPolicy

    buffer_class = AugmentedDictReplayBuffer if dict_obs else AugmentedReplayBuffer
    model = SAC(
        PointCloudPolicy,
        RandomCloudEnv(dict_obs=dict_obs),
        replay_buffer_class=buffer_class,
        replay_buffer_kwargs=dict(augmentations=["shift"]),
        policy_kwargs=dict(net_arch=[16]),
        **TINY,
    )
    model.learn(total_timesteps=24)
    buffer = model.replay_buffer
    th.manual_seed(0)
    data = buffer.sample(4)
    points = data.observations["points"] if dict_obs else data.observations
    stored = buffer.observations["points"] if dict_obs else buffer.observations
    # find each sample's stored cloud by its colours (untouched by the shift)
    idx = [int(np.abs(stored[:24, 0, :, 3:] - p[:, 3:].numpy()).sum((1, 2)).argmin()) for p in points]
    raw = th.as_tensor(stored[idx, 0])
    th.testing.assert_close(points[:, :, 3:], raw[:, :, 3:])
    delta = points[:, :, :3] - raw[:, :, :3]  # a per-sample shift, colours untouched
    th.testing.assert_close(delta, delta[:, :1].expand_as(delta))
    assert (delta.abs() <= 0.15 + 1e-6).all() and not th.allclose(delta, th.zeros_like(delta))
