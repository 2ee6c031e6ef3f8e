"""Features extractors: shapes, invariances and errors."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch as th
from envs import projection_loss
from gymnasium import spaces
from stable_baselines3.common.torch_layers import FlattenExtractor

from sb3_pointcloud.common.extractors import (
    PointCloudDictExtractor,
    default_extractor_class,
    get_extractor_class,
)
from sb3_pointcloud.common.torch_layers import DrQCNNExtractor, PointNetExtractor, SparseConvExtractor
from sb3_pointcloud.pointcloud.layout import PointCloudBox, PointCloudLayout

CLOUD = PointCloudBox(PointCloudLayout(("x", "y", "z", "r", "g", "b"), 32, 2))
PLAIN_CLOUD = spaces.Box(-np.inf, np.inf, (24, 6), np.float32)
IMAGE = spaces.Box(0, 255, (9, 40, 40), np.uint8)
STATE = spaces.Box(-1, 1, (5,), np.float32)

SMALL_SPARSE = dict(voxel_size=0.25, point_mlp_dims=(16, 16), conv_dims=(8, 16, 16))


def cloud_batch(space: spaces.Box, b: int = 3, seed: int = 0) -> th.Tensor:
    g = th.Generator().manual_seed(seed)
    return th.rand(b, *space.shape, generator=g) * 2 - 1


@pytest.mark.parametrize("space", [CLOUD, PLAIN_CLOUD])
@pytest.mark.parametrize("cls,kwargs", [(PointNetExtractor, {}), (SparseConvExtractor, SMALL_SPARSE)])
def test_cloud_extractor_shapes(space, cls, kwargs):
    th.manual_seed(0)
    ext = cls(space, features_dim=20, **kwargs)
    out = ext(cloud_batch(space))
    assert out.shape == (3, 20) and out.dtype == th.float32 and ext.features_dim == 20
    assert th.isfinite(out).all()


def test_cnn_shapes():
    ext = DrQCNNExtractor(IMAGE, features_dim=50)
    out = ext(th.rand(2, *IMAGE.shape))
    assert out.shape == (2, 50) and out.dtype == th.float32
    rgbd = spaces.Box(0, 255, (4, 84, 84), np.uint8)
    assert DrQCNNExtractor(rgbd).head[0].in_features == 32 * 35 * 35  # DrQ's 84x84 encoder


def test_the_cnn_runs_channels_last_on_cpu_with_the_numbers_and_gradients_of_the_plain_convs():
    """The channels-last path against the module chain in float64 (exact to fp32 rounding). Not against the
    chain in fp32: on an AVX2 EPYC, oneDNN's NCHW fp32 weight gradient of the first conv is 0.35% off the
    float64 one (max 0.013 of 3.8; with oneDNN disabled, or channels-last, 1e-5)."""
    th.manual_seed(0)
    ext = DrQCNNExtractor(spaces.Box(0, 255, (9, 84, 84), np.uint8), features_dim=50)
    images = th.rand(3, 9, 84, 84)
    fast = ext(images)
    (fast_grads,) = th.autograd.grad(fast.square().sum(), ext.convs[0].weight)
    exact_ext = copy.deepcopy(ext).double()
    exact = exact_ext.head(exact_ext.convs(images.double()))  # the module chain, NCHW, float64
    (exact_grads,) = th.autograd.grad(exact.square().sum(), exact_ext.convs[0].weight)
    th.testing.assert_close(fast.double(), exact, rtol=1e-5, atol=1e-5)
    th.testing.assert_close(fast_grads.double(), exact_grads, rtol=1e-4, atol=1e-4)
    assert ext.convs[0].weight.is_contiguous()  # the parameters keep their layout


@pytest.mark.parametrize(
    "visual,visual_cls,kwargs",
    [(CLOUD, None, {}), (CLOUD, "sparseconv", SMALL_SPARSE), (IMAGE, None, {})],
)
def test_dict_extractor(visual, visual_cls, kwargs):
    th.manual_seed(0)
    key = "points" if visual is CLOUD else "rgb"
    space = spaces.Dict({key: visual, "state": STATE})
    ext = PointCloudDictExtractor(
        space, visual_extractor_class=visual_cls, features_dim=16, visual_extractor_kwargs=kwargs
    )
    assert ext.key == key and ext.features_dim == 16 + 5
    vis = cloud_batch(CLOUD) if visual is CLOUD else th.rand(3, *IMAGE.shape)
    state = th.rand(3, 5)
    out = ext({key: vis, "state": state})
    assert out.shape == (3, 21) and out.dtype == th.float32
    assert th.equal(out[:, 16:], state)  # proprioception is concatenated as is
    expected_cls = {
        None: PointNetExtractor if visual is CLOUD else DrQCNNExtractor,
        "sparseconv": SparseConvExtractor,
    }
    assert isinstance(ext.visual, expected_cls[visual_cls])


def test_default_extractor_class():
    assert default_extractor_class(CLOUD) is PointNetExtractor
    assert default_extractor_class(IMAGE) is DrQCNNExtractor
    assert default_extractor_class(spaces.Dict({"points": CLOUD, "state": STATE})) is PointCloudDictExtractor
    assert default_extractor_class(STATE) is FlattenExtractor
    assert get_extractor_class("SparseConv") is SparseConvExtractor
    with pytest.raises(ValueError, match="Unknown extractor"):
        get_extractor_class("transformer")


def test_fused_pool_matches_reference():
    """The fused last layer + max-pool gives the numbers and gradients of the plain per-point MLP + amax."""
    th.manual_seed(0)
    fused = PointNetExtractor(CLOUD, mlp_dims=(8, 16, 32)).double()
    ref = PointNetExtractor(CLOUD, mlp_dims=(8, 16, 32), fused_pool=False).double()
    ref.load_state_dict(fused.state_dict())
    x = cloud_batch(CLOUD).double()
    out_f, out_r = fused(x), ref(x)
    th.testing.assert_close(out_f, out_r)
    projection_loss(out_f).backward()
    projection_loss(out_r).backward()
    for (name, p), q in zip(fused.named_parameters(), ref.parameters(), strict=True):
        th.testing.assert_close(p.grad, q.grad, msg=name)
    with th.no_grad():  # chunked inference path
        th.testing.assert_close(fused(x), out_r.detach())


def test_fused_pool_gradient_is_sparse():
    """Exactly the winning points of the (sample, channel) pairs receive gradient, as for max-pooling: every
    sample has some, and the touched points are the winners (an empty set, no gradient at all, fails)."""
    th.manual_seed(0)
    ext = PointNetExtractor(CLOUD, mlp_dims=(8, 16, 32)).double()
    x = cloud_batch(CLOUD).double().requires_grad_(True)
    # a random projection of the features: their plain sum has no gradient (the head's LayerNorm output sums
    # to a constant), with which this test once passed on an empty set of touched points
    projection = th.randn(ext.features_dim, dtype=th.float64, generator=th.Generator().manual_seed(1))
    (ext(x) * projection).sum().backward()
    winners = ext.argmax_points(x)
    touched = x.grad.abs().sum(-1) > 0
    for b in range(x.shape[0]):
        touched_points = set(th.nonzero(touched[b]).flatten().tolist())
        assert touched_points, f"sample {b} got no gradient"
        assert touched_points == set(winners[b].tolist())


def test_pointnet_permutation_invariance():
    th.manual_seed(0)
    ext = PointNetExtractor(CLOUD)
    x = cloud_batch(CLOUD)
    perm = th.randperm(x.shape[1])
    th.testing.assert_close(ext(x), ext(x[:, perm]))


@pytest.mark.parametrize(
    "cls,kwargs",
    [
        (PointNetExtractor, {}),
        (SparseConvExtractor, SMALL_SPARSE),
        (SparseConvExtractor, {**SMALL_SPARSE, "voxel_pool": "mean"}),
    ],
)
def test_padding_invariance(cls, kwargs):
    """A cloud padded by repeating some of its points gives the same features as the cloud itself."""
    th.manual_seed(0)
    n, pad = 20, 12
    small = spaces.Box(-np.inf, np.inf, (n, 6), np.float32)
    ext = cls(small, **kwargs)
    x = cloud_batch(small, b=2)
    repeats = th.randint(0, n, (2, pad))
    padded = th.cat([x, th.gather(x, 1, repeats[..., None].expand(2, pad, 6))], dim=1)
    ext.eval()
    th.testing.assert_close(ext(x), ext(padded))  # extractors are agnostic to N


def test_sparse_conv_permutation_invariance():
    th.manual_seed(0)
    ext = SparseConvExtractor(CLOUD, **SMALL_SPARSE)
    x = cloud_batch(CLOUD)
    th.testing.assert_close(ext(x), ext(x[:, th.randperm(x.shape[1])]))


def test_voxel_mean_is_over_distinct_points():
    """voxel_pool="mean" (the paper's code) averages the distinct points of a voxel: repeats do not pull it,
    while a plain mean over all points would be."""
    from sb3_pointcloud.common.torch_layers import distinct_point_weights

    th.manual_seed(0)
    space = spaces.Box(-np.inf, np.inf, (5, 3), np.float32)
    ext = SparseConvExtractor(space, voxel_size=10.0, point_mlp_dims=(4,), conv_dims=(4,), voxel_pool="mean")
    x = th.rand(1, 4, 3)  # one voxel
    padded = th.cat([x, x[:, :1]], dim=1)  # the first point twice
    th.testing.assert_close(distinct_point_weights(padded), th.tensor([[0.5, 1, 1, 1, 0.5]]))
    _, pooled = ext.voxelize(padded)
    th.testing.assert_close(pooled, ext.point_mlp(x).mean(dim=1))
    assert not th.allclose(pooled, ext.point_mlp(padded).mean(dim=1))
    # the same point in two samples is not a repeat
    th.testing.assert_close(distinct_point_weights(th.cat([x, x])), th.ones(2, 4))
    with pytest.raises(ValueError, match="voxel_pool"):
        SparseConvExtractor(space, voxel_pool="sum")


def test_voxel_pool_mean_gets_gradients_and_differs_from_max():
    th.manual_seed(0)
    x = cloud_batch(CLOUD)
    mean = SparseConvExtractor(CLOUD, **SMALL_SPARSE, voxel_pool="mean")
    maxed = SparseConvExtractor(CLOUD, **SMALL_SPARSE)
    maxed.load_state_dict(mean.state_dict())
    assert not th.allclose(mean(x), maxed(x))
    th.testing.assert_close(mean(x), mean(x[:, th.randperm(x.shape[1])]))
    projection_loss(mean(x)).backward()
    assert all(p.grad is not None and th.isfinite(p.grad).all() for p in mean.parameters())


def test_sparse_conv_samples_independent():
    """Voxels of different samples never interact (the batch index is folded into the voxel key)."""
    th.manual_seed(0)
    ext = SparseConvExtractor(CLOUD, **SMALL_SPARSE)
    x = cloud_batch(CLOUD)
    th.testing.assert_close(ext(x)[1:2], ext(x[1:2]))


def test_sparse_conv_gradients():
    th.manual_seed(0)
    ext = SparseConvExtractor(CLOUD, **SMALL_SPARSE)
    projection_loss(ext(cloud_batch(CLOUD))).backward()
    for name, p in ext.named_parameters():
        assert p.grad is not None and th.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name


def test_spconv_backend_error():
    from sb3_pointcloud.common.sparse_conv import spconv_available

    if spconv_available():
        pytest.skip("spconv is installed")
    with pytest.raises(ImportError, match="spconv"):
        SparseConvExtractor(CLOUD, backend="spconv")
    with pytest.raises(ValueError, match="backend"):
        SparseConvExtractor(CLOUD, backend="minkowski")


@pytest.mark.parametrize("cls", [PointNetExtractor, SparseConvExtractor])
def test_cloud_extractor_rejects_other_spaces(cls):
    with pytest.raises(ValueError, match="image"):
        cls(IMAGE)
    with pytest.raises(ValueError, match="Dict"):
        cls(spaces.Dict({"points": CLOUD}))
    with pytest.raises(ValueError, match="point-cloud"):
        cls(STATE)


def test_cnn_rejects_other_spaces():
    with pytest.raises(ValueError, match="image"):
        DrQCNNExtractor(CLOUD)
    with pytest.raises(ValueError, match="uint8"):
        DrQCNNExtractor(spaces.Box(-1, 1, (3, 40, 40), np.float32))
    with pytest.raises(ValueError, match="Dict"):
        PointCloudDictExtractor(CLOUD)
    with pytest.raises(ValueError, match="No point-cloud"):
        PointCloudDictExtractor(spaces.Dict({"state": STATE}))


def test_fused_pool_differentiable_pass_has_bucketed_rows():
    """The distinct winners are padded to a multiple of WINNER_ROWS_BUCKET rows (GEMM shapes repeat across
    batches, so oneDNN reuses its kernels); that the padded pass keeps the reference's outputs and gradients
    is test_fused_pool_matches_reference's check."""
    from sb3_pointcloud.common.torch_layers import WINNER_ROWS_BUCKET, pad_rows_to_bucket

    index = th.tensor([3, 1, 4])
    padded = pad_rows_to_bucket(index, bucket=8)
    assert padded.tolist() == [3, 1, 4, 4, 4, 4, 4, 4]
    assert pad_rows_to_bucket(th.arange(8), bucket=8).tolist() == list(range(8))
    assert pad_rows_to_bucket(th.arange(0), bucket=8).tolist() == []
    th.manual_seed(0)
    ext = PointNetExtractor(CLOUD, mlp_dims=(8, 16, 32)).double()
    rows = []
    ext.point_mlp[0].register_forward_hook(lambda m, inp, out: rows.append(inp[0].shape[0]))
    x = cloud_batch(CLOUD).double().requires_grad_(True)
    projection_loss(ext(x)).backward()
    assert rows and rows[-1] % WINNER_ROWS_BUCKET == 0
