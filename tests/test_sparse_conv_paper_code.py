"""SparseConvExtractor(arch="paper_code"): the released code's strided SparseCNN, through the extractor,
DrQ and save / load (the strided convolution itself: tests/test_sparse_conv.py)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch as th
from envs import TINY, check_fresh_process_load, make_env
from gymnasium import spaces

from sb3_pointcloud.common import sparse_conv as sc
from sb3_pointcloud.common.torch_layers import SparseConvExtractor
from sb3_pointcloud.drq import DrQ

CLOUD = spaces.Box(-np.inf, np.inf, (48, 6), np.float32)
PAPER_CODE = dict(arch="paper_code", voxel_size=0.1)


def clouds(b: int = 3, n: int = 48, seed: int = 0) -> th.Tensor:
    g = th.Generator().manual_seed(seed)
    return th.rand(b, n, 6, generator=g) * 2 - 1


def test_paper_code_builds_the_released_network():
    ext = SparseConvExtractor(CLOUD, features_dim=128, **PAPER_CODE)
    assert ext.voxel_pool == "mean"
    assert [type(m).__name__ for m in ext.point_mlp] == ["Linear", "ReLU", "Linear", "LayerNorm", "ReLU"]
    assert [m.weight.shape for m in ext.point_mlp if isinstance(m, th.nn.Linear)] == [(32, 6), (32, 32)]
    assert [(type(c).__name__, c.weight.shape) for c in ext.convs] == [
        ("StridedConv3d", (64, 32, 64)),
        ("StridedConv3d", (64, 64, 64)),
        ("StridedConv3d", (64, 64, 128)),
    ]
    assert all(c.bias is None for c in ext.convs) and all(n.eps == 1e-6 for n in ext.norms)
    # each layer halves the grid: the active voxels shrink
    _, grid, levels = ext.chunk_grids(clouds(b=2, n=400))[0]
    sizes = [grid.num_voxels, *(g.num_voxels for _, g in levels)]
    assert all(a > b for a, b in itertools.pairwise(sizes)), sizes
    with pytest.raises(ValueError, match="arch must be one of"):
        SparseConvExtractor(CLOUD, arch="paper")
    with pytest.raises(ValueError, match="needs backend='torch'"):
        SparseConvExtractor(CLOUD, arch="paper_code", backend="spconv")


def test_paper_code_is_invariant_to_point_order_and_padding_by_repetition():
    th.manual_seed(0)
    ext = SparseConvExtractor(CLOUD, features_dim=16, **PAPER_CODE).eval()
    x = clouds(b=2, n=30)
    perm = th.randperm(30)
    padded = th.cat([x, x[:, th.randint(0, 30, (18,))]], dim=1)
    with th.no_grad():
        out = ext(x)
        th.testing.assert_close(ext(x[:, perm]), out)
        th.testing.assert_close(ext(padded), out)  # the voxel mean is over distinct points


def test_paper_code_whole_batch_equals_per_sample(monkeypatch):
    """Chunks of one sample give the numbers of one chunk for the whole batch (samples never mix)."""
    th.manual_seed(0)
    ext = SparseConvExtractor(CLOUD, features_dim=16, **PAPER_CODE).double()
    x = clouds(b=4).double()
    whole = ext(x)
    sc.VOXEL_GRID_CACHE.clear()
    monkeypatch.setattr("sb3_pointcloud.common.torch_layers.SPARSE_CHUNK_POINTS", 48)
    th.testing.assert_close(ext(x), whole)


def test_paper_code_in_bf16_is_close_to_fp32():
    th.manual_seed(0)
    ext = SparseConvExtractor(CLOUD, features_dim=16, **PAPER_CODE)
    low = SparseConvExtractor(CLOUD, features_dim=16, mixed_precision="bf16", **PAPER_CODE)
    low.load_state_dict(ext.state_dict())
    x = clouds()
    out, out16 = ext(x), low(x)
    assert out16.dtype == th.float32 and not th.equal(out16, out)  # it did run in bf16
    assert (out16 - out).abs().max() < 0.15  # LayerNormed outputs of unit scale, bf16 GEMMs


@pytest.mark.parametrize("kind", ["box", "dict"])
def test_drq_paper_code_smoke_run_saves_and_loads_with_the_same_action(kind, tmp_path):
    sparse = dict(arch="paper_code", voxel_size=0.25)
    if kind == "box":
        extractor = dict(features_extractor_class="sparseconv", features_extractor_kwargs=sparse)
    else:
        extractor = dict(
            features_extractor_kwargs=dict(
                visual_extractor_class="sparseconv", visual_extractor_kwargs=sparse
            )
        )
    model = DrQ("PointCloudPolicy", make_env(kind), policy_kwargs=dict(net_arch=[16], **extractor), **TINY)
    before = {k: v.clone() for k, v in model.policy.encoder.state_dict().items()}
    model.learn(total_timesteps=32)
    assert model.logger.name_to_value["train/n_updates"] == 16
    assert not all(th.equal(v, model.policy.encoder.state_dict()[k]) for k, v in before.items())
    check_fresh_process_load({kind: model}, tmp_path, "sb3_pointcloud.drq", "DrQ")
