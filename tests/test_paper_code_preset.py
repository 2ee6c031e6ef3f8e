"""The pieces of the paper code's DMC preset: a per-axis random shift and PointNet without its first
LayerNorm (``dmc-paper-code`` in ``zoo_hyperparams/drq_pc.yml``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from envs import projection_loss
from torch import nn

from sb3_pointcloud.common.augmentations import RandomShift3D, make_augmentation
from sb3_pointcloud.common.torch_layers import PointNetExtractor
from sb3_pointcloud.pointcloud import PointCloudBox, PointCloudLayout

SPACE = PointCloudBox(PointCloudLayout(("x", "y", "z", "r", "g", "b"), 32, 3))


def test_a_per_axis_shift_moves_x_and_height_only_within_their_half_widths():
    shift = make_augmentation({"shift": {"c": [0.04, 0.0, 0.04]}}, SPACE)
    assert [type(a) for a in shift.augmentations] == [RandomShift3D]
    x = th.rand(256, *SPACE.shape)
    moved = shift(x) - x
    assert th.equal(moved[..., 3:], th.zeros_like(moved[..., 3:]))  # colours and frame ids untouched
    assert th.equal(moved[..., 1], th.zeros_like(moved[..., 1]))  # no shift along y
    per_sample = moved[:, 0, :3]
    assert th.allclose(
        moved[..., :3], per_sample[:, None].expand_as(moved[..., :3]), atol=1e-6
    )  # one per cloud
    assert per_sample[:, [0, 2]].abs().max() <= 0.04 + 1e-6 and per_sample[:, [0, 2]].abs().max() > 0.03
    with pytest.raises(ValueError, match="one per axis"):
        RandomShift3D(SPACE, c=[0.1, 0.1])
    with pytest.raises(ValueError, match=">= 0"):
        RandomShift3D(SPACE, c=-0.1)


def test_the_per_axis_shift_with_equal_widths_draws_as_the_scalar_one():
    x = th.rand(8, *SPACE.shape)
    scalar = RandomShift3D(SPACE, c=0.15, generator=th.Generator().manual_seed(3))(x)
    vector = RandomShift3D(SPACE, c=[0.15, 0.15, 0.15], generator=th.Generator().manual_seed(3))(x)
    assert th.allclose(scalar, vector, atol=1e-6)


@pytest.mark.parametrize("fused_pool", [True, False])
def test_pointnet_without_its_first_layer_norm(fused_pool):
    th.manual_seed(0)
    encoder = PointNetExtractor(SPACE, 16, (32, 64, 128), ignore_first_ln=True, fused_pool=fused_pool)
    kinds = [type(m) for m in encoder.point_mlp]
    assert kinds == [nn.Linear, nn.ReLU, nn.Linear, nn.LayerNorm, nn.ReLU]
    default = PointNetExtractor(SPACE, 16, (32, 64, 128))
    assert [type(m) for m in default.point_mlp][:3] == [nn.Linear, nn.LayerNorm, nn.ReLU]
    x = th.as_tensor(np.random.default_rng(0).uniform(-1, 1, (4, *SPACE.shape)), dtype=th.float32)
    reference = encoder.head(encoder.point_features(x).amax(dim=1))
    out = encoder(x)
    assert th.allclose(out, reference, atol=1e-5)
    projection_loss(out).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in encoder.parameters())
