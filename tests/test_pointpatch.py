"""Point-patch transformers (sb3_pointcloud.common.pointpatch): sampling and grouping against brute force,
invariances, time order, learning / save / load, the zoo command."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from envs import TINY, RandomCloudEnv, check_fresh_process_load
from gymnasium import spaces

from sb3_pointcloud.common.augmentations import make_augmentation
from sb3_pointcloud.common.extractors import PointCloudDictExtractor
from sb3_pointcloud.common.pointpatch import (
    GROUPING_CACHE,
    GroupingCache,
    PatchTokenizer,
    PointPatchExtractor,
    SpatioTemporalPointPatchExtractor,
    farthest_point_sampling,
    knn_patches,
    narrow_input_linear,
    patch_max,
    run_transformer,
    transformer,
)
from sb3_pointcloud.drq import DrQ
from sb3_pointcloud.pointcloud.layout import PointCloudBox, PointCloudLayout

SMALL = dict(num_patches=6, patch_size=5, width=16, heads=2, layers=1, mlp_dims=(8,))


def stacked_space(frames: int, n: int = 20) -> PointCloudBox:
    return PointCloudBox(PointCloudLayout(("x", "y", "z", "r", "g", "b"), n, frames))


def clouds(b: int, n: int, c: int = 6, seed: int = 0) -> th.Tensor:
    g = th.Generator().manual_seed(seed)
    return th.rand(b, n, c, generator=g, dtype=th.float64) * 2 - 1


def extractor_and_source(cls: type) -> tuple[spaces.Space, th.nn.Module, th.Tensor]:
    """A float64 extractor of ``cls`` and a batch of 3 two-frame clouds of 40 points (one-hot frame ids in
    channels 6-7) for it."""
    th.manual_seed(0)
    space = stacked_space(2) if cls is SpatioTemporalPointPatchExtractor else spaces.Box(-1, 1, (40, 8))
    source = clouds(3, 40, 8)
    source[..., 6:] = th.eye(2, dtype=th.float64).repeat_interleave(20, 0)
    return space, cls(space, **SMALL).double(), source


def test_farthest_point_sampling_matches_a_brute_force_loop():
    xyz = clouds(3, 40, 3)
    valid = th.rand(3, 40, generator=th.Generator().manual_seed(1)) > 0.3
    got = farthest_point_sampling(xyz, 8, valid)
    for b in range(3):
        points = [i for i in range(40) if valid[b, i]]
        centroid = xyz[b, points].mean(0)
        chosen = [max(points, key=lambda i: float(((xyz[b, i] - centroid) ** 2).sum()))]
        while len(chosen) < 8:
            chosen.append(
                max(points, key=lambda i: min(float(((xyz[b, i] - xyz[b, j]) ** 2).sum()) for j in chosen))
            )
        assert got[b].tolist() == chosen


def test_knn_patches_match_brute_force_and_skip_invalid_points():
    xyz = clouds(2, 30, 3, seed=2)
    valid = th.ones(2, 30, dtype=th.bool)
    valid[:, ::3] = False
    centres = xyz[:, :4]
    got = knn_patches(xyz, centres, 5, valid)
    for b in range(2):
        for m in range(4):
            d = ((xyz[b] - centres[b, m]) ** 2).sum(-1)
            d[~valid[b]] = float("inf")
            assert set(got[b, m].tolist()) == set(d.argsort()[:5].tolist())
    # fewer valid points than k: the slots repeat the nearest valid one
    few = th.zeros(1, 30, dtype=th.bool)
    few[0, :2] = True
    patch = knn_patches(xyz[:1], xyz[:1, :1], 5, few)
    assert set(patch.flatten().tolist()) <= {0, 1} and patch[0, 0, 0] == 0


def test_patch_max_gives_amax_values_and_gradients_with_and_without_autograd():
    """The tokenizer pools with its own ``amax`` autograd function (``patch_max``), its last bias added after
    the pool: the tokens and weight gradients of the plain mini-PointNet + ``amax``, with and without
    autograd, even where a patch holds copies of one point (ties)."""
    th.manual_seed(0)
    tokenizer = PatchTokenizer(6, num_patches=4, patch_size=8, mlp_dims=(8,), width=16).double()
    points = clouds(3, 12)
    points = th.cat(
        [points, points[:, :4]], dim=1
    )  # 4 repeated points, and only 12 distinct for 8-point patches
    grouping = tokenizer.group(points)
    with th.no_grad():
        without_grad, _ = tokenizer(points, grouping)
    with_grad, _ = tokenizer(points, grouping)
    th.testing.assert_close(with_grad, without_grad, rtol=0, atol=0)
    with_grad.square().sum().backward()
    got = {n: p.grad.clone() for n, p in tokenizer.named_parameters()}
    tokenizer.zero_grad()
    # the reference: amax's backward, with the same patches
    centre_index, patch_index = grouping
    rows = th.arange(3)[:, None]
    centres = points[rows, centre_index, :3]
    patches = points[rows[..., None], patch_index]
    local = th.cat([patches[..., :3] - centres[:, :, None], patches[..., 3:]], dim=-1)
    reference = tokenizer.point_mlp(local).amax(dim=2) + tokenizer.centre_embedding(centres)
    reference.square().sum().backward()
    for name, param in tokenizer.named_parameters():
        th.testing.assert_close(got[name], param.grad, msg=name)


def test_patch_max_gradient_passes_gradcheck_and_splits_ties_like_amax():
    x = th.randn(3, 4, 5, 6, dtype=th.float64, requires_grad=True)
    assert th.autograd.gradcheck(patch_max, (x,))
    tied = th.randn(2, 3, 5, 4, dtype=th.float64)
    tied[:, :, 1] = tied[:, :, 0]  # every patch holds a copy of its first point
    tied.requires_grad_()
    grad = th.randn(2, 3, 4, dtype=th.float64)
    (got,) = th.autograd.grad(patch_max(tied), tied, grad)
    (expected,) = th.autograd.grad(tied.amax(dim=2), tied, grad)
    th.testing.assert_close(got, expected, rtol=0, atol=0)


def test_narrow_input_linear_has_the_layers_output_and_weight_gradients():
    th.manual_seed(0)
    layer = th.nn.Linear(6, 8).double()
    x = th.randn(5, 7, 6, dtype=th.float64)
    got = narrow_input_linear(x, layer)
    expected = layer(x)
    th.testing.assert_close(got, expected)
    grad = th.randn_like(expected)
    grads = th.autograd.grad(got, [layer.weight, layer.bias], grad)
    for a, b in zip(grads, th.autograd.grad(expected, [layer.weight, layer.bias], grad), strict=True):
        th.testing.assert_close(a, b)
    with th.autocast("cpu", dtype=th.bfloat16):
        low = narrow_input_linear(x.float(), layer.float())
        assert low.dtype == layer.float()(x.float()).dtype == th.bfloat16


@pytest.mark.parametrize("heads", [1, 4])
def test_run_transformer_is_the_modules_own_forward_and_backward(heads):
    th.manual_seed(0)
    encoder = transformer(16, heads, 2).double()
    tokens = th.randn(3, 7, 16, dtype=th.float64, requires_grad=True)
    expected = encoder(tokens)
    got = run_transformer(encoder, tokens)
    th.testing.assert_close(got, expected)
    grads = th.autograd.grad(got.square().sum(), [tokens, *encoder.parameters()])
    reference = th.autograd.grad(expected.square().sum(), [tokens, *encoder.parameters()])
    for a, b in zip(grads, reference, strict=True):
        th.testing.assert_close(a, b)


def test_rigid_augmentations_are_marked_and_others_not():
    space = stacked_space(2)
    assert make_augmentation("shift+rotate+color", space).rigid
    for names in ("jitter", "dropout", "shift+jitter"):
        assert not make_augmentation(names, space).rigid
    assert not make_augmentation(th.nn.Identity(), space).rigid  # a module of the user's: not vouched for
    assert make_augmentation("shift", space).translation
    for names in ("rotate", "color", "shift+rotate", "shift+jitter"):
        assert not make_augmentation(names, space).translation
    assert not make_augmentation(th.nn.Identity(), space).translation


@pytest.mark.parametrize("cls", [PointPatchExtractor, SpatioTemporalPointPatchExtractor])
def test_translated_copies_encode_their_sources_patches_once_with_the_same_features_and_gradients(cls):
    """Under a shift, noted copies take their source's patch tokens (the mini-PointNet runs on the B source
    rows alone, once) plus their own shifted centres' embeddings: the copies' own features and gradients."""
    space, ext, source = extractor_and_source(cls)
    copies = make_augmentation("shift", space)(source.repeat(2, 1, 1))
    plain = copies.clone()  # the same values, not noted
    expected = ext(plain)
    expected_grads = th.autograd.grad(expected.square().sum(), list(ext.parameters()))
    encoded = []
    tokens_of = ext.source_patch_tokens
    ext.source_patch_tokens = lambda obs: encoded.append(obs) or tokens_of(obs)  # type: ignore[method-assign]
    GROUPING_CACHE.note_copies(copies, source, 2, translation=True)
    shared = ext(copies)
    assert len(encoded) == 1 and encoded[0] is source
    th.testing.assert_close(shared, expected)
    grads = th.autograd.grad(shared.square().sum(), list(ext.parameters()))
    for a, b in zip(grads, expected_grads, strict=True):
        th.testing.assert_close(a, b)
    # the actor's slice: the first copy's rows, from the source's first rows
    th.testing.assert_close(ext(copies[:2]), ext(plain[:2].clone()))
    assert encoded[-1].shape[0] == 2 and encoded[-1].data_ptr() == source.data_ptr()
    # rigid but not a translation (a rotation): each copy's own patches
    rotated = make_augmentation("rotate", space)(source.repeat(2, 1, 1))
    GROUPING_CACHE.note_copies(rotated, source, 2)
    count = len(encoded)
    th.testing.assert_close(ext(rotated), ext(rotated.clone()))
    assert len(encoded) == count


@pytest.mark.parametrize("cls", [PointPatchExtractor, SpatioTemporalPointPatchExtractor])
def test_rigid_copies_are_grouped_once_as_their_source(cls):
    """Noted copies under a shift + z-rotation get the source's grouping, repeated, computed on the source
    rows alone; it is the copies' own grouping (FPS and kNN see only distances)."""
    space, ext, source = extractor_and_source(cls)
    copies = make_augmentation("shift+rotate", space)(source.repeat(2, 1, 1))
    cache, seen = GroupingCache(), []

    def group(points: th.Tensor) -> tuple[th.Tensor, ...]:
        seen.append(points)
        return ext.tokenizer.group(points) if cls is PointPatchExtractor else ext.group(points)

    params = ext.grouping_params(copies)
    own = group(copies)
    seen.clear()
    cache.note_copies(copies, source, 2)
    shared = cache.get(copies, params, group)
    assert len(seen) == 1 and seen[0] is source
    for a, b in zip(shared, own, strict=True):
        assert th.equal(a, b)
    assert cache.get(copies[:3], params, group)[0].shape[0] == 3 and len(seen) == 1  # the actor's slice


def test_drq_notes_its_rigid_copies_only():
    env = RandomCloudEnv(n_points=24)
    shifted = DrQ("PointCloudPolicy", env, **TINY, augmentations="shift", K=2, M=2)
    obs = th.rand(4, *env.observation_space.shape)
    copies = shifted.augment_copies(obs, 2)
    assert GROUPING_CACHE._source_of(copies) == (obs, 2)
    assert GROUPING_CACHE.translated_source(copies) == (obs, 2)
    rotated = DrQ("PointCloudPolicy", env, **TINY, augmentations="rotate", K=2, M=2)
    copies = rotated.augment_copies(obs, 2)
    assert GROUPING_CACHE._source_of(copies) == (obs, 2) and GROUPING_CACHE.translated_source(copies) is None
    jittered = DrQ("PointCloudPolicy", env, **TINY, augmentations="jitter", K=2, M=2)
    assert GROUPING_CACHE._source_of(jittered.augment_copies(obs, 2)) is None


@pytest.mark.parametrize("cls", [PointPatchExtractor, SpatioTemporalPointPatchExtractor])
@pytest.mark.parametrize("frames", [1, 2])
def test_invariant_to_point_order_and_padding_within_frames(cls, frames):
    th.manual_seed(0)
    n, pad = 20, 9
    ext = cls(stacked_space(frames, n), **SMALL).double()
    padded_ext = cls(stacked_space(frames, n + pad), **SMALL).double()
    padded_ext.load_state_dict(ext.state_dict())
    x = clouds(2, frames * n, 6 + frames if frames > 1 else 6)
    if frames > 1:
        x[..., 6:] = th.eye(frames, dtype=th.float64).repeat_interleave(n, 0)  # the one-hot frame ids
    per_frame = x.reshape(2, frames, n, -1)
    perm = th.randperm(n)
    repeats = th.randint(0, n, (pad,))
    permuted = per_frame[:, :, perm].reshape(2, frames * n, -1)
    padded = th.cat([per_frame, per_frame[:, :, repeats]], dim=2).reshape(2, frames * (n + pad), -1)
    with th.no_grad():
        out = ext(x)
        th.testing.assert_close(ext(permuted), out)
        th.testing.assert_close(padded_ext(padded), out)


def test_spatio_temporal_time_order_matters_and_frames_attend_to_each_other():
    th.manual_seed(0)
    ext = SpatioTemporalPointPatchExtractor(stacked_space(3), **SMALL).double()
    x = clouds(2, 60, 9)
    x[..., 6:] = th.eye(3, dtype=th.float64).repeat_interleave(20, 0)
    frames = x[..., :6].reshape(2, 3, 20, 6)
    reversed_x = th.cat([frames.flip(1).reshape(2, 60, 6), x[..., 6:]], dim=-1)
    moved = frames.clone()
    moved[:, 0, :, :3] += 0.5  # only the oldest frame changes
    moved_x = th.cat([moved.reshape(2, 60, 6), x[..., 6:]], dim=-1)
    with th.no_grad():
        out = ext(x)
        assert not th.allclose(ext(reversed_x), out)
        assert not th.allclose(ext(moved_x), out)


def test_the_shift_reaches_the_centres_not_the_patch_coordinates():
    th.manual_seed(0)
    ext = PointPatchExtractor(spaces.Box(-np.inf, np.inf, (30, 6)), **SMALL).double()
    x = clouds(2, 30)
    shifted = x.clone()
    shifted[..., :3] += th.tensor([0.3, -0.2, 0.1], dtype=th.float64)
    tok = ext.tokenizer
    with th.no_grad():
        tokens, centres = tok(x)
        tokens_s, centres_s = tok(shifted)
        th.testing.assert_close(centres_s, centres + th.tensor([0.3, -0.2, 0.1], dtype=th.float64))
        local = tokens - tok.centre_embedding(centres)
        local_s = tokens_s - tok.centre_embedding(centres_s)
        th.testing.assert_close(local_s, local)  # patch-local coordinates cancel the shift
        assert not th.allclose(ext(shifted), ext(x))


def test_dict_observations_and_bf16():
    th.manual_seed(0)
    space = spaces.Dict({"points": stacked_space(2), "state": spaces.Box(-1, 1, (3,))})
    ext = PointCloudDictExtractor(space, visual_extractor_class="pointpatch_st", features_dim=16)
    assert isinstance(ext.visual, SpatioTemporalPointPatchExtractor)
    x = clouds(2, 40, 8).float()
    out = ext({"points": x, "state": th.zeros(2, 3)})
    assert out.shape == (2, 19)
    low = PointPatchExtractor(stacked_space(2), mixed_precision="bf16", **SMALL)
    full = PointPatchExtractor(stacked_space(2), **SMALL)
    full.load_state_dict(low.state_dict())
    out16, out32 = low(x), full(x)
    assert out16.dtype == th.float32 and not th.equal(out16, out32)  # it did run in bf16
    assert (out16 - out32).abs().max() < 0.2


@pytest.mark.parametrize("frames", [1, 2, 3])
def test_drq_smoke_run_saves_and_loads_with_the_same_action(frames, tmp_path):
    extractor = "pointpatch_st" if frames > 1 else "pointpatch"
    env = RandomCloudEnv(frame_stack=frames, n_points=16)
    policy_kwargs = dict(net_arch=[16], features_extractor_class=extractor, features_extractor_kwargs=SMALL)
    model = DrQ("PointCloudPolicy", env, policy_kwargs=policy_kwargs, **TINY)
    before = {k: v.clone() for k, v in model.policy.encoder.state_dict().items()}
    model.learn(32)
    assert model.logger.name_to_value["train/n_updates"] == 16
    assert not all(th.equal(v, model.policy.encoder.state_dict()[k]) for k, v in before.items())
    check_fresh_process_load({f"frames{frames}": model}, tmp_path, "sb3_pointcloud.drq", "DrQ")
