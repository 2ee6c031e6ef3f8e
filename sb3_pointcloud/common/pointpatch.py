"""Point-patch transformers over space and time: ``"pointpatch"`` and ``"pointpatch_st"``.

PointPatchRL (Gyenes et al., CoRL 2024, https://arxiv.org/abs/2410.18800) tokenises a cloud into patches:

1. farthest-point-sampled centres (:func:`farthest_point_sampling`, batched, deterministic);
2. the ``k`` nearest points of each centre (:func:`knn_patches`), in coordinates relative to the centre
   (the other channels, rgb or segmentation, as they are);
3. a shared mini-PointNet per patch (per-point MLP, max over the patch) gives one token per patch, plus a
   learned embedding of the centre's position;
4. a small pre-LN transformer over the tokens, then a pooling to ``features_dim``.

:class:`PointPatchExtractor` does this on one cloud (a stacked cloud counts as one, its one-hot frame ids
as channels). :class:`SpatioTemporalPointPatchExtractor` answers the open problem of "On the Efficacy of
3D Point Cloud Reinforcement Learning" (https://arxiv.org/abs/2306.06799, multi-frame stacking): it
tokenises each frame of the package's stacked layout ``(B, k*N, C + k)`` alone, adds a learned embedding
of the frame's time to its tokens, and attends over the tokens of all frames together, so a patch of the
target in frame ``t`` can attend to the target's patch in frame ``t - 1`` by content, not by nearest
position.

Both are invariant to the order of points and to padding by repetition (repeated points are dropped
from the patches, and the first centre is the distinct point farthest from the distinct points' centroid);
the shift augmentation reaches them through the centres (the patch-local coordinates cancel it).
"""

from __future__ import annotations

import weakref
from collections.abc import Callable, Mapping, Sequence

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn
from torch.nn import functional as F

from sb3_pointcloud.common.precision import autocast, check_mixed_precision
from sb3_pointcloud.common.preprocessing import check_batch_shape
from sb3_pointcloud.common.temporal import frame_layout, split_frames
from sb3_pointcloud.common.torch_layers import first_copies, mlp_ln, samples_per_chunk

POINTPATCH_URL = "https://arxiv.org/abs/2410.18800"


def farthest_point_sampling(xyz: th.Tensor, num_centres: int, valid: th.Tensor | None = None) -> th.Tensor:
    """Indices ``(B, m)`` of ``m`` farthest-point-sampled centres of ``(B, N, 3)`` points, batched (one
    Python step per centre, none per sample) and deterministic: the first centre is the valid point farthest
    from the valid points' centroid, each next one the valid point farthest from the centres so far.
    Points with ``valid`` false (repeated copies) are never chosen; once every distinct point is a centre,
    the last one repeats.

    :param xyz: ``(B, N, 3)`` coordinates.
    :param num_centres: ``m``.
    :param valid: ``(B, N)`` bool, or ``None`` (all valid).
    """
    b, n, _ = xyz.shape
    xyz = xyz.detach().float()
    if valid is None:
        valid = th.ones(b, n, dtype=th.bool, device=xyz.device)
    weights = valid.float()[..., None]
    centroid = (xyz * weights).sum(dim=1, keepdim=True) / weights.sum(dim=1, keepdim=True).clamp_min(1.0)
    xyz = xyz - centroid  # centred: squared distances keep their precision far from the origin
    invalid = th.where(valid, 0.0, -th.inf)
    current = ((xyz**2).sum(dim=-1) + invalid).argmax(dim=1)
    # one coordinate plane per axis, (3, B, N): each step's squared distances are then three contiguous
    # elementwise passes (a sum over a last axis of 3 is 4x slower); invalid points start at -inf
    planes = xyz.permute(2, 0, 1).contiguous()
    flat = planes.reshape(3, b * n)
    offsets = th.arange(b, device=xyz.device) * n
    distance = th.where(valid, th.inf, -th.inf)
    chosen = []
    for _ in range(num_centres):
        chosen.append(current)
        centre = flat[:, current + offsets]  # (3, B)
        th.minimum(distance, (planes - centre[:, :, None]).square_().sum(dim=0), out=distance)
        current = distance.argmax(dim=1)
    return th.stack(chosen, dim=1)


def knn_patches(xyz: th.Tensor, centres: th.Tensor, k: int, valid: th.Tensor | None = None) -> th.Tensor:
    """Indices ``(B, m, k)`` of the ``k`` nearest valid points of every centre (the centre itself first).
    Where a sample has fewer than ``k`` valid points, the remaining slots repeat the nearest one, so a
    max over the patch sees each point once or more, never an invalid one.

    :param xyz: ``(B, N, 3)`` points.
    :param centres: ``(B, m, 3)`` patch centres.
    :param k: points per patch.
    :param valid: ``(B, N)`` bool, or ``None``.
    """
    offset = centres.detach().float().mean(dim=1, keepdim=True)  # centred, as farthest_point_sampling
    distance = th.cdist(centres.detach().float() - offset, xyz.detach().float() - offset)  # (B, m, N)
    if valid is not None:
        distance = distance.masked_fill(~valid[:, None, :], th.inf)
    k = min(k, xyz.shape[1])
    nearest, index = distance.topk(k, dim=-1, largest=False)
    return th.where(th.isinf(nearest), index[..., :1], index)


#: On CPU, point rows (patches x points per patch) per chunk of the patch MLP (:func:`samples_per_chunk`): a
#: chunk's activations stay in cache and reuse the allocator's blocks (one pass over a batch's 32k rows needs
#: 8 MB blocks, which a cold allocator faults in: ~4x slower then; in a warm training process the chunks save
#: ~3% of the update).
CPU_CHUNK_ROWS = 8192


class _PatchMax(th.autograd.Function):
    """``amax`` over dim 2 with a leaner backward: the gradient goes to the winners, shared evenly among
    ties (as ``amax``'s, which are copies of one point here). On CPU this is ~3x faster than ``max``
    (whose indices cost ~20x ``amax``) and than ``amax``'s own autograd (both ~8 ms forward + backward
    on ``(128, 16, 16, 64)``, this ~2.7 ms): the winner mask is written as floats directly."""

    @staticmethod
    def forward(ctx: th.autograd.function.FunctionCtx, features: th.Tensor) -> th.Tensor:
        values = features.amax(dim=2)
        ctx.save_for_backward(features, values)
        return values

    @staticmethod
    def backward(ctx: th.autograd.function.FunctionCtx, grad: th.Tensor) -> th.Tensor:
        features, values = ctx.saved_tensors  # type: ignore[attr-defined]
        winners = th.eq(features, values.unsqueeze(2), out=th.empty_like(features))
        return winners.mul_((grad / winners.sum(dim=2)).unsqueeze(2))


class _NarrowInputLinear(th.autograd.Function):
    """``F.linear`` whose weight gradient is computed as ``(x^T g)^T`` instead of autograd's ``g^T x``: the
    same numbers, ~5x faster on CPU when ``x`` has few columns over many rows (MKL's ``g^T x`` with a
    6-column result on 32768 rows takes 2.6 ms, ``x^T g`` 0.5 ms). No gradient for ``x`` (the patch
    coordinates)."""

    @staticmethod
    def forward(
        ctx: th.autograd.function.FunctionCtx, x: th.Tensor, weight: th.Tensor, bias: th.Tensor | None
    ) -> th.Tensor:
        ctx.save_for_backward(x)
        ctx.has_bias = bias is not None  # type: ignore[attr-defined]
        return F.linear(x, weight, bias)

    @staticmethod
    def backward(
        ctx: th.autograd.function.FunctionCtx, grad: th.Tensor
    ) -> tuple[None, th.Tensor, th.Tensor | None]:
        (x,) = ctx.saved_tensors  # type: ignore[attr-defined]
        rows_x, rows_grad = x.reshape(-1, x.shape[-1]), grad.reshape(-1, grad.shape[-1])
        weight_grad = (rows_x.t().to(grad.dtype) @ rows_grad).t()
        bias_grad = rows_grad.sum(dim=0) if ctx.has_bias else None  # type: ignore[attr-defined]
        return None, weight_grad, bias_grad


def narrow_input_linear(x: th.Tensor, layer: nn.Module) -> th.Tensor:
    """``layer(x)`` (an ``nn.Linear``) for an input without gradient and with few channels (see
    :class:`_NarrowInputLinear`)."""
    assert isinstance(layer, nn.Linear)
    if not th.is_grad_enabled() or x.requires_grad:
        return layer(x)
    weight: th.Tensor = layer.weight
    bias: th.Tensor | None = layer.bias
    if th.is_autocast_enabled(x.device.type):  # autocast does not reach into a Function: cast as it would
        dtype = th.get_autocast_dtype(x.device.type)
        x, weight = x.to(dtype), weight.to(dtype)
        bias = None if bias is None else bias.to(dtype)
    return _NarrowInputLinear.apply(x, weight, bias)


def patch_max(features: th.Tensor) -> th.Tensor:
    """Max over the points of each patch, ``(B, m, k, C) -> (B, m, C)``."""
    if not th.is_grad_enabled() or not features.requires_grad:
        return features.amax(dim=2)
    return _PatchMax.apply(features)


class PatchTokenizer(nn.Module):
    """A cloud ``(B, N, C)`` to ``m`` patch tokens ``(B, m, width)`` and their centres ``(B, m, 3)``:
    farthest-point centres, kNN patches in centre-relative coordinates (other channels as they are), a
    shared mini-PointNet (per-point MLP with LayerNorm + ReLU, max over the patch) and a learned embedding
    of the centre's position. PointPatchRL: https://arxiv.org/abs/2410.18800

    :param in_channels: ``C`` (xyz first).
    :param num_patches: ``m``.
    :param patch_size: points per patch ``k``.
    :param mlp_dims: widths of the mini-PointNet.
    :param width: token width.
    """

    def __init__(
        self, in_channels: int, num_patches: int, patch_size: int, mlp_dims: Sequence[int], width: int
    ):
        super().__init__()
        self.num_patches, self.patch_size = num_patches, patch_size
        self.point_mlp = mlp_ln(in_channels, [*mlp_dims, width])
        self.centre_embedding = nn.Sequential(nn.Linear(3, width), nn.GELU(), nn.Linear(width, width))

    def group(self, points: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """``(centre indices (B, m), patch indices (B, m, k))`` of ``(B, N, C)`` clouds: a function of the
        input only (no gradient)."""
        with th.no_grad():
            valid = first_copies(points)
            centre_index = farthest_point_sampling(points[..., :3], self.num_patches, valid)
            rows = th.arange(points.shape[0], device=points.device)[:, None]
            centres = points[rows, centre_index, :3]
            return centre_index, knn_patches(points[..., :3], centres, self.patch_size, valid)

    def forward(
        self,
        points: th.Tensor,
        grouping: tuple[th.Tensor, th.Tensor] | None = None,
        patch_tokens: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """Tokens ``(B, m, width)`` and centres ``(B, m, 3)``; ``grouping``: :meth:`group`'s result for these
        points, if already known; ``patch_tokens``: :meth:`patch_tokens` of these points, if already known
        (those of the un-translated points: they are translation invariant)."""
        centre_index, patch_index = grouping if grouping is not None else self.group(points)
        if patch_tokens is None:
            patch_tokens = self.patch_tokens(points, centre_index, patch_index)
        centres = points[th.arange(points.shape[0], device=points.device)[:, None], centre_index, :3]
        embedding = self.centre_embedding[1:](narrow_input_linear(centres, self.centre_embedding[0]))
        return patch_tokens + embedding, centres

    def patch_tokens(self, points: th.Tensor, centre_index: th.Tensor, patch_index: th.Tensor) -> th.Tensor:
        """The mini-PointNet's token of every patch, ``(B, m, width)``, without the centre embedding: a
        function of the centred coordinates (and other channels) only, so the same for a translated cloud."""
        b, n, c = points.shape
        centres = points[th.arange(b, device=points.device)[:, None], centre_index, :3]  # (B, m, 3)
        # the patches as rows of the flat points (index_select: 2.5x faster than advanced indexing + cat on
        # CPU), then in place (a fresh copy, no gradient) in centre-relative coordinates: (B * m, k, C)
        offsets = (th.arange(b, device=points.device) * n).view(b, 1, 1)
        local = points.reshape(b * n, c).index_select(0, (patch_index + offsets).reshape(-1))
        local = local.view(*patch_index.shape, c)
        local[..., :3] -= centres[:, :, None]
        patches = local.reshape(-1, *local.shape[2:])
        # the last layer's bias is added after the max (max_k(h_k W^T) + b, the same numbers): on CPU an
        # addmm first copies the bias into all B x m x k output rows, and its gradient sums over them
        last = self.point_mlp[-1]
        assert isinstance(last, nn.Linear)  # mlp_ln ends with its Linear (no activation)
        # on CPU in chunks of patches whose activations stay in cache
        chunks = patches.split(samples_per_chunk(patches, cpu_points=CPU_CHUNK_ROWS), dim=0)
        tokens = th.cat([self._max_over_patch(chunk, last.weight) for chunk in chunks])
        return tokens.view(b, -1, last.out_features) + last.bias.to(tokens.dtype)

    def _max_over_patch(self, patches: th.Tensor, last_weight: th.Tensor) -> th.Tensor:
        """``max_k(h_k W^T)`` of ``(P, k, C)`` centred patches: ``(P, width)`` (the last bias not added). On
        rows ``(P * k, C)``: the MLP's Linear / LayerNorm run ~30% faster on 2D than on 4D inputs."""
        p, k, c = patches.shape
        hidden = narrow_input_linear(patches.reshape(p * k, c), self.point_mlp[0])
        features = F.linear(self.point_mlp[1:-1](hidden), last_weight)
        return patch_max(features.view(1, p, k, -1))[0]


def _leading_rows_of(points: th.Tensor, base: th.Tensor) -> bool:
    """Whether ``points`` is ``base`` or a leading slice of its rows (the same storage, strides, dtype and row
    shape)."""
    return base is points or (
        points.data_ptr() == base.data_ptr()
        and points.stride() == base.stride()
        and points.shape[1:] == base.shape[1:]
        and points.dtype == base.dtype
    )


class GroupingCache:
    """The patch groupings of the last few observation tensors, so that encoders which see the same points
    group them once: DrQ encodes the next observations with the online and the target encoder, and the
    first rows of the augmented observations again for the actor. A hit needs the same tensor object, or a
    leading slice of it (same storage and strides), whose xyz equal the stored copy (``torch.equal``).

    :meth:`note_copies` goes further: DrQ's ``K`` (or ``M``) augmented copies of a batch under a *rigid*
    augmentation (a shift or z-rotation per sample, colour jitter) have the distances, point order and
    copies of the batch itself, so their grouping by distance is the batch's, repeated: it is computed on
    the ``B`` source rows once instead of on the ``K * B`` copies. Under a *translation* (the shift) their
    patches in centred coordinates are the batch's too (:meth:`translated_source`), so the extractors
    encode the patches of the ``B`` source rows once and add the centre embeddings of each copy.

    :param size: tensors remembered.
    """

    def __init__(self, size: int = 6):
        self.size = size
        self._entries: list[tuple[weakref.ref, tuple, th.Tensor, tuple[th.Tensor, ...]]] = []
        self._copies: list[tuple[weakref.ref, weakref.ref, int, bool]] = []

    def note_copies(self, copies: th.Tensor, source: th.Tensor, n: int, translation: bool = False) -> None:
        """Declare ``copies`` (``(n * B, ...)``) ``n`` rigidly augmented copies of ``source`` (``(B, ...)``),
        stacked along the batch axis: their groupings are then ``source``'s, repeated; with
        ``translation``, each copy is ``source`` translated (xyz only, one offset per sample). The caller
        vouches for it (DrQ asks its augmentation's ``rigid`` and ``translation``)."""
        if copies is source or copies.shape[0] != n * source.shape[0]:
            return
        self._copies = [c for c in self._copies if c[0]() is not None and c[1]() is not None][-self.size :]
        self._copies.append((weakref.ref(copies), weakref.ref(source), n, translation))

    def _source_of(self, points: th.Tensor) -> tuple[th.Tensor, int] | None:
        for copies_ref, source_ref, n, _ in self._copies:
            copies, source = copies_ref(), source_ref()
            if copies is points and source is not None:
                return source, n
        return None

    def translated_source(self, points: th.Tensor) -> tuple[th.Tensor, int] | None:
        """``(source, n)`` where ``points`` are ``n`` noted translated copies of ``source``, or their first
        ``r <= B`` rows (``source[:r]``, 1), else ``None``."""
        rows = points.shape[0]
        for copies_ref, source_ref, n, translation in self._copies:
            copies, source = copies_ref(), source_ref()
            if not translation or copies is None or source is None:
                continue
            if copies is points:
                return source, n
            if rows <= source.shape[0] and _leading_rows_of(points, copies):
                return source[:rows], 1
        return None

    def get(
        self, points: th.Tensor, params: tuple, compute: Callable[[th.Tensor], tuple[th.Tensor, ...]]
    ) -> tuple:
        """The grouping of ``(B, ...)`` ``points`` under ``params``: cached, or ``compute(points)``'s
        (stored); for noted copies, their source's grouping repeated."""
        self._entries = [e for e in self._entries if e[0]() is not None]
        rows = points.shape[0]
        for ref, key, xyz, value in self._entries:
            base = ref()
            if base is None or key != params or rows > base.shape[0]:
                continue
            if _leading_rows_of(points, base) and th.equal(xyz[:rows], points[..., :3]):
                return tuple(v[:rows] for v in value)
        noted = self._source_of(points)
        if noted is not None:
            source, n = noted
            value = tuple(v.repeat(n, *[1] * (v.dim() - 1)) for v in self.get(source, params, compute))
        else:
            value = compute(points)
        entry = (weakref.ref(points), params, points[..., :3].detach().clone(), value)
        self._entries = [entry, *self._entries][: self.size]
        return value


def note_rigid_copies(
    copies: th.Tensor | Mapping[str, th.Tensor],
    source: th.Tensor | Mapping[str, th.Tensor],
    n: int,
    translation: bool = False,
) -> None:
    """:meth:`GroupingCache.note_copies` for :data:`GROUPING_CACHE`, also for Dict observations (each
    tensor entry with its source entry)."""
    if isinstance(copies, Mapping) and isinstance(source, Mapping):
        for key, value in copies.items():
            if isinstance(value, th.Tensor) and isinstance(source.get(key), th.Tensor):
                GROUPING_CACHE.note_copies(value, source[key], n, translation)
    elif isinstance(copies, th.Tensor) and isinstance(source, th.Tensor):
        GROUPING_CACHE.note_copies(copies, source, n, translation)


#: Shared by every point-patch extractor of the process.
GROUPING_CACHE = GroupingCache()


def transformer(width: int, heads: int, layers: int) -> nn.TransformerEncoder:
    """A small pre-LN transformer encoder (no dropout: RL batches are small and noisy already)."""
    layer = nn.TransformerEncoderLayer(
        width,
        heads,
        dim_feedforward=2 * width,
        dropout=0.0,
        activation="gelu",
        batch_first=True,
        norm_first=True,
    )
    return nn.TransformerEncoder(layer, layers, norm=nn.LayerNorm(width), enable_nested_tensor=False)


def run_transformer(encoder: nn.TransformerEncoder, tokens: th.Tensor) -> th.Tensor:
    """``encoder(tokens)`` for :func:`transformer`'s pre-LN encoder, written out with its own parameters:
    the same function (tested against ``encoder(tokens)``) with less of ``nn.MultiheadAttention``'s
    dispatch around PyTorch's fused attention; on CPU ~15% faster forward and backward at the CPU sizes.

    :param encoder: built by :func:`transformer`.
    :param tokens: ``(B, T, width)``.
    """
    x = tokens
    b, t, width = x.shape
    for layer in encoder.layers:
        attention = layer.self_attn
        h = layer.norm1(x)
        qkv = F.linear(h, attention.in_proj_weight, attention.in_proj_bias)
        q, k, v = qkv.view(b, t, 3, attention.num_heads, -1).permute(2, 0, 3, 1, 4)  # (B, heads, T, d)
        heads = F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(b, t, width)
        x = x + attention.out_proj(heads)
        x = x + layer.linear2(F.gelu(layer.linear1(layer.norm2(x))))
    assert encoder.norm is not None
    return encoder.norm(x)


class _PointPatchBase(BaseFeaturesExtractor):
    tokenizer: PatchTokenizer

    def __init__(
        self, observation_space: spaces.Space, features_dim: int, width: int, mixed_precision: str | None
    ):
        super().__init__(observation_space, features_dim)
        self.mixed_precision = check_mixed_precision(mixed_precision)
        # max and mean over the tokens (both invariant to their order), then Linear + LayerNorm
        self.head = nn.Sequential(nn.Linear(2 * width, features_dim), nn.LayerNorm(features_dim))

    def grouping_params(self, observations: th.Tensor) -> tuple:
        """What a cached grouping must match (groupings made under inference_mode hold inference tensors,
        which autograd outside it refuses)."""
        tok = self.tokenizer
        return (type(self).__name__, tok.num_patches, tok.patch_size, th.is_inference_mode_enabled())

    def pool(self, tokens: th.Tensor) -> th.Tensor:
        return self.head(th.cat([tokens.amax(dim=1), tokens.mean(dim=1)], dim=-1)).float()

    def translated_patch_tokens(self, observations: th.Tensor) -> th.Tensor | None:
        """For noted translated copies (:meth:`GroupingCache.translated_source`), their patch tokens: their
        source's (encoded once, with autograd), repeated; otherwise ``None``."""
        translated = GROUPING_CACHE.translated_source(observations)
        if translated is None:
            return None
        source, n = translated
        tokens = self.source_patch_tokens(source)
        return tokens.repeat(n, *[1] * (tokens.dim() - 1))

    def source_patch_tokens(self, observations: th.Tensor) -> th.Tensor:
        """:meth:`PatchTokenizer.patch_tokens` of observations, in the layout the tokenizer reads."""
        raise NotImplementedError


class PointPatchExtractor(_PointPatchBase):
    """Point-patch transformer on one cloud (PointPatchRL, https://arxiv.org/abs/2410.18800): ``num_patches``
    farthest-point centres, kNN patches of ``patch_size`` points in centre-relative coordinates, a shared
    mini-PointNet per patch plus a learned centre embedding, ``layers`` pre-LN transformer layers, max and
    mean over the tokens, Linear + LayerNorm. A stacked cloud is one cloud here (its one-hot frame ids are
    channels); :class:`SpatioTemporalPointPatchExtractor` tokenises each frame alone.

    CPU-sized defaults (32 patches of 32 points, width 64, 2 layers of 4 heads). To scale up, as PointPatchRL
    does on a GPU: ``num_patches=64-128, patch_size=32, width=128-384, layers=4-6, heads=4-6`` (``width``
    divisible by ``heads``).

    :param observation_space: a point-cloud ``Box((N, C))``, xyz first.
    :param features_dim: output features.
    :param num_patches: patches (centres) per cloud.
    :param patch_size: points per patch.
    :param mlp_dims: hidden widths of the mini-PointNet (its output is ``width``).
    :param width: token width.
    :param heads: attention heads.
    :param layers: transformer layers.
    :param mixed_precision: ``"bf16"`` runs the encoder under bf16 autocast (fp32 weights and outputs);
        ``None``: fp32.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        features_dim: int = 50,
        num_patches: int = 32,
        patch_size: int = 32,
        mlp_dims: Sequence[int] = (32,),
        width: int = 64,
        heads: int = 4,
        layers: int = 2,
        mixed_precision: str | None = None,
    ):
        space, _ = frame_layout(observation_space, type(self).__name__)
        super().__init__(observation_space, features_dim, width, mixed_precision)
        self.tokenizer = PatchTokenizer(space.shape[1], num_patches, patch_size, mlp_dims, width)
        self.transformer = transformer(width, heads, layers)

    def grouping(self, observations: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Centre and patch indices of observations (cached)."""
        return GROUPING_CACHE.get(observations, self.grouping_params(observations), self.tokenizer.group)

    def source_patch_tokens(self, observations: th.Tensor) -> th.Tensor:
        return self.tokenizer.patch_tokens(observations, *self.grouping(observations))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        check_batch_shape(observations, self._observation_space, type(self).__name__, any_num_points=True)
        grouping = self.grouping(observations)
        with autocast(self.mixed_precision, observations.device):
            patch_tokens = self.translated_patch_tokens(observations)
            tokens, _ = self.tokenizer(observations, grouping, patch_tokens)
            return self.pool(run_transformer(self.transformer, tokens))


class SpatioTemporalPointPatchExtractor(_PointPatchBase):
    """Point-patch transformer across space and time: each of the ``k`` frames of the stacked layout
    ``(B, k*N, C + k)`` (oldest first) is tokenised alone into ``num_patches`` patch tokens (as
    :class:`PointPatchExtractor`, its one-hot id dropped), every token gets a learned embedding of its
    frame's time, and the transformer attends over the ``k * num_patches`` tokens of all frames together:
    a patch in one frame attends to the patches of the other frames by content. Time order matters
    (reversing the frames changes the output); the order of points within a frame does not.

    Beside the one-hot stacking of https://arxiv.org/abs/2306.06799 and PointPatchRL's single-frame
    tokens (https://arxiv.org/abs/2410.18800).

    :param observation_space: a stacked ``PointCloudBox((k*N, C + k))`` (a plain ``Box`` is one frame).
    :param features_dim: output features.
    :param num_patches: patches per frame.
    :param patch_size: points per patch.
    :param mlp_dims: hidden widths of the mini-PointNet.
    :param width: token width.
    :param heads: attention heads.
    :param layers: transformer layers.
    :param mixed_precision: ``"bf16"`` or ``None``, as for :class:`PointPatchExtractor`.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        features_dim: int = 50,
        num_patches: int = 16,
        patch_size: int = 32,
        mlp_dims: Sequence[int] = (32,),
        width: int = 64,
        heads: int = 4,
        layers: int = 2,
        mixed_precision: str | None = None,
    ):
        _, self.layout = frame_layout(observation_space, type(self).__name__)
        super().__init__(observation_space, features_dim, width, mixed_precision)
        channels = len(self.layout.frame_channels)
        self.tokenizer = PatchTokenizer(channels, num_patches, patch_size, mlp_dims, width)
        self.time_embedding = nn.Parameter(th.zeros(self.layout.frame_stack, 1, width))
        nn.init.normal_(self.time_embedding, std=0.02)
        self.transformer = transformer(width, heads, layers)

    def frames(self, observations: th.Tensor) -> th.Tensor:
        """The ``(B * k, N, C)`` frames of stacked ``(B, k * N, C + k)`` observations (ids dropped)."""
        frames = split_frames(observations, self.layout)  # (B, k, N, C)
        return frames.reshape(-1, *frames.shape[2:])

    def group(self, observations: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Per sample, ``(B, k, m)`` centre and ``(B, k, m, p)`` patch indices of every frame."""
        b, k = observations.shape[0], self.layout.frame_stack
        centre_index, patch_index = self.tokenizer.group(self.frames(observations))
        return centre_index.reshape(b, k, -1), patch_index.reshape(b, k, *patch_index.shape[1:])

    def frame_grouping(self, observations: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """:meth:`group` (cached) per frame: ``(B * k, m)`` centre and ``(B * k, m, p)`` patch indices."""
        centre_index, patch_index = GROUPING_CACHE.get(
            observations, self.grouping_params(observations), self.group
        )
        frames = observations.shape[0] * self.layout.frame_stack
        return centre_index.reshape(frames, -1), patch_index.reshape(frames, *patch_index.shape[2:])

    def source_patch_tokens(self, observations: th.Tensor) -> th.Tensor:
        return self.tokenizer.patch_tokens(self.frames(observations), *self.frame_grouping(observations))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        check_batch_shape(observations, self._observation_space, type(self).__name__)
        frames = self.frames(observations)  # (B * k, N, C)
        b, k = observations.shape[0], self.layout.frame_stack
        grouping = self.frame_grouping(observations)
        with autocast(self.mixed_precision, observations.device):
            patch_tokens = self.translated_patch_tokens(observations)
            tokens, _ = self.tokenizer(frames, grouping, patch_tokens)  # (B * k, m, width)
            tokens = tokens.reshape(b, k, -1, tokens.shape[-1]) + self.time_embedding
            return self.pool(run_transformer(self.transformer, tokens.reshape(b, -1, tokens.shape[-1])))
