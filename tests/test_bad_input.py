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
    if target == shape and shape == CLOUD.shape:
        array = valid_cloud(rng)
    elif target == (1, *shape) and shape == CLOUD.shape:
        array = valid_cloud(rng, (1,))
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


@pytest.mark.parametrize("name", sorted(EXTRACTORS))
def test_each_extractor_gives_features_or_a_value_error(name):
    space = EXTRACTOR_SPACES[name]
    kwargs = dict(voxel_size=0.5) if name == "sparseconv" else {}
    extractor = EXTRACTORS[name](space, features_dim=8, **kwargs)
    dict_extractor = (
        PointCloudDictExtractor(DICT, visual_extractor_class=name, features_dim=8) if space is CLOUD else None
    )

    @FUZZ
    @given(obs=arrays(space.shape))
    def fuzz(obs):
        batch = (
            th.as_tensor(np.asarray(obs, dtype=np.float32)) if obs.dtype != np.bool_ else th.as_tensor(obs)
        )
        for module, x in ((extractor, batch), (dict_extractor, batch)):
            if module is None:
                continue
            if module is dict_extractor:
                x = {"points": batch, "state": th.zeros((batch.shape[0] if batch.ndim else 1, 3))}
            try:
                with th.no_grad():
                    out = module(x)
            except ValueError:
                continue
            assert out.ndim == 2 and out.shape[1] == module.features_dim
            if name in ("pointnet", "sparseconv"):  # pool over the points: any number of them
                assert batch.ndim == 3 and batch.shape[2] == space.shape[1]
            else:
                assert tuple(batch.shape[1:]) == space.shape

    fuzz()


@pytest.mark.parametrize("dtype", [th.float32, th.float64, th.bfloat16, th.float16])
def test_all_finite_finds_every_nan_and_inf(dtype):
    """The min / max reduction behind every tensor finite-check sees a bad value wherever it lies (vector
    lanes and tails, non-contiguous views), as ``isfinite(...).all()`` does."""
    from sb3_pointcloud.common.checks import all_finite

    assert all_finite(th.randn(3, 5, dtype=dtype)) and all_finite(th.empty(0, dtype=dtype))
    assert all_finite(th.tensor([1, 2])) and all_finite(th.full((4,), 6.0e4, dtype=dtype))
    for n in (1, 7, 16, 17, 33, 1023):
        for position in {0, n // 2, n - 1}:
            for bad in (float("nan"), float("inf"), -float("inf")):
                values = th.randn(n, dtype=dtype)
                values[position] = bad
                assert not all_finite(values), (n, position, bad)
    values = th.randn(4, 33, 9, dtype=dtype)
    values[2, 31, 7] = float("nan")
    assert not all_finite(values.transpose(0, 2)) and not all_finite(values[:, 30:, 5:])
