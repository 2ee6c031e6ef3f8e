"""Pure-PyTorch submanifold sparse convolution against dense conv3d, and its hand-written backward."""

from __future__ import annotations

import pytest
import torch as th
import torch.nn.functional as F
from envs import projection_loss

from sb3_pointcloud.common import sparse_conv as sc


def random_sites(n_sites: int, size: int, batch: int, seed: int = 0) -> tuple[th.Tensor, th.Tensor]:
    g = th.Generator().manual_seed(seed)
    flat = th.randperm(batch * size**3, generator=g)[:n_sites]
    b, rem = flat // size**3, flat % size**3
    coords = th.stack([rem // size**2, (rem // size) % size, rem % size], dim=1)
    return coords, b


def test_voxelize_dedup_and_keys():
    coords = th.tensor([[0, 0, 0], [0, 0, 0], [1, -2, 3], [0, 0, 0]])
    batch = th.tensor([0, 0, 0, 1])
    grid = sc.voxelize(coords, batch, 2)
    assert grid.num_voxels == 3  # the repeated point merges, the same coords in sample 1 do not
    assert th.equal(grid.point_to_voxel[0], grid.point_to_voxel[1])
    assert not th.equal(grid.point_to_voxel[0], grid.point_to_voxel[3])
    assert th.all(grid.keys[1:] > grid.keys[:-1])  # sorted, unique
    assert th.equal(grid.batch_index, th.tensor([0, 0, 1]))
    assert (grid.coords >= 1).all()


def test_kernel_map_does_not_cross_samples():
    # two samples with one voxel each at the same position: no neighbour pairs
    grid = sc.voxelize(th.zeros(2, 3, dtype=th.long), th.tensor([0, 1]), 2)
    kmap = sc.build_kernel_map(grid)
    assert kmap.in_idx.numel() == 0 and sum(kmap.counts) == 0


def test_matches_dense_conv3d():
    """Same numbers as a dense conv3d (padding 1) on a grid with zeros at empty sites, at occupied sites."""
    th.manual_seed(0)
    size, batch, cin, cout = 5, 2, 3, 4
    coords, b = random_sites(60, size, batch)
    grid = sc.voxelize(coords, b, batch)
    feats = th.randn(grid.num_voxels, cin, dtype=th.float64)
    conv = sc.SubMConv3d(cin, cout).double()
    th.nn.init.normal_(conv.bias)
    out = conv(feats, sc.build_kernel_map(grid))

    dense = th.zeros(batch, cin, size, size, size, dtype=th.float64)
    c = grid.coords - coords.min(0).values - 1  # undo the shift of voxelize
    dense[grid.batch_index, :, c[:, 0], c[:, 1], c[:, 2]] = feats
    # sparse weight[k] (cin, cout) for offset k = (dx, dy, dz) <-> conv3d weight[:, :, dx+1, dy+1, dz+1]
    w = th.zeros(cout, cin, 3, 3, 3, dtype=th.float64)
    for k, (dx, dy, dz) in enumerate(sc.kernel_offsets(3)):
        w[:, :, dx + 1, dy + 1, dz + 1] = conv.weight[k].detach().t()
    ref = F.conv3d(dense, w, conv.bias.detach(), padding=1)
    ref_at_sites = ref[grid.batch_index, :, c[:, 0], c[:, 1], c[:, 2]]
    th.testing.assert_close(out.detach(), ref_at_sites)


def test_gradcheck():
    coords, b = random_sites(25, 4, 2, seed=1)
    grid = sc.voxelize(coords, b, 2)
    kmap = sc.build_kernel_map(grid)
    g = th.Generator().manual_seed(0)
    feats = th.randn(grid.num_voxels, 3, dtype=th.float64, generator=g, requires_grad=True)
    weight = th.randn(27, 3, 2, dtype=th.float64, generator=g, requires_grad=True)
    assert th.autograd.gradcheck(lambda f, w: sc.SparseConv3dFunction.apply(f, w, kmap), (feats, weight))


def test_isolated_voxels_only_see_centre():
    grid = sc.voxelize(th.tensor([[0, 0, 0], [5, 5, 5]]), th.tensor([0, 0]), 1)
    conv = sc.SubMConv3d(2, 2, bias=False)
    feats = th.randn(2, 2)
    th.testing.assert_close(conv(feats, sc.build_kernel_map(grid)), feats @ conv.weight[13])


# --- the fast path: symmetric kernel map, chunked steps, quantised bf16 GEMMs, shared grids -------------


def brute_force_pairs(grid: sc.VoxelGrid) -> dict[int, set[tuple[int, int]]]:
    """``offset -> {(in, out)}`` from the voxel coordinates, by a dictionary lookup."""
    site = {
        (int(b), *map(int, c)): i for i, (b, c) in enumerate(zip(grid.batch_index, grid.coords, strict=True))
    }
    pairs: dict[int, set[tuple[int, int]]] = {}
    for k, (dx, dy, dz) in enumerate(sc.kernel_offsets(3)):
        if (dx, dy, dz) == (0, 0, 0):
            continue
        pairs[k] = set()
        for (b, x, y, z), o in site.items():
            i = site.get((b, x + dx, y + dy, z + dz))
            if i is not None:
                pairs[k].add((i, o))
    return pairs


def test_kernel_map_by_symmetry_matches_brute_force():
    coords, b = random_sites(150, 5, 3, seed=2)
    grid = sc.voxelize(coords, b, 3)
    kmap = sc.build_kernel_map(grid)
    expected = brute_force_pairs(grid)
    assert kmap.counts[kmap.centre] == 0 and sum(kmap.counts) == sum(len(p) for p in expected.values())
    for k, start, stop in kmap.segments():
        got = set(zip(kmap.in_idx[start:stop].tolist(), kmap.out_idx[start:stop].tolist(), strict=True))
        assert got == expected[k], k
        # increasing within an offset: the gathers and scatters walk memory forwards
        assert (kmap.out_idx[start + 1 : stop] > kmap.out_idx[start : stop - 1]).all()
        assert (kmap.in_idx[start + 1 : stop] > kmap.in_idx[start : stop - 1]).all()


def dense_reference(grid, coords, feats, conv):
    """conv3d on the dense grid (padding 1), read at the occupied sites."""
    size = int((grid.coords - coords.min(0).values - 1).max()) + 1
    dense = th.zeros(grid.batch_size, feats.shape[1], size, size, size, dtype=feats.dtype)
    c = grid.coords - coords.min(0).values - 1
    dense[grid.batch_index, :, c[:, 0], c[:, 1], c[:, 2]] = feats
    w = th.zeros(conv.weight.shape[2], conv.weight.shape[1], 3, 3, 3, dtype=feats.dtype)
    for k, (dx, dy, dz) in enumerate(sc.kernel_offsets(3)):
        w[:, :, dx + 1, dy + 1, dz + 1] = conv.weight[k].t()
    ref = F.conv3d(dense, w, conv.bias, padding=1)
    return ref[grid.batch_index, :, c[:, 0], c[:, 1], c[:, 2]]


@pytest.mark.parametrize("chunk,quantum", [(8, 4), (1024, 64)])
def test_chunked_and_quantised_steps_match_dense_conv3d_forward_and_backward(monkeypatch, chunk, quantum):
    """Small pair steps and a row quantum forced onto float64 (on CPU only bf16 gets one): steps reach back
    over earlier pairs (8, 4) or are padded with zero rows (1024, 64), whose products must be dropped, and
    the outputs and gradients stay exact."""
    monkeypatch.setattr(sc, "CPU_CHUNK_PAIRS", chunk)  # also the row blocks of the centre offset
    monkeypatch.setattr(sc, "_quantum", lambda x: quantum)
    th.manual_seed(0)
    coords, b = random_sites(70, 5, 2, seed=3)
    grid = sc.voxelize(coords, b, 2)
    kmap = sc.build_kernel_map(grid)
    assert any((stop - start) % 4 for _, start, stop in kmap.segments())  # windows do reach back
    conv = sc.SubMConv3d(3, 4).double()
    th.nn.init.normal_(conv.bias)
    feats = th.randn(grid.num_voxels, 3, dtype=th.float64, requires_grad=True)
    out = conv(feats, kmap)
    ref_feats = feats.detach().clone().requires_grad_()
    ref = dense_reference(grid, coords, ref_feats, conv)
    th.testing.assert_close(out, ref)
    grad = th.randn_like(out)
    g_feat, g_w = th.autograd.grad(out, (feats, conv.weight), grad)
    r_feat, r_w = th.autograd.grad(ref, (ref_feats, conv.weight), grad)
    th.testing.assert_close(g_feat, r_feat)
    th.testing.assert_close(g_w, r_w)
    assert th.autograd.gradcheck(
        lambda f, w: sc.SparseConv3dFunction.apply(f, w, kmap), (feats.detach().requires_grad_(), conv.weight)
    )


def test_bf16_gemms_have_quantised_row_counts_and_stay_close_to_fp32():
    """Under bf16 autocast every GEMM of the sparse conv has a row count that is a multiple of the quantum
    (oneDNN then reuses a few kernels instead of compiling one per shape), and the result is fp32 and
    within bf16 rounding of the fp32 convolution."""
    from torch.utils._python_dispatch import TorchDispatchMode

    class MatmulShapes(TorchDispatchMode):
        def __init__(self):
            super().__init__()
            self.shapes: list[tuple[tuple[int, ...], tuple[int, ...]]] = []

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            if func is th.ops.aten.mm.default and args[0].dtype == th.bfloat16:
                self.shapes.append((tuple(args[0].shape), tuple(args[1].shape)))
            return func(*args, **(kwargs or {}))

    th.manual_seed(0)
    coords, b = random_sites(3000, 16, 2, seed=4)
    grid = sc.voxelize(coords, b, 2)
    kmap = sc.build_kernel_map(grid)
    conv = sc.SubMConv3d(32, 16, fused_kernel=False)  # the fused kernel's GEMMs: test_fused_kernel_*
    feats = th.randn(grid.num_voxels, 32, requires_grad=True)
    out32 = conv(feats, kmap)
    g32 = th.autograd.grad(out32.square().sum(), (feats, conv.weight))
    with MatmulShapes() as mode, th.autocast("cpu", dtype=th.bfloat16):
        out16 = conv(feats, kmap)
        g16 = th.autograd.grad(out16.square().sum(), (feats, conv.weight))
    assert out16.dtype == th.float32 and all(g.dtype == th.float32 for g in g16)
    q = sc.CPU_GEMM_ROW_QUANTUM
    assert len(mode.shapes) > 3 * 26  # forward, feature and weight gradients, per offset
    for a, w in mode.shapes:  # rows of a row-major GEMM, or the reduced rows of the weight gradient
        assert a[0] % q == 0 or a[1] % q == 0, (a, w)
    th.testing.assert_close(out16, out32, atol=0.05, rtol=0.02)
    for got, want in zip(g16, g32, strict=True):
        th.testing.assert_close(got, want, atol=0.05 * want.abs().max().item(), rtol=0.03)


# --- the compiled CPU kernel (sparse_conv_kernels): fused gather-GEMM-scatter per block of pairs -------


@pytest.mark.parametrize("block", [4, 256])
def test_fused_kernel_matches_dense_conv3d_forward_and_backward(monkeypatch, block):
    """fp32 through the compiled kernel: blocks of 4 pairs (every offset has several blocks, last blocks
    hold stale rows whose products must not be added) and of 256 (one partial block per offset) give the
    dense conv3d's outputs and gradients, with 1 and 2 threads (blocks of an offset run in parallel)."""
    monkeypatch.setattr(sc, "FUSED_BLOCK_ROWS", block)
    th.manual_seed(0)
    coords, b = random_sites(300, 7, 2, seed=5)
    grid = sc.voxelize(coords, b, 2)
    kmap = sc.build_kernel_map(grid)
    assert max(stop - start for _, start, stop in kmap.segments()) > 4 * block or block == 256
    conv = sc.SubMConv3d(5, 6, fused_kernel=True)
    th.nn.init.normal_(conv.bias)
    feats = th.randn(grid.num_voxels, 5, requires_grad=True)
    ref_feats = feats.detach().clone().requires_grad_()
    ref = dense_reference(grid, coords, ref_feats, conv)
    grad = th.randn_like(ref)
    r_feat, r_w = th.autograd.grad(ref, (ref_feats, conv.weight), grad)
    threads = th.get_num_threads()
    try:
        for n_threads in (1, 2):
            th.set_num_threads(n_threads)
            out = conv(feats, kmap)
            g_feat, g_w = th.autograd.grad(out, (feats, conv.weight), grad)
            th.testing.assert_close(out, ref)
            th.testing.assert_close(g_feat, r_feat)
            th.testing.assert_close(g_w, r_w)
    finally:
        th.set_num_threads(threads)


@pytest.mark.parametrize("dtype", [th.float32, th.bfloat16])
def test_fused_kernel_agrees_with_the_pytorch_steps(dtype):
    """The same convolution through the kernel and through the index_select / mm / index_add_ steps: fp32
    within float reordering, bf16 GEMMs (fp32 accumulation in both) within a few bf16 roundings; fp32
    outputs and gradients either way."""
    th.manual_seed(0)
    coords, b = random_sites(3000, 16, 2, seed=4)
    grid = sc.voxelize(coords, b, 2)
    kmap = sc.build_kernel_map(grid)
    fused, steps = sc.SubMConv3d(32, 16, fused_kernel=True), sc.SubMConv3d(32, 16, fused_kernel=False)
    steps.load_state_dict(fused.state_dict())
    feats = th.randn(grid.num_voxels, 32, requires_grad=True)
    results = []
    for conv in (fused, steps):
        with th.autocast("cpu", dtype=th.bfloat16, enabled=dtype == th.bfloat16):
            out = conv(feats, kmap)
            results.append((out, *th.autograd.grad(out.square().sum(), (feats, conv.weight))))
    tol = {"atol": 1e-4, "rtol": 1e-4} if dtype == th.float32 else {"atol": 0.02, "rtol": 0.02}
    for got, want in zip(*results, strict=True):
        assert got.dtype == th.float32
        th.testing.assert_close(got, want, **{**tol, "atol": tol["atol"] * max(1.0, want.abs().max().item())})


def test_fused_kernel_gemms_have_one_shape_per_layer():
    """Every GEMM the kernel issues has FUSED_BLOCK_ROWS rows (oneDNN builds one kernel per shape, and bf16
    batches otherwise bring new shapes every step)."""
    from torch.utils._python_dispatch import TorchDispatchMode

    class MatmulShapes(TorchDispatchMode):
        def __init__(self):
            super().__init__()
            self.shapes: set[tuple[int, ...]] = set()

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            if func is th.ops.aten.mm.out:
                self.shapes.add((*args[0].shape, *args[1].shape))
            return func(*args, **(kwargs or {}))

    coords, b = random_sites(3000, 16, 2, seed=4)
    grid = sc.voxelize(coords, b, 2)
    kmap = sc.build_kernel_map(grid)
    conv = sc.SubMConv3d(32, 16, fused_kernel=True)
    feats = th.randn(grid.num_voxels, 32, requires_grad=True)
    threads = th.get_num_threads()
    th.set_num_threads(1)  # the dispatch mode is thread-local: worker threads' GEMMs would not be seen
    try:
        with MatmulShapes() as mode, th.autocast("cpu", dtype=th.bfloat16):
            out = conv(feats, kmap)
            th.autograd.grad(out.sum(), (feats, conv.weight))
    finally:
        th.set_num_threads(threads)
    n = sc.FUSED_BLOCK_ROWS
    # forward, feature gradient (rows x channels) and weight gradient (the block's rows reduced)
    assert mode.shapes == {(n, 32, 32, 16), (n, 16, 16, 32), (32, n, n, 16)}


def test_fused_kernel_names_what_is_missing(monkeypatch):
    """Without a compiler or ninja: ``fused_kernel=True`` raises naming the tool, ``None`` warns once and
    runs the PyTorch steps with the same result."""
    from sb3_pointcloud.common import sparse_conv_kernels as kernels

    monkeypatch.setattr(kernels, "_MODULE", None)
    monkeypatch.setattr(kernels, "_FAILURE", None)
    monkeypatch.setattr(kernels, "_missing_tools", lambda: ["ninja (`pip install ninja`)"])
    monkeypatch.setattr(kernels.cpu_kernels_or_none, "_warned", False, raising=False)
    grid = sc.voxelize(th.tensor([[0, 0, 0], [0, 0, 1]]), th.tensor([0, 0]), 1)
    kmap, feats = sc.build_kernel_map(grid), th.randn(2, 2)
    with pytest.raises(RuntimeError, match="missing ninja"):
        sc.SubMConv3d(2, 2, fused_kernel=True)(feats, kmap)
    conv = sc.SubMConv3d(2, 2)
    with pytest.warns(UserWarning, match="pure-PyTorch steps"):
        out = conv(feats, kmap)
    conv.fused_kernel = False
    th.testing.assert_close(out, conv(feats, kmap))


def test_a_killed_build_s_lock_is_removed_a_running_one_s_kept(tmp_path):
    """torch.utils.cpp_extension waits forever on the lock file of a build that was killed; a lock older
    than any build is removed (with a warning), a recent one is left to the build that holds it."""
    import os
    import time

    from sb3_pointcloud.common import sparse_conv_kernels as kernels

    lock = tmp_path / "lock"
    lock.touch()
    assert not kernels.clear_stale_lock(tmp_path) and lock.exists()
    old = time.time() - kernels.STALE_LOCK_SECONDS - 60
    os.utime(lock, (old, old))
    with pytest.warns(UserWarning, match="interrupted build"):
        assert kernels.clear_stale_lock(tmp_path)
    assert not lock.exists() and not kernels.clear_stale_lock(tmp_path)


def test_voxel_max_matches_scatter_reduce_with_ties():
    """voxel_max = scatter_reduce amax, forward and gradient, with repeated (tied) points."""
    g = th.Generator().manual_seed(0)
    coords = th.randint(0, 3, (40, 3), generator=g)
    coords[30:] = coords[:10]  # repeated points: exact ties
    feats = th.randn(40, 5, generator=g, dtype=th.float64)
    feats[30:] = feats[:10]
    grid = sc.voxelize(coords, th.zeros(40, dtype=th.long), 1)
    a = feats.clone().requires_grad_()
    r = feats.clone().requires_grad_()
    got = sc.voxel_max(a, grid)
    index = grid.point_to_voxel[:, None].expand_as(r)
    want = r.new_zeros(grid.num_voxels, 5).scatter_reduce(0, index, r, "amax", include_self=False)
    th.testing.assert_close(got, want)
    grad = th.randn(got.shape, generator=g, dtype=th.float64)
    (ga,) = th.autograd.grad(got, a, grad)
    (gr,) = th.autograd.grad(want, r, grad)
    th.testing.assert_close(ga, gr)
    assert (ga[30:] != 0).any()  # ties share the gradient


def test_sample_max_matches_segment_amax():
    g = th.Generator().manual_seed(0)
    coords, b = random_sites(60, 5, 4, seed=5)
    grid = sc.voxelize(coords, b, 4)
    x = th.randn(grid.num_voxels, 6, generator=g, dtype=th.float64, requires_grad=True)
    got = sc.sample_max(x, grid)
    want = th.stack([x[grid.batch_index == i].amax(dim=0) for i in range(4)])
    th.testing.assert_close(got, want)
    grad = th.randn(4, 6, generator=g, dtype=th.float64)
    th.testing.assert_close(th.autograd.grad(got, x, grad)[0], th.autograd.grad(want, x, grad)[0])


# --- the extractor: one kernel map per resolution, chunks of samples, the grid cache ---------------------

SMALL = dict(voxel_size=0.25, point_mlp_dims=(16, 16), conv_dims=(8, 16, 16))


def small_extractor(**kwargs):
    from sb3_pointcloud.common.torch_layers import SparseConvExtractor
    from sb3_pointcloud.pointcloud.layout import PointCloudBox, PointCloudLayout

    space = PointCloudBox(PointCloudLayout(("x", "y", "z", "r", "g", "b"), 48), low=-1, high=1)
    return SparseConvExtractor(space, **{**SMALL, **kwargs})


def clouds(b: int = 6, seed: int = 0) -> th.Tensor:
    return th.rand(b, 48, 6, generator=th.Generator().manual_seed(seed)) * 2 - 1


def per_layer_maps_forward(ext, x: th.Tensor) -> th.Tensor:
    """The reference: the whole batch at once, a new voxel grid and kernel map built for every layer."""
    grid, h = ext.voxelize(x)
    last = len(ext.convs) - 1
    for i, (conv, norm) in enumerate(zip(ext.convs, ext.norms, strict=True)):
        layer_grid = ext.voxel_grid(x)
        assert th.equal(layer_grid.keys, grid.keys)
        h = norm(conv(h, sc.build_kernel_map(layer_grid, 3)))
        h = h.relu() if i < last else h
    pooled = th.stack([h[grid.batch_index == i].amax(dim=0) for i in range(x.shape[0])])
    return ext.head(pooled)


@pytest.mark.parametrize("chunk_points", [48, 2 * 48, 10**6])
def test_shared_kernel_map_and_chunks_give_the_per_layer_maps_result(monkeypatch, chunk_points):
    """One kernel map shared by the 3 layers, the batch run in chunks of 1, 2 or all samples: the same
    features and parameter gradients as building a map per layer over the whole batch."""
    from sb3_pointcloud.common import torch_layers

    monkeypatch.setattr(torch_layers, "SPARSE_CHUNK_POINTS", chunk_points)
    sc.VOXEL_GRID_CACHE.clear()
    th.manual_seed(0)
    ext = small_extractor()
    x = clouds()
    got, want = ext(x), per_layer_maps_forward(ext, x)
    th.testing.assert_close(got, want)
    params = list(ext.parameters())
    for g, w in zip(th.autograd.grad(got.sum(), params), th.autograd.grad(want.sum(), params), strict=True):
        th.testing.assert_close(g, w, atol=1e-5, rtol=1e-4)


def test_grid_cache_serves_the_same_points_and_leading_slices_only(monkeypatch):
    from sb3_pointcloud.common import torch_layers

    monkeypatch.setattr(torch_layers, "SPARSE_CHUNK_POINTS", 2 * 48)  # chunks of 2 samples
    sc.VOXEL_GRID_CACHE.clear()
    online, target = small_extractor(), small_extractor()
    x = clouds()
    grids = online.chunk_grids(x)
    assert len(grids) == 3
    assert all(a is b for a, b in zip(target.chunk_grids(x), grids, strict=True))  # online and target
    assert [g for g in online.chunk_grids(x[:4])] == grids[:2]  # DrQ's actor: the first rows of a batch
    prefix = online.chunk_grids(x[:3])  # 1.5 chunks: the whole one is reused, the rest is built
    assert prefix[0] is grids[0] and prefix[1] is not grids[1]
    assert online.chunk_grids(x.clone())[0] is not grids[0]  # equal values in another tensor: built again
    x[1, 0, :3] += 0.5  # in place: never served stale
    fresh = online.chunk_grids(x)
    assert fresh[0] is not grids[0]
    with th.no_grad():
        th.testing.assert_close(online(x), per_layer_maps_forward(online, x))
    # through shared numpy memory (no version bump): the stored copy of the coordinates catches it
    array = clouds().numpy()
    y = th.from_numpy(array)
    first = online.chunk_grids(y)
    array[0, 0, 0] += 0.5
    assert online.chunk_grids(y)[0] is not first[0]


def test_grids_made_in_inference_mode_are_not_served_to_training():
    """The same tensor encoded under inference_mode (e.g. a user's evaluation) and then with autograd: the
    cached grid of the first call holds inference tensors and must not be reused by the second."""
    from sb3_pointcloud.common.torch_layers import SparseConvExtractor
    from sb3_pointcloud.pointcloud.layout import PointCloudBox, PointCloudLayout

    sc.VOXEL_GRID_CACHE.clear()
    space = PointCloudBox(PointCloudLayout(("x", "y", "z"), 64), low=-1, high=1)
    ext = SparseConvExtractor(space, voxel_size=0.1)
    points = th.rand(4, 64, 3)
    with th.inference_mode():
        evaluated = ext(points)
    trained = ext(points)
    projection_loss(trained).backward()
    th.testing.assert_close(trained.detach(), evaluated)
    assert ext.convs[0].weight.grad is not None and ext.convs[0].weight.grad.abs().sum() > 0


def test_extractor_in_bf16_is_close_to_fp32_with_fp32_weights_and_gradients():
    th.manual_seed(0)
    fp32 = small_extractor()
    bf16 = small_extractor(mixed_precision="bf16")
    bf16.load_state_dict(fp32.state_dict())
    x = clouds(8)
    out32, out16 = fp32(x), bf16(x)
    assert out16.dtype == th.float32 and not th.equal(out16, out32)  # it did run in bf16
    th.testing.assert_close(out16, out32, atol=0.1, rtol=0.05)  # LayerNorm'd features: O(1) values
    weights = th.randn(out32.shape)  # (not the sum of squares: that is constant after a LayerNorm)
    (out16 * weights).sum().backward()
    (out32 * weights).sum().backward()
    # bf16 rounding flips some ReLU masks and max-pool winners, more often the deeper the gradient goes:
    # about 1% off at the head, up to ~20% in the point MLP (PointNet's bf16 is ~10% off there too)
    for (name, p16), p32 in zip(bf16.named_parameters(), fp32.parameters(), strict=True):
        assert p16.grad is not None and p16.grad.dtype == th.float32, name
        error = ((p16.grad - p32.grad).norm() / p32.grad.norm()).item()
        assert error < (0.02 if name.startswith("head") else 0.35), (name, error)


def test_sparse_conv_benchmark_runs_and_writes_its_plot(tmp_path):
    """benchmarks/sparse_conv.py at tiny sizes: the ratios (bf16 too where the CPU has bf16 units), the
    PyTorch-steps comparison, the FLOP lines, the phase table and the PNG."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from sb3_pointcloud.common.precision import cpu_has_bf16_units

    root = Path(__file__).resolve().parents[1]
    cmd = [
        sys.executable,
        "benchmarks/sparse_conv.py",
        "--threads",
        "1",
        "--batch-size",
        "4",
        "--points",
        "64",
    ]
    cmd += ["--steps", "1", "--warmup", "0", "--rate-size", "256", "--compare-steps", "--out", str(tmp_path)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=300, check=True)
    for dtype in ("fp32", "bf16") if cpu_has_bf16_units() else ("fp32",):
        assert f"{dtype}: DrQ-PointNet" in result.stdout and f"clouds, {dtype}:" in result.stdout
        assert f"{dtype}: DrQ-SparseConv with the PyTorch steps" in result.stdout
        assert f"{dtype}: executed GFLOP per step" in result.stdout
    assert (tmp_path / "sparse_conv_breakdown.png").stat().st_size > 0
    assert "3 sparse convs + LayerNorm, backward" in (tmp_path / "sparse_conv_breakdown.txt").read_text()


# --- strided sparse convolution (kernel 4, stride 2: the paper's released SparseCNN) ---------------------


def strided_dense_reference(fine, coarse, feats, conv):
    """conv3d (kernel 4, stride 2, padding 1) on the dense grid, read at the occupied coarse cells: output
    ``j`` reads inputs ``2j - 1 ... 2j + 2``. Input coordinates are the absolute ones (``coords + origin``),
    shifted by an even amount to be >= 0, so that the cells ``floor(c / 2)`` are those of the dense grid."""
    c = fine.coords + fine.origin
    base = th.div(c.min(0).values, 2, rounding_mode="floor") * 2
    c = c - base
    size = int(c.max()) + 2
    size += size % 2
    dense = th.zeros(fine.batch_size, size, size, size, feats.shape[1], dtype=feats.dtype)
    dense = dense.index_put((fine.batch_index, c[:, 0], c[:, 1], c[:, 2]), feats).permute(0, 4, 1, 2, 3)
    w = th.zeros(conv.weight.shape[2], conv.weight.shape[1], 4, 4, 4, dtype=feats.dtype)
    for k, (dx, dy, dz) in enumerate(sc.strided_offsets(4)):
        w[:, :, dx + 1, dy + 1, dz + 1] = conv.weight[k].t()
    ref = F.conv3d(dense, w, conv.bias, stride=2, padding=1)
    j = coarse.coords + coarse.origin - th.div(base, 2, rounding_mode="floor")
    return ref[coarse.batch_index, :, j[:, 0], j[:, 1], j[:, 2]]


def test_downsample_takes_the_cells_of_the_absolute_coordinates():
    # -3 -> -2, -1 and 0 -> 0... in cells: floor(-3/2) = -2, floor(-1/2) = -1, floor(0/2) = 0, floor(1/2) = 0
    coords = th.tensor([[-3, 0, 0], [-1, 0, 0], [0, 0, 0], [1, 0, 0]])
    grid = sc.voxelize(coords, th.zeros(4, dtype=th.long), 1)
    coarse = sc.downsample(grid)
    assert sorted((coarse.coords + coarse.origin)[:, 0].tolist()) == [-2, -1, 0]
    assert sc.strided_offsets(4)[0] == (-1, -1, -1) and len(sc.strided_offsets(4)) == 64


@pytest.mark.parametrize("fused", [False, True])
@pytest.mark.parametrize("seed", [0, 1])
def test_strided_conv_matches_dense_conv3d_forward_and_backward(fused, seed):
    """Both gradients too, through the compiled kernel and the PyTorch steps, on a grid with negative and
    odd coordinates (the cells must follow the absolute grid) and two samples that must not mix."""
    th.manual_seed(seed)
    coords, b = random_sites(120, 7, 2, seed=seed)
    coords = coords - 3  # negative and odd coordinates
    fine = sc.voxelize(coords, b, 2)
    coarse = sc.downsample(fine)
    kmap = sc.build_strided_kernel_map(fine, coarse)
    assert kmap.centre is None and sum(kmap.counts) == kmap.in_idx.numel() > fine.num_voxels
    conv = sc.StridedConv3d(5, 6, bias=True, fused_kernel=fused)
    if not fused:  # the compiled kernel runs fp32; the PyTorch steps are checked in float64
        conv = conv.double()
    th.nn.init.normal_(conv.bias)
    dtype = conv.weight.dtype
    feats = th.randn(fine.num_voxels, 5, dtype=dtype, requires_grad=True)
    ref_feats = feats.detach().clone().requires_grad_()
    out = conv(feats, kmap)
    ref = strided_dense_reference(fine, coarse, ref_feats, conv)
    assert out.shape == (coarse.num_voxels, 6)
    grad = th.randn_like(ref)
    g_feat, g_w, g_b = th.autograd.grad(out, (feats, conv.weight, conv.bias), grad)
    r_feat, r_w, r_b = th.autograd.grad(ref, (ref_feats, conv.weight, conv.bias), grad)
    for got, want in ((out, ref), (g_feat, r_feat), (g_w, r_w), (g_b, r_b)):
        th.testing.assert_close(got, want)


def test_strided_conv_gradcheck():
    coords, b = random_sites(30, 5, 2, seed=2)
    fine = sc.voxelize(coords, b, 2)
    kmap = sc.build_strided_kernel_map(fine, sc.downsample(fine))
    g = th.Generator().manual_seed(0)
    feats = th.randn(fine.num_voxels, 3, dtype=th.float64, generator=g, requires_grad=True)
    weight = th.randn(64, 3, 2, dtype=th.float64, generator=g, requires_grad=True)
    assert th.autograd.gradcheck(lambda f, w: sc.SparseConv3dFunction.apply(f, w, kmap), (feats, weight))
