"""Bad input, fuzzed: observations of right and wrong shapes and dtypes, finite and not, given to
``predict``, to ``PointCloudReplayBuffer.add`` and to each extractor. Every case gives a result or a
``ValueError``, never another exception, and nothing bad is stored."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sb3_pointcloud.common.buffers import PointCloudReplayBuffer
from sb3_pointcloud.common.extractors import EXTRACTORS, PointCloudDictExtractor
from sb3_pointcloud.pointcloud import PointCloudBox, PointCloudLayout

N, FRAMES = 16, 2
LAYOUT = PointCloudLayout(("x", "y", "z", "r", "g", "b"), N, FRAMES)
CLOUD = PointCloudBox(LAYOUT)
DICT = spaces.Dict({"points": CLOUD, "state": spaces.Box(-np.inf, np.inf, (3,), np.float32)})
IMAGE = spaces.Box(0, 255, (6, 36, 36), np.uint8)
ACTIONS = spaces.Box(-1.0, 1.0, (2,), np.float32)
FUZZ = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

DTYPES = (np.float32, np.float64, np.float16, np.int32, np.uint8, np.bool_)
SPECIAL = (0.0, 1.0, -3.5, 1e6, np.nan, np.inf, -np.inf)


def valid_cloud(rng: np.random.Generator, batch: tuple[int, ...] = ()) -> np.ndarray:
    """A cloud of the layout: xyz in a box, rgb in [0, 1], the one-hot frame ids."""
    cloud = np.zeros((*batch, FRAMES * N, CLOUD.shape[1]), np.float32)
    cloud[..., :3] = rng.uniform(-2, 2, (*batch, FRAMES * N, 3))
    cloud[..., 3:6] = rng.uniform(0, 1, (*batch, FRAMES * N, 3))
    for f in range(FRAMES):
        cloud[..., f * N : (f + 1) * N, 6 + f] = 1.0
    return cloud


@st.composite
def arrays(draw, shape: tuple[int, ...]) -> np.ndarray:
    """The right ``shape`` or a wrong one, some dtype, valid values or a few special ones."""
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    wrong_shapes = [(*shape[:-1], shape[-1] + 1), shape[1:], (1, *shape), (0, *shape[1:]), (), (3,)]
    target = draw(st.sampled_from([shape, shape, shape, *wrong_shapes]))
    if len(target) >= 2 and target[-2:] == CLOUD.shape:  # a cloud or a batch of clouds
        array = valid_cloud(rng, target[:-2])
    else:
        array = rng.uniform(0, 1, target)
    array = array.astype(draw(st.sampled_from(DTYPES)), copy=False) if array.size else array
    if array.size and draw(st.booleans()) and np.issubdtype(array.dtype, np.floating):
        flat = array.reshape(-1)
        for i in draw(st.lists(st.integers(0, flat.size - 1), min_size=1, max_size=3)):
            flat[i] = draw(st.sampled_from(SPECIAL))
    return array


@st.composite
def dict_observations(draw) -> dict[str, np.ndarray]:
    obs = {"points": draw(arrays(CLOUD.shape)), "state": draw(arrays(DICT["state"].shape))}
    change = draw(st.sampled_from(["none", "none", "drop", "extra"]))
    if change == "drop":
        del obs[draw(st.sampled_from(sorted(obs)))]
    elif change == "extra":
        obs["other"] = np.zeros(2, np.float32)
    return obs


def acceptable(obs, space: spaces.Space, bools: bool = True) -> bool:
    """Whether ``obs`` is one finite observation of ``space`` (up to a batch of 1), in a dtype that casts
    to float (bools too, unless ``bools=False``)."""
    if isinstance(space, spaces.Dict):
        return (
            isinstance(obs, dict)
            and set(obs) == set(space.spaces)
            and all(acceptable(obs[k], s, bools) for k, s in space.spaces.items())
        )
    array = np.asarray(obs)
    shape_ok = array.shape in (space.shape, (1, *space.shape)) and (bools or array.dtype != np.bool_)
    return shape_ok and bool(np.isfinite(array.astype(np.float64)).all())


@pytest.fixture(scope="module")
def models():
    from envs import RandomCloudEnv

    from sb3_pointcloud import DrQ

    out = {}
    for name, dict_obs in (("cloud", False), ("dict", True)):
        env = RandomCloudEnv(n_points=N, frame_stack=FRAMES, dict_obs=dict_obs)
        assert env.observation_space == (DICT if dict_obs else CLOUD) or dict_obs
        out[name] = DrQ("PointCloudPolicy", env, batch_size=4, buffer_size=50, device="cpu")
    return out


@FUZZ
@given(obs=arrays(CLOUD.shape))
def test_predict_on_a_cloud_gives_an_action_or_a_value_error(models, obs):
    check_predict(models["cloud"], obs, CLOUD)


@FUZZ
@given(obs=dict_observations())
def test_predict_on_a_dict_gives_an_action_or_a_value_error(models, obs):
    check_predict(models["dict"], obs, DICT)


def check_predict(model, obs, space: spaces.Space) -> None:
    try:
        action, _ = model.predict(obs, deterministic=True)
    except ValueError:
        assert not acceptable(obs, space, bools=False)
        return
    assert np.isfinite(action).all() and action.shape[-1] == ACTIONS.shape[0]
    assert acceptable(obs, space)


def buffer_state(buffer: PointCloudReplayBuffer) -> dict:
    arrays_ = {k: v.copy() for k, v in buffer.frames.items()}
    extras = {k: v.copy() for k, v in getattr(buffer, "extra_obs", {}).items()}
    return dict(
        pos=buffer.pos, full=buffer.full, frames=arrays_, extras=extras, actions=buffer.actions.copy()
    )


def same_state(a: dict, b: dict) -> bool:
    if (a["pos"], a["full"]) != (b["pos"], b["full"]) or not np.array_equal(a["actions"], b["actions"]):
        return False
    for key in ("frames", "extras"):
        if a[key].keys() != b[key].keys():
            return False
        if not all(np.array_equal(a[key][k], b[key][k], equal_nan=True) for k in a[key]):
            return False
    return True


@pytest.mark.parametrize("space", [CLOUD, DICT], ids=["cloud", "dict"])
def test_the_replay_buffer_stores_good_transitions_and_rejects_bad_ones_untouched(space):
    rng = np.random.default_rng(0)
    strategy = dict_observations() if isinstance(space, spaces.Dict) else arrays(CLOUD.shape)

    def good():
        cloud = valid_cloud(rng)
        return {"points": cloud, "state": rng.normal(size=3).astype(np.float32)} if space is DICT else cloud

    buffer = PointCloudReplayBuffer(8, space, ACTIONS, "cpu")
    # fill past capacity so that a bad add would overwrite live transitions
    for _ in range(10):
        buffer.add(good(), good(), np.zeros((1, 2)), np.zeros(1), np.zeros(1), [{}])

    @FUZZ
    @given(obs=strategy, next_is_bad=st.booleans())
    def fuzz(obs, next_is_bad):
        other = good()
        pair = (other, obs) if next_is_bad else (obs, other)
        before = buffer_state(buffer)
        try:
            buffer.add(
                copy.deepcopy(pair[0]),
                copy.deepcopy(pair[1]),
                np.zeros((1, 2)),
                np.zeros(1),
                np.zeros(1),
                [{}],
            )
        except ValueError:
            assert not acceptable(obs, space)
            assert same_state(before, buffer_state(buffer)), "a rejected add changed the buffer"
            return
        assert acceptable(obs, space)
        sample = buffer.sample(8)
        observations = sample.observations
        values = observations.values() if isinstance(observations, dict) else [observations]
        assert all(bool(th.isfinite(v).all()) for v in values)

    fuzz()


EXTRACTOR_SPACES = {name: IMAGE if name == "cnn" else CLOUD for name in EXTRACTORS}
#: extractors that pool over the points: any number of points per sample is an input
POOLED = ("pointnet", "sparseconv")
#: extractors that split the frames by their place on the points axis and drop the one-hot frame ids (the
#: motion encoder splits them to match points, then reads every channel, the ids too)
FRAME_SPLITTING = ("pointnet_late", "pointpatch_st", "pointnet_keypoints")


def extractor_shape_acceptable(batch: th.Tensor, name: str, space: spaces.Box) -> bool:
    """Whether ``batch`` is a non-empty float batch of ``space`` for extractor ``name`` (any number of points
    for the pooling encoders), whatever its values."""
    if batch.dtype == th.bool or batch.ndim != len(space.shape) + 1 or batch.shape[0] == 0:
        return False
    if name in POOLED:
        return batch.shape[1] > 0 and batch.shape[2] == space.shape[1]
    return tuple(batch.shape[1:]) == space.shape


@pytest.mark.parametrize("name", sorted(EXTRACTORS))
def test_each_extractor_gives_features_or_a_value_error(name):
    """Every input gives features of the right shape or a ``ValueError``: a ``ValueError`` for every input of
    a wrong shape or dtype, finite features for every finite input of the space. NaN / inf values (refused
    before an extractor by ``predict`` and the replay buffer) give a ``ValueError`` or non-finite features for
    the samples that hold them, never finite features that hide them."""
    space = EXTRACTOR_SPACES[name]
    kwargs = dict(voxel_size=0.5) if name == "sparseconv" else {}
    extractor = EXTRACTORS[name](space, features_dim=8, **kwargs)
    dict_extractor = (
        PointCloudDictExtractor(DICT, visual_extractor_class=name, features_dim=8) if space is CLOUD else None
    )
    seen = {"features": 0, "refused": 0}

    def read_part(batch: th.Tensor) -> th.Tensor:
        """The part of the input the extractor reads: the temporal encoders split the frames by their place
        on the points axis and drop the one-hot frame ids; the CNN's strided first conv never reads the last
        row and column of an even-sized image (as DrQ's CNN on 84 x 84). Values elsewhere cannot change it."""
        if name in FRAME_SPLITTING:
            return batch[..., : CLOUD.shape[1] - FRAMES]
        if name != "cnn":
            return batch
        conv = extractor.convs[0]
        (k, _), (stride, _) = conv.kernel_size, conv.stride
        h, w = batch.shape[-2:]
        return batch[..., : (h - k) // stride * stride + k, : (w - k) // stride * stride + k]

    @settings(FUZZ, max_examples=60)
    @given(obs=arrays((2, *space.shape)))  # a batch of 2, or a wrong shape
    def fuzz(obs):
        batch = (
            th.as_tensor(np.asarray(obs, dtype=np.float32)) if obs.dtype != np.bool_ else th.as_tensor(obs)
        )
        shape_ok = extractor_shape_acceptable(batch, name, space)
        finite_samples = th.isfinite(read_part(batch).double()).flatten(1).all(1) if shape_ok else None
        for module, x in ((extractor, batch), (dict_extractor, batch)):
            if module is None:
                continue
            if module is dict_extractor:
                x = {"points": batch, "state": th.zeros((batch.shape[0] if batch.ndim else 1, 3))}
            try:
                with th.no_grad():
                    out = module(x)
            except ValueError:
                refused_ok = not shape_ok or not bool(finite_samples.all())
                assert refused_ok, f"a good input was refused: {tuple(batch.shape)} {batch.dtype}"
                seen["refused"] += 1
                continue
            assert shape_ok, (
                f"an input of a wrong shape or dtype was accepted: {tuple(batch.shape)} {batch.dtype}"
            )
            assert out.shape == (batch.shape[0], module.features_dim)
            finite_features = th.isfinite(out).all(1)
            assert bool(finite_features[finite_samples].all()), "a finite input gave non-finite features"
            assert not bool(finite_features[~finite_samples].any()), "finite features hide a NaN / inf input"
            seen["features"] += 1

    fuzz()
    assert seen["features"] and seen["refused"], seen  # the fuzz reached both branches
