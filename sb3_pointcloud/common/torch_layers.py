"""Features extractors for point clouds (PointNet, SparseConvNet) and the 2D DrQ baseline.

All follow "On the Efficacy of 3D Point Cloud Reinforcement Learning" (https://arxiv.org/abs/2306.06799),
Appendix A, and are SB3 :class:`~stable_baselines3.common.torch_layers.BaseFeaturesExtractor` s:

- :class:`PointNetExtractor`: shared per-point MLP, max-pool over points, Linear + LayerNorm.
- :class:`SparseConvExtractor`: point MLP, voxel pooling (max, or the paper code's mean over distinct
  points), 3 submanifold sparse 3D convs, global max-pool.
- :class:`DrQCNNExtractor`: the image encoder of DrQ (https://arxiv.org/abs/2004.13649).

Names, defaults per space and the Dict extractor: :mod:`sb3_pointcloud.common.extractors`; precision:
:mod:`sb3_pointcloud.common.precision`.

Point-cloud inputs are float ``(B, k*N, C)`` batches (see :mod:`sb3_pointcloud.pointcloud.layout`): every
channel (xyz, rgb, segmentation, frame one-hot) is a per-point input feature.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_pointcloud.common import sparse_conv as sc
from sb3_pointcloud.common.checks import all_finite
from sb3_pointcloud.common.precision import (
    AUTO_PRECISION,
    MIXED_PRECISION_DTYPES,
    LowPrecisionMLP,
    autocast,
    check_mixed_precision,
    resolve_auto_precision,
)
from sb3_pointcloud.common.preprocessing import check_batch_shape, check_point_cloud_space

PAPER_URL = "https://arxiv.org/abs/2306.06799"


def mlp_ln(
    in_dim: int, dims: Sequence[int], last_activation: bool = False, first_norm: bool = True
) -> nn.Sequential:
    """Linear layers with LayerNorm + ReLU after each but the last (unless ``last_activation``); without
    ``first_norm``, the first layer is followed by ReLU alone (the paper code's ``ignore_first_ln``)."""
    layers: list[nn.Module] = []
    for i, d in enumerate(dims):
        layers.append(nn.Linear(in_dim, d))
        if i < len(dims) - 1 or last_activation:
            # in-place ReLU is safe: neither LayerNorm's nor Linear's backward needs its output
            layers += (
                [nn.LayerNorm(d), nn.ReLU(inplace=True)] if (i > 0 or first_norm) else [nn.ReLU(inplace=True)]
            )
        in_dim = d
    return nn.Sequential(*layers)


#: On CPU, fp32 points per chunk of the chunked PointNet passes (a chunk's activations stay in cache;
#: a pass in a narrower dtype takes proportionally more points: twice as many in bf16).
CPU_CHUNK_POINTS = 4096


#: The fused pool's differentiable pass runs on its distinct winners padded (by repeating one) to a multiple
#: of this many rows: their count changes every batch, and each new GEMM shape costs oneDNN a fresh kernel
#: (on a bf16 AMX CPU ~15 ms for one Linear(64, 128)'s forward + backward, against ~2 ms for a shape seen
#: before), so the pass sees at most ``B x C_out / WINNER_ROWS_BUCKET`` shapes in a whole run.
WINNER_ROWS_BUCKET = 256


def pad_rows_to_bucket(index: th.Tensor, bucket: int = WINNER_ROWS_BUCKET) -> th.Tensor:
    """``index`` (1-D) with its last entry repeated up to a multiple of ``bucket`` entries (empty: as is)."""
    padding = -len(index) % bucket
    return th.cat([index, index[-1:].expand(padding)]) if padding and len(index) else index


def samples_per_chunk(x: th.Tensor, dtype: th.dtype = th.float32, cpu_points: int = CPU_CHUNK_POINTS) -> int:
    """Samples per chunk of ``(B, N, ...)`` inputs: the whole batch on accelerators; on CPU, ~``cpu_points``
    fp32 points' worth of activations in ``dtype`` (the same bytes, so twice the points in bf16)."""
    if x.device.type != "cpu":
        return max(1, x.shape[0])
    points = cpu_points * th.float32.itemsize // dtype.itemsize
    return max(1, points // max(1, x.shape[1]))


class PointNetExtractor(BaseFeaturesExtractor):
    """PointNet encoder of the paper: a shared per-point MLP with LayerNorm + ReLU after every layer but the
    last, a max-pool over points (so padding by repeated points changes nothing), then Linear + LayerNorm.

    Paper: https://arxiv.org/abs/2306.06799 (Appendix A: DMC ``[64, 128, 256]`` / 50 features, ManiSkill
    ``[128, 128, 256]`` / 128, Reacher3D ``[32, 64, 128]`` / 128).

    With ``fused_pool`` (default), the max-pool's gradient sparsity is used: the pooled feature ``c`` of a
    sample comes from one point, its argmax, so only those points need a differentiable pass. Training runs
    the MLP on all points without autograd (in cache-sized chunks) to find the argmax of every
    (sample, channel), then again with autograd on just the winning points: each distinct winner once
    (a point often wins several channels), its last layer one GEMM, at most ``B x C_out`` rows instead of
    ``B x N`` (padded to a multiple of :data:`WINNER_ROWS_BUCKET`, so that GEMM shapes repeat). Same
    values and the same (sub)gradient as max-pooling the full per-point features.

    :param observation_space: a point-cloud ``Box((k*N, C))``.
    :param features_dim: output features.
    :param mlp_dims: widths of the shared per-point MLP.
    :param fused_pool: the fast pooling above; ``False`` runs the plain reference (per-point features with
        autograd, then ``amax``): same numbers, slower.
    :param ignore_first_ln: no LayerNorm after the first layer (ReLU only), as the paper's released DMC
        configs build PointNet (``ignore_first_ln=True``); the text gives no such exception.
    :param mixed_precision: ``"bf16"`` runs the encoder under bf16 autocast (fp32 weights, fp32 output
        features, so the heads, losses and targets stay fp32); ``None``: fp32; ``"auto"`` (the default of
        :class:`~sb3_pointcloud.common.policies.PointCloudPolicy`): bf16 with compiled passes on a CPU with
        bf16 matrix units (AMX / AVX512-BF16) and a C++ compiler, fp32 on other CPUs and on GPUs, decided by
        the device of each batch (:func:`resolve_auto_precision`).
    :param compile_passes: run the no-autograd passes over all points (the argmax search of training,
        target and acting features) through ``torch.compile``: LayerNorm, ReLU, the dtype casts and the
        max-pool fuse into a few loops around the matmuls, in the extractor's dtype (bf16 with
        ``mixed_precision="bf16"``). Same numbers up to rounding; the first pass of each chunk shape
        compiles (seconds to a minute on CPU, cached on disk by PyTorch across runs); past PyTorch's
        recompile limit (``torch._dynamo.config.recompile_limit``, 8 graphs: a shape, dtype and
        max/argmax each) new shapes run eagerly. ``fused_pool`` only. ``None`` (default): ``False``, or with
        ``mixed_precision="auto"`` whatever that picks.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        features_dim: int = 50,
        mlp_dims: Sequence[int] = (64, 128, 256),
        fused_pool: bool = True,
        mixed_precision: str | None = None,
        compile_passes: bool | None = None,
        ignore_first_ln: bool = False,
    ):
        space = check_point_cloud_space(observation_space, type(self).__name__)
        super().__init__(observation_space, features_dim)
        if compile_passes and not fused_pool:
            raise ValueError("compile_passes=True needs fused_pool=True (it compiles that pool's passes)")
        # what was asked; ``mixed_precision`` / ``compile_passes`` are what runs (``"auto"``: per device)
        self.requested_precision = check_mixed_precision(mixed_precision, allow_auto=True)
        self.requested_compile = compile_passes
        self.fused_pool = fused_pool
        self.use_precision_of(th.device("cpu"))
        dims = list(mlp_dims)
        # all layers but the last (each followed by LayerNorm + ReLU), then the last one (no activation)
        self.point_mlp = mlp_ln(
            space.shape[1], dims[:-1], last_activation=True, first_norm=not ignore_first_ln
        )
        self.point_out = nn.Linear(dims[-2] if len(dims) > 1 else space.shape[1], dims[-1])
        self.head = nn.Sequential(nn.Linear(dims[-1], features_dim), nn.LayerNorm(features_dim))

    def point_features(self, points: th.Tensor) -> th.Tensor:
        """Per-point features before the max-pool, ``(B, N, mlp_dims[-1])``."""
        return self.point_out(self.point_mlp(points))

    def use_precision_of(self, device: th.device) -> None:
        """Set ``mixed_precision`` and ``compile_passes`` for batches on ``device`` (``"auto"``: see
        :func:`resolve_auto_precision`; otherwise the constructor's values)."""
        if self.requested_precision == AUTO_PRECISION:
            self.mixed_precision, compile_auto = resolve_auto_precision(device)
            compile_auto = compile_auto and self.fused_pool
        else:
            self.mixed_precision, compile_auto = self.requested_precision, False
        self.compile_passes = compile_auto if self.requested_compile is None else self.requested_compile

    def forward(self, observations: th.Tensor) -> th.Tensor:
        check_batch_shape(observations, self._observation_space, type(self).__name__, any_num_points=True)
        if self.requested_precision == AUTO_PRECISION:
            self.use_precision_of(observations.device)
        with autocast(self.mixed_precision, observations.device):
            features = self._pooled_features(observations)
        return features.float()

    def _pooled_features(self, observations: th.Tensor) -> th.Tensor:
        # max over points: permutation invariant and unchanged by repeated points
        if not self.fused_pool:
            pooled = self.point_features(observations).amax(dim=1)
        elif th.is_grad_enabled():
            winners = self.argmax_points(observations)  # (B, C_out)
            b, n, c_in = observations.shape
            # feature c of sample b, recomputed with autograd on its winning point only: the distinct
            # winners through the MLP once each, all channels of them in one GEMM, then channel c of
            # the winner of (b, c)
            flat_winners = (winners + n * th.arange(b, device=winners.device)[:, None]).reshape(-1)
            distinct, which = th.unique(flat_winners, return_inverse=True)
            # padded rows are computed and never selected: zero gradient, the same numbers
            rows = pad_rows_to_bucket(distinct)
            scores = self.point_out(self.point_mlp(observations.reshape(b * n, c_in)[rows]))
            channels = th.arange(winners.shape[1], device=winners.device)
            pooled = scores[which.reshape(winners.shape), channels]
        else:  # inference (targets, acting): chunk by chunk, without indices
            chunk_samples = samples_per_chunk(observations, self._pass_dtype())
            chunks = observations.split(chunk_samples, dim=0)
            one_dtype = self._low_precision(chunk_samples)
            if one_dtype is not None:
                pooled = th.cat([one_dtype.max_over_points(c) for c in chunks])
            else:
                pooled = th.cat([self._chunk_features(c).amax(dim=1) for c in chunks])
            pooled = pooled + self.point_out.bias
        return self.head(pooled)

    def _chunk_features(self, points: th.Tensor, low_precision: LowPrecisionMLP | None = None) -> th.Tensor:
        """``h W^T`` of the last layer without its bias (it does not move the max), ``(B, N, C_out)``."""
        b, n, _ = points.shape
        if low_precision is not None:
            return low_precision(points).reshape(b, n, -1)
        h = self.point_mlp(points)
        return (h.reshape(b * n, -1) @ self.point_out.weight.t()).reshape(b, n, -1)

    def _low_precision(self, chunk_samples: int | None = None) -> LowPrecisionMLP | None:
        """The point MLP in one dtype end to end (bf16, or fp32 when only compiled), for passes without
        autograd (``None``: the plain fp32 modules, or autograd); chunks of ``chunk_samples`` samples are
        the compiled shape."""
        if th.is_grad_enabled() or (self.mixed_precision is None and not self.compile_passes):
            return None
        return LowPrecisionMLP(
            self.point_mlp,
            self.point_out.weight,
            self._pass_dtype(),
            self.compile_passes,
            compiled_samples=chunk_samples,
        )

    def _pass_dtype(self) -> th.dtype:
        """The activations' dtype of the no-autograd passes."""
        return th.float32 if self.mixed_precision is None else MIXED_PRECISION_DTYPES[self.mixed_precision]

    @th.no_grad()
    def argmax_points(self, observations: th.Tensor) -> th.Tensor:
        """Index of the point that wins the max-pool, per sample and output channel, ``(B, C_out)``."""
        chunk_samples = samples_per_chunk(observations, self._pass_dtype())
        chunks = observations.split(chunk_samples, dim=0)
        one_dtype = self._low_precision(chunk_samples)
        if one_dtype is not None:
            return th.cat([one_dtype.argmax_over_points(c) for c in chunks])
        return th.cat([self._chunk_features(c).max(dim=1).indices for c in chunks])


#: On CPU, points per chunk of the sparse-conv encoder (samples never share voxels, so the whole encoder
#: runs chunk by chunk; a chunk's activations are a few MB and its GEMMs still have thousands of rows).
SPARSE_CHUNK_POINTS = 32768


class SparseConvExtractor(BaseFeaturesExtractor):
    """SparseConvNet encoder of the paper, in one of two architectures (``arch``):

    - ``"paper_text"`` (default): Appendix A's network: a 2-layer point MLP to 128 channels, voxelisation
      with one feature per voxel, 3 submanifold sparse 3D convolutions (kernel 3, stride 1, widths
      64, 128, 128) with LayerNorm and ReLU except after the last, a global max-pool per sample, then
      Linear + LayerNorm;
    - ``"paper_code"``: the released code's ``SparseCNN`` (``pyrl/networks/backbones/sp_resnet.py``): a point
      MLP ``[C, 32, 32]`` with LayerNorm except after the first layer and ReLU after both, voxel **mean**
      pooling, 3 regular sparse convolutions of kernel 4 and **stride 2** (widths 64, 64, 128, no bias),
      each followed by LayerNorm (eps 1e-6) and ReLU, so that every layer halves the grid and the active
      voxels shrink layer by layer (:class:`~sb3_pointcloud.common.sparse_conv.StridedConv3d`), then the
      global max-pool and Linear + LayerNorm. Far fewer FLOPs (``docs/sparse_conv.md``).

    Voxel pooling (``voxel_pool``): the paper's code averages the point features of a voxel (torchsparse's
    voxelize). Clouds here are padded to a fixed size by repeating points, which would pull a plain mean
    towards the repeated points, so ``"mean"`` averages over the *distinct* points of the voxel (each point
    weighted by one over its number of copies in the sample, found by a 64-bit hash of its values).
    ``"max"`` is unchanged by repeats by construction and needs no de-duplication.

    Speed (``torch`` backend, ``docs/sparse_conv.md``): voxels of different samples never interact, so
    on CPU the encoder runs in chunks of about :data:`SPARSE_CHUNK_POINTS` points; the voxel grids and kernel
    maps of each chunk are built once (one for the 3 submanifold layers, one per strided layer) and kept in
    :data:`~sb3_pointcloud.common.sparse_conv.VOXEL_GRID_CACHE` for other encoders given the same points.
    The outputs are those of running the whole batch at once. On CPU the neighbour pairs of each layer go
    through a compiled gather-GEMM-scatter kernel (``fused_kernel``).

    Paper: https://arxiv.org/abs/2306.06799 (Appendix A, ManiSkill).

    :param observation_space: a point-cloud ``Box((k*N, C))``; xyz in metres.
    :param features_dim: output features.
    :param voxel_size: voxel edge length, in the units of xyz (metres).
    :param point_mlp_dims: widths of the point MLP applied before voxelisation (``None``: the arch's).
    :param conv_dims: output channels of the sparse convolutions (``None``: the arch's).
    :param backend: ``"torch"`` (pure PyTorch, CPU and CUDA) or ``"spconv"`` (CUDA, needs spconv;
        ``"paper_text"`` only).
    :param voxel_pool: ``"max"`` or ``"mean"`` (over distinct points) of the point features of a voxel
        (``None``: ``"max"`` for ``"paper_text"``, ``"mean"`` for ``"paper_code"``).
    :param arch: ``"paper_text"`` or ``"paper_code"``, see above.
    :param mixed_precision: ``"bf16"`` runs the encoder under bf16 autocast: the point MLP's and head's
        matmuls and the sparse convolutions' GEMMs in bf16, with fp32 weights, accumulation into fp32
        outputs, fp32 LayerNorm statistics and fp32 output features (``torch`` backend only); ``None``:
        fp32.
    :param fused_kernel: ``torch`` backend on CPU: run the convolutions' neighbour pairs with the compiled
        gather-GEMM-scatter kernel (:mod:`~sb3_pointcloud.common.sparse_conv_kernels`, built on first use):
        ``None`` where it builds (else one warning and the pure-PyTorch steps), ``True`` always (an error
        names the missing compiler or ninja), ``False`` never. The outputs agree up to float reordering.
    """

    #: per architecture: point MLP widths, conv widths, voxel pooling
    ARCH_DEFAULTS: dict[str, tuple[tuple[int, ...], tuple[int, ...], str]] = {
        "paper_text": ((128, 128), (64, 128, 128), "max"),
        "paper_code": ((32, 32), (64, 64, 128), "mean"),
    }

    def __init__(
        self,
        observation_space: spaces.Space,
        features_dim: int = 50,
        voxel_size: float = 0.05,
        point_mlp_dims: Sequence[int] | None = None,
        conv_dims: Sequence[int] | None = None,
        backend: str = "torch",
        voxel_pool: str | None = None,
        arch: str = "paper_text",
        mixed_precision: str | None = None,
        fused_kernel: bool | None = None,
    ):
        space = check_point_cloud_space(observation_space, type(self).__name__)
        super().__init__(observation_space, features_dim)
        self.mixed_precision = check_mixed_precision(mixed_precision)
        if arch not in self.ARCH_DEFAULTS:
            raise ValueError(f"arch must be one of {sorted(self.ARCH_DEFAULTS)}, got {arch!r}")
        self.arch = arch
        default_mlp, default_convs, default_pool = self.ARCH_DEFAULTS[arch]
        point_mlp_dims = tuple(point_mlp_dims or default_mlp)
        conv_dims = tuple(conv_dims or default_convs)
        voxel_pool = voxel_pool or default_pool
        if backend not in ("torch", "spconv"):
            raise ValueError(f"backend must be 'torch' or 'spconv', got {backend!r}")
        if backend == "spconv" and mixed_precision is not None:
            raise ValueError(
                f"mixed_precision={mixed_precision!r} needs backend='torch' (the spconv backend runs in fp32)"
            )
        if backend == "spconv" and arch != "paper_text":
            raise ValueError(f"arch={arch!r} needs backend='torch' (the spconv backend builds 'paper_text')")
        if voxel_pool not in ("max", "mean"):
            raise ValueError(f"voxel_pool must be 'max' or 'mean', got {voxel_pool!r}")
        self.voxel_pool = voxel_pool
        if voxel_size <= 0:
            raise ValueError(f"voxel_size must be positive, got {voxel_size}")
        self.voxel_size = voxel_size
        self.backend = backend
        strided = arch == "paper_code"
        # paper code: ConvMLP([C, 32, 32], LN, ReLU, ignore_first_ln=True, activated output)
        self.point_mlp = mlp_ln(space.shape[1], point_mlp_dims, last_activation=True, first_norm=not strided)
        in_dim = point_mlp_dims[-1]
        self.convs = nn.ModuleList()
        self.norms = nn.ModuleList()
        for d in conv_dims:
            if backend == "spconv":
                self.convs.append(sc.require_spconv().SubMConv3d(in_dim, d, 3, indice_key="subm"))
            elif strided:
                self.convs.append(
                    sc.StridedConv3d(in_dim, d, kernel_size=4, stride=2, fused_kernel=fused_kernel)
                )
            else:
                self.convs.append(sc.SubMConv3d(in_dim, d, 3, fused_kernel=fused_kernel))
            self.norms.append(nn.LayerNorm(d, eps=1e-6) if strided else nn.LayerNorm(d))
            in_dim = d
        self.head = nn.Sequential(nn.Linear(in_dim, features_dim), nn.LayerNorm(features_dim))

    def voxel_grid(self, points: th.Tensor) -> sc.VoxelGrid:
        """Voxels of a batch of ``(B, N, C)`` clouds (xyz first)."""
        b, n, _ = points.shape
        if not all_finite(points[..., :3]):
            raise ValueError(f"{type(self).__name__}: NaN / inf point coordinates cannot be voxelised")
        coords = th.floor(points[..., :3].reshape(b * n, 3) / self.voxel_size)
        batch_index = th.arange(b, device=points.device).repeat_interleave(n)
        return sc.voxelize(coords, batch_index, b)

    def pool_voxels(self, points: th.Tensor, grid: sc.VoxelGrid) -> th.Tensor:
        """Point-MLP features of ``points`` pooled per voxel of ``grid`` (``voxel_pool``), ``(V, C)``."""
        b, n, _ = points.shape
        feats = self.point_mlp(points).reshape(b * n, -1)
        if self.voxel_pool == "max":
            return sc.voxel_max(feats, grid)
        weights = distinct_point_weights(points).reshape(b * n, 1).to(feats.dtype)
        sums = feats.new_zeros(grid.num_voxels, feats.shape[1]).index_add_(
            0, grid.point_to_voxel, weights * feats
        )
        counts = weights.new_zeros(grid.num_voxels, 1).index_add_(0, grid.point_to_voxel, weights)
        return sums / counts

    def voxelize(self, points: th.Tensor) -> tuple[sc.VoxelGrid, th.Tensor]:
        """Voxels of a batch of clouds and their pooled point-MLP features ``(V, C)``."""
        grid = self.voxel_grid(points)
        return grid, self.pool_voxels(points, grid)

    def chunk_grids(
        self, points: th.Tensor
    ) -> list[tuple[slice, sc.VoxelGrid, list[tuple[sc.KernelMap, sc.VoxelGrid]]]]:
        """``(sample rows, voxel grid, levels)`` of every chunk of the batch. ``levels`` holds one
        ``(kernel map, output grid)`` per convolution: for ``"paper_text"`` the one submanifold map of the
        voxel grid (the 3 layers keep the sites), for ``"paper_code"`` a strided map to a grid half as fine
        per layer. Built once per chunk and, through
        :data:`~sb3_pointcloud.common.sparse_conv.VOXEL_GRID_CACHE`, shared by encoders given the same
        points."""
        b, n, _ = points.shape
        per_chunk = b if points.device.type != "cpu" else max(1, SPARSE_CHUNK_POINTS // max(1, n))
        # grids made under inference_mode hold inference tensors, which autograd outside it refuses
        params = (
            self.voxel_size,
            per_chunk,
            self.arch,
            len(self.convs),
            points.device,
            th.is_inference_mode_enabled(),
        )
        chunks = sc.VOXEL_GRID_CACHE.lookup(points, params)
        start = chunks[-1][0].stop if chunks else 0
        if start < b:
            chunks = list(chunks)
            for a in range(start, b, per_chunk):
                rows = slice(a, min(a + per_chunk, b))
                grid = self.voxel_grid(points[rows])
                chunks.append((rows, grid, self._levels(grid)))
            sc.VOXEL_GRID_CACHE.store(points, params, chunks)
        return chunks

    def _levels(self, grid: sc.VoxelGrid) -> list[tuple[sc.KernelMap, sc.VoxelGrid]]:
        if self.arch == "paper_text":
            return [(sc.build_kernel_map(grid, 3), grid)]
        levels = []
        for _ in self.convs:
            coarse = sc.downsample(grid, 2)
            levels.append((sc.build_strided_kernel_map(grid, coarse, 4, 2), coarse))
            grid = coarse
        return levels

    def forward(self, observations: th.Tensor) -> th.Tensor:
        check_batch_shape(observations, self._observation_space, type(self).__name__, any_num_points=True)
        if self.backend == "spconv":
            return self._spconv_forward(observations)
        with autocast(self.mixed_precision, observations.device):
            pooled = [
                self._encode_chunk(observations[rows], grid, levels)
                for rows, grid, levels in self.chunk_grids(observations)
            ]
            return self.head(th.cat(pooled)).float()

    def _encode_chunk(
        self, points: th.Tensor, grid: sc.VoxelGrid, levels: list[tuple[sc.KernelMap, sc.VoxelGrid]]
    ) -> th.Tensor:
        """Global max-pooled conv features of one chunk of samples, ``(b, conv_dims[-1])``."""
        x = self.pool_voxels(points, grid)
        last = len(self.convs) - 1
        for i, (conv, norm) in enumerate(zip(self.convs, self.norms, strict=True)):
            kmap, grid = levels[min(i, len(levels) - 1)]
            x = norm(conv(x, kmap))
            if i < last or self.arch == "paper_code":  # the released SparseCNN has a ReLU after every conv
                x = x.relu_()
        return sc.sample_max(x, grid)

    def _spconv_forward(self, observations: th.Tensor) -> th.Tensor:
        grid, x = self.voxelize(observations)
        t = sc.spconv_tensor(x, grid)
        last = len(self.convs) - 1
        for i, (conv, norm) in enumerate(zip(self.convs, self.norms, strict=True)):
            t = conv(t)
            f = norm(t.features)
            t = t.replace_feature(f.relu() if i < last else f)
        return self.head(_segment_max(t.features, t.indices[:, 0].long(), grid.batch_size))


def point_keys(points: th.Tensor) -> th.Tensor:
    """A 64-bit hash of every point's float32 bit patterns and sample index, ``(B * N,)``: equal points of
    one sample get equal keys (a collision, of probability ~1e-8 for 10^6 points, would merge two points)."""
    b, n, c = points.shape
    bits = points.detach().float().contiguous().view(th.int32).long().reshape(b * n, c)
    multipliers = th.tensor(_HASH_MULTIPLIERS[: c + 1], dtype=th.long, device=points.device)
    sample = th.arange(b, device=points.device).repeat_interleave(n)
    return (bits * multipliers[1:]).sum(dim=1) + sample * multipliers[0]


def distinct_point_weights(points: th.Tensor) -> th.Tensor:
    """``1 / (copies of the point in its sample)`` for every point of ``(B, N, C)`` clouds, ``(B, N)``: the
    weights that make a sum over points a sum over distinct points (padding repeats points)."""
    b, n, _ = points.shape
    _, inverse, counts = th.unique(point_keys(points), return_inverse=True, return_counts=True)
    return (1.0 / counts[inverse].to(points.dtype)).reshape(b, n)


def first_copies(points: th.Tensor) -> th.Tensor:
    """``(B, N)`` bool: the first of the copies of every distinct point of each sample (padding repeats
    points; which copy is first does not matter, they are equal)."""
    b, n, _ = points.shape
    _, inverse = th.unique(point_keys(points), return_inverse=True)
    index = th.arange(b * n, device=points.device)
    first = th.full((int(inverse.max()) + 1,), b * n, device=points.device).scatter_reduce_(
        0, inverse, index, "amin"
    )
    mask = th.zeros(b * n, dtype=th.bool, device=points.device)
    mask[first] = True
    return mask.reshape(b, n)


#: Odd 63-bit multipliers of the point hash (fixed, so results are reproducible)
_HASH_MULTIPLIERS = [
    int(v) | 1
    for v in th.randint(1, 2**62, (256,), generator=th.Generator().manual_seed(2306_06799)).tolist()
]


def _segment_max(values: th.Tensor, index: th.Tensor, num_segments: int) -> th.Tensor:
    """Max of the rows of ``values`` per segment ``index`` (every segment non-empty)."""
    out = values.new_zeros(num_segments, values.shape[1])
    return out.scatter_reduce(0, index[:, None].expand_as(values), values, "amax", include_self=False)


class DrQCNNExtractor(BaseFeaturesExtractor):
    """The convolutional encoder of DrQ: 4 conv 3x3 layers with 32 channels (the first with stride 2), ReLU,
    flatten, Linear + LayerNorm (+ tanh as in DrQ's code).

    Pixels are scaled to [0, 1] by SB3's preprocessing (``normalize_images=True``), i.e. the ``obs / 255``
    of DrQ. Expects channels-first images (SB3 transposes channels-last ones with ``VecTransposeImage``).

    Paper: https://arxiv.org/abs/2306.06799 (2D baseline), DrQ: https://arxiv.org/abs/2004.13649

    :param observation_space: an image ``Box((C, H, W))`` (RGB: 3 channels, RGB-D: 4, times frame stack).
    :param features_dim: output features.
    :param num_filters: channels of every conv layer.
    :param output_tanh: apply ``tanh`` after the LayerNorm, as DrQ's encoder does.
    :param normalized_image: the images are already floats in [0, 1] (skips the uint8 check).
    :param mixed_precision: ``"bf16"``: convolutions and the head under bf16 autocast, fp32 output;
        ``"auto"``: bf16 for batches on a CPU with bf16 matrix units (AMX / AVX512-BF16: a DrQ update 2.2x
        faster, learning no worse on PlaNet-100k cheetah-run, docs/results.md), fp32 elsewhere;
        ``None``: fp32.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        features_dim: int = 50,
        num_filters: int = 32,
        output_tanh: bool = True,
        normalized_image: bool = False,
        mixed_precision: str | None = None,
    ):
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 3:
            raise ValueError(
                f"DrQCNNExtractor takes a channels-first image Box((C, H, W)), got {observation_space}; "
                "use PointNetExtractor or SparseConvExtractor for point clouds"
            )
        if not is_image_space(observation_space, check_channels=False, normalized_image=normalized_image):
            raise ValueError(
                f"DrQCNNExtractor expects uint8 images in [0, 255], got {observation_space} "
                "(pass normalized_image=True for float images in [0, 1])"
            )
        super().__init__(observation_space, features_dim)
        self.requested_precision = check_mixed_precision(mixed_precision, allow_auto=True)
        self.mixed_precision = None if mixed_precision == AUTO_PRECISION else mixed_precision
        c = observation_space.shape[0]
        self.convs = nn.Sequential(
            nn.Conv2d(c, num_filters, 3, stride=2),
            nn.ReLU(),
            nn.Conv2d(num_filters, num_filters, 3, stride=1),
            nn.ReLU(),
            nn.Conv2d(num_filters, num_filters, 3, stride=1),
            nn.ReLU(),
            nn.Conv2d(num_filters, num_filters, 3, stride=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        # Size the head with a dummy forward pass, as SB3 does
        with th.no_grad():
            n_flatten = self.convs(th.zeros(1, *observation_space.shape)).shape[1]
        layers: list[nn.Module] = [nn.Linear(n_flatten, features_dim), nn.LayerNorm(features_dim)]
        if output_tanh:
            layers.append(nn.Tanh())
        self.head = nn.Sequential(*layers)

    def conv_features(self, observations: th.Tensor) -> th.Tensor:
        """The flattened conv features, ``(B, n_flatten)`` in ``(C, H, W)`` order. On CPU the convolutions
        run channels-last (the input and each weight, a few KB, reordered per call): oneDNN's NHWC kernels
        are 1.2x (fp32) to 1.4x (bf16) faster forward and backward at 32 x 9 x 84 x 84 on one core, with the
        same numbers to rounding; the parameters keep their layout."""
        if observations.device.type != "cpu":
            return self.convs(observations)
        h = observations.contiguous(memory_format=th.channels_last)
        for layer in self.convs:
            if isinstance(layer, nn.Conv2d):
                weight = layer.weight.contiguous(memory_format=th.channels_last)
                h = layer._conv_forward(h, weight, layer.bias)
            elif isinstance(layer, nn.Flatten):
                h = layer(h.contiguous())  # back to (C, H, W) order, as the head was sized
            else:
                h = layer(h)
        return h

    def forward(self, observations: th.Tensor) -> th.Tensor:
        check_batch_shape(observations, self._observation_space, type(self).__name__)
        if self.requested_precision == AUTO_PRECISION:  # per batch device, as PointNetExtractor
            self.mixed_precision = resolve_auto_precision(observations.device)[0]
        with autocast(self.mixed_precision, observations.device):
            features = self.head(self.conv_features(observations))
        return features.float()
