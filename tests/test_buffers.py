"""PointCloudReplayBuffer: same samples as SB3's buffers, compact storage, SAC integration."""

from __future__ import annotations

import io
import warnings
from collections import deque
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import DictReplayBuffer, NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl

from sb3_pointcloud.common import buffers as buffers_module
from sb3_pointcloud.common.buffers import PointCloudReplayBuffer
from sb3_pointcloud.pointcloud.layout import PointCloudBox, PointCloudLayout

CHANNELS = ("x", "y", "z", "r", "g", "b")
XYZ_FRAME_RTOL = 1.0 / 65534 + 2.0**-23  # int16 codes of a per-frame scale max|xyz| / 32767
RGB_ATOL = 1.0 / 510 + 1e-6


def stack(frames: list[np.ndarray]) -> np.ndarray:
    """Point frame stacking: oldest first along the points axis, one-hot frame id when k > 1."""
    k = len(frames)
    if k == 1:
        return frames[0].astype(np.float32)
    n = frames[0].shape[0]
    ids = np.repeat(np.eye(k, dtype=np.float32), n, axis=0)
    return np.concatenate([np.concatenate(frames), ids], axis=1).astype(np.float32)


class SyntheticPointCloudEnv(gym.Env):
    """Random clouds, episodes of 1-7 steps ending by termination or truncation, own frame stacking."""

    def __init__(
        self,
        frame_stack: int = 1,
        points_per_frame: int = 32,
        channels: tuple[str, ...] = CHANNELS,
        use_dict: bool = False,
        state_dim: int = 4,
    ):
        self.layout = PointCloudLayout(channels, points_per_frame, frame_stack)
        points = PointCloudBox(self.layout)
        self.use_dict = use_dict
        self.observation_space = (
            spaces.Dict({"points": points, "state": spaces.Box(-5, 5, (state_dim,), np.float32)})
            if use_dict
            else points
        )
        self.action_space = spaces.Box(-1, 1, (2,), np.float32)
        self._frames: deque[np.ndarray] = deque(maxlen=frame_stack)

    def _frame(self) -> np.ndarray:
        n, c = self.layout.points_per_frame, len(self.layout.frame_channels)
        frame = self.np_random.uniform(0, 1, (n, c)).astype(np.float32)
        frame[:, :3] = self.np_random.normal(0, 2, (n, 3))
        for i, name in enumerate(self.layout.frame_channels):
            if name.startswith("seg"):
                frame[:, i] = self.np_random.integers(0, 3, n)
        return frame

    def _obs(self):
        points = stack(list(self._frames))
        if self.use_dict:
            return {"points": points, "state": self.np_random.normal(size=4).astype(np.float32)}
        return points

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t, self._max_t = 0, int(self.np_random.integers(1, 8))
        frame = self._frame()
        self._frames.extend([frame] * self._frames.maxlen)  # type: ignore[operator]
        return self._obs(), {}

    def step(self, action):
        self._t += 1
        self._frames.append(self._frame())
        terminated = bool(self.np_random.random() < 0.15)
        truncated = self._t >= self._max_t
        return self._obs(), float(np.sum(action)), terminated, truncated, {}


def fill(buffers, env_fns, n_steps: int, seed: int = 0) -> None:
    """Add ``n_steps`` vectorised steps to all ``buffers`` the way SB3's ``_store_transition`` does."""
    envs = [fn() for fn in env_fns]
    obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
    rng = np.random.default_rng(seed)
    for _ in range(n_steps):
        actions = rng.uniform(-1, 1, (len(envs), 2)).astype(np.float32)
        next_obs, rewards, dones, infos, new_obs = [], [], [], [], []
        for i, env in enumerate(envs):
            o, r, term, trunc, _ = env.step(actions[i])
            done = term or trunc
            infos.append({"TimeLimit.truncated": trunc and not term})
            next_obs.append(o)  # terminal observation when done
            new_obs.append(env.reset()[0] if done else o)
            rewards.append(r)
            dones.append(done)

        def batch(items):
            if isinstance(items[0], dict):
                return {key: np.stack([item[key] for item in items]) for key in items[0]}
            return np.stack(items)

        for buffer in buffers:
            buffer.add(batch(obs), batch(next_obs), actions, np.array(rewards), np.array(dones), infos)
        obs = new_obs


def assert_points_close(
    ours: th.Tensor, ref: th.Tensor, layout: PointCloudLayout, xyz_atol: float = 0.0
) -> None:
    ours_np, ref_np = ours.cpu().numpy(), ref.cpu().numpy()
    assert ours_np.shape == ref_np.shape and ours.dtype == ref.dtype == th.float32
    if not xyz_atol:  # the per-frame bound: max |xyz| of the frame / 65534
        frames = ref_np[..., :3].reshape(len(ref_np), layout.frame_stack, -1)
        bound = np.abs(frames).max(axis=2, keepdims=True) * XYZ_FRAME_RTOL
        error = np.abs(ours_np[..., :3] - ref_np[..., :3]).reshape(frames.shape)
        assert np.all(error <= bound), f"xyz error {error.max()} beyond the per-frame bound"
    else:
        np.testing.assert_allclose(ours_np[..., :3], ref_np[..., :3], rtol=0, atol=xyz_atol)
    rgb = layout.rgb_slice
    if rgb is not None:
        np.testing.assert_allclose(ours_np[..., rgb], ref_np[..., rgb], rtol=0, atol=RGB_ATOL)
    rest = [c for c in range(3, layout.num_channels) if rgb is None or not rgb.start <= c < rgb.stop]
    np.testing.assert_array_equal(ours_np[..., rest], ref_np[..., rest])


def assert_same_samples(
    ours_buf, ref_buf, layout, batch_size: int = 64, seed: int = 1, xyz_atol: float = 0.0
):
    every_slot = np.tile(np.arange(ref_buf.size()), 4)  # every live transition, random envs
    for trial in range(4):
        np.random.seed(seed + trial)
        ours = ours_buf.sample(batch_size) if trial else ours_buf._get_samples(every_slot)
        np.random.seed(seed + trial)
        ref = ref_buf.sample(batch_size) if trial else ref_buf._get_samples(every_slot)
        for name in ("actions", "dones"):
            th.testing.assert_close(getattr(ours, name), getattr(ref, name), rtol=0, atol=0)
        if ref.discounts is None:
            assert ours.discounts is None
            th.testing.assert_close(ours.rewards, ref.rewards, rtol=0, atol=0)
        else:  # the n-step return's, equal up to float32 rounding (SB3 takes the powers in float32)
            th.testing.assert_close(ours.discounts, ref.discounts, rtol=1e-6, atol=0)
            th.testing.assert_close(ours.rewards, ref.rewards, rtol=1e-6, atol=1e-6)
        for name in ("observations", "next_observations"):
            o, r = getattr(ours, name), getattr(ref, name)
            if isinstance(r, dict):
                assert o.keys() == r.keys()
                assert_points_close(o["points"], r["points"], layout, xyz_atol)
                th.testing.assert_close(o["state"], r["state"], rtol=0, atol=0)
            else:
                assert_points_close(o, r, layout, xyz_atol)
    # The batches cover episode ends and timeouts
    assert ref.dones.sum() > 0
    assert (ref_buf.timeouts * ref_buf.dones).sum() > 0


def make_pair(env, buffer_size: int, n_envs: int, **kwargs):
    ref_cls = DictReplayBuffer if isinstance(env.observation_space, spaces.Dict) else ReplayBuffer
    ours = PointCloudReplayBuffer(
        buffer_size, env.observation_space, env.action_space, "cpu", n_envs=n_envs, **kwargs
    )
    ref = ref_cls(buffer_size, env.observation_space, env.action_space, "cpu", n_envs=n_envs)
    return ours, ref


@pytest.mark.parametrize("frame_stack", [1, 3])
@pytest.mark.parametrize("n_envs", [1, 2])
@pytest.mark.parametrize("use_dict", [False, True])
@pytest.mark.parametrize("n_steps", [25, 100])  # 100 steps wrap a 60-transition buffer around
def test_same_samples_as_sb3(frame_stack, n_envs, use_dict, n_steps):
    def env_fn():
        return SyntheticPointCloudEnv(frame_stack, points_per_frame=8, use_dict=use_dict)

    env = env_fn()
    ours, ref = make_pair(env, 60, n_envs)
    fill([ours, ref], [env_fn] * n_envs, n_steps)
    assert ours.full == ref.full == (n_steps * n_envs >= 60) and ours.pos == ref.pos
    assert_same_samples(ours, ref, env.layout)


@pytest.mark.parametrize("frame_stack", [1, 3])
@pytest.mark.parametrize("n_envs", [1, 2])
@pytest.mark.parametrize("n_steps", [25, 100])
def test_n_step_returns_are_sb3s(frame_stack, n_envs, n_steps):
    """``n_steps=3``: the same returns, discounts, dones and next observations as SB3's NStepReplayBuffer,
    across episode ends, timeouts, the newest transition and the wrap-around of a full buffer."""

    def env_fn():
        return SyntheticPointCloudEnv(frame_stack, points_per_frame=8)

    env = env_fn()
    ours = PointCloudReplayBuffer(
        60, env.observation_space, env.action_space, "cpu", n_envs, n_steps=3, gamma=0.9
    )
    ref = NStepReplayBuffer(60, env.observation_space, env.action_space, "cpu", n_envs, n_steps=3, gamma=0.9)
    fill([ours, ref], [env_fn] * n_envs, n_steps)
    assert_same_samples(ours, ref, env.layout)
    np.random.seed(0)
    discounts = ours.sample(200).discounts
    np.testing.assert_allclose(np.unique(discounts.numpy()), [0.729, 0.81, 0.9], rtol=1e-6)  # 3, 2, 1 steps


def test_n_step_returns_of_dict_observations_take_the_last_steps_state():
    env = SyntheticPointCloudEnv(3, points_per_frame=8, use_dict=True)
    one = PointCloudReplayBuffer(60, env.observation_space, env.action_space, "cpu")
    three = PointCloudReplayBuffer(60, env.observation_space, env.action_space, "cpu", n_steps=3, gamma=0.5)
    fill([one, three], [lambda: SyntheticPointCloudEnv(3, points_per_frame=8, use_dict=True)], 40)
    slots = np.arange(three.size())
    np.random.seed(0)
    samples = three._get_samples(slots)
    steps = np.round(np.log(samples.discounts.numpy()[:, 0]) / np.log(0.5)).astype(int)
    assert set(steps) == {1, 2, 3}
    last = slots + steps - 1
    np.testing.assert_array_equal(
        samples.next_observations["state"].numpy(), three.extra_next_obs["state"][last, 0]
    )
    np.random.seed(0)
    ends = one._get_samples(last)
    assert_points_close(samples.next_observations["points"], ends.next_observations["points"], env.layout)
    th.testing.assert_close(samples.dones, ends.dones, rtol=0, atol=0)
    rewards = sum(0.5**m * three.rewards[slots + m, 0] * (m < steps) for m in range(3))
    np.testing.assert_allclose(samples.rewards.numpy()[:, 0], rewards, rtol=1e-6)


def test_n_steps_must_be_a_whole_number():
    env = SyntheticPointCloudEnv()
    with pytest.raises(ValueError, match="n_steps"):
        PointCloudReplayBuffer(10, env.observation_space, env.action_space, n_steps=0)


def test_xyz_per_frame_scale_and_bad_coordinates():
    """xyz error stays within max |xyz| / 65534 of each frame, whatever the frame's scale; NaN/inf raise."""
    layout = PointCloudLayout(CHANNELS, 64, 1)
    space, action_space = PointCloudBox(layout), spaces.Box(-1, 1, (2,), np.float32)
    ours = PointCloudReplayBuffer(10, space, action_space, "cpu", max_xyz_step=None)  # 50 m: 4.6 mm steps
    ref = ReplayBuffer(10, space, action_space, "cpu")
    rng = np.random.default_rng(0)
    for scale in (1e-3, 1.0, 50.0, 0.0):
        frame = rng.random((1, 64, 6), dtype=np.float32)
        frame[..., :3] = rng.normal(0, scale, (1, 64, 3))
        for buffer in (ours, ref):
            buffer.add(frame, frame, np.zeros((1, 2)), np.zeros(1), np.zeros(1), [{}])
    samples = ours._get_samples(np.arange(4))
    assert_points_close(samples.observations, ref._get_samples(np.arange(4)).observations, layout)
    assert ours.frames["xyz"].dtype == np.int16 and ours.frames["rgb"].dtype == np.uint8
    for value in (np.nan, np.inf):
        bad = frame.copy()
        bad[0, 3, 1] = value
        with pytest.raises(ValueError, match="finite"):
            ours.add(bad, bad, np.zeros((1, 2)), np.zeros(1), np.zeros(1), [{}])


@pytest.mark.parametrize("channel", [1, 4, 6])  # xyz, rgb, a float16 channel
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_values_are_refused_in_every_channel(channel, value):
    layout = PointCloudLayout((*CHANNELS, "f0"), 16, 1)
    buffer = PointCloudReplayBuffer(10, PointCloudBox(layout), spaces.Box(-1, 1, (2,), np.float32), "cpu")
    bad = np.random.default_rng(0).random((1, 16, 7), dtype=np.float32)
    bad[0, 5, channel] = value
    with pytest.raises(ValueError, match=rf"finite.*\['{layout.channel_names[channel]}'\]"):
        buffer.add(bad, bad, np.zeros((1, 2)), np.zeros(1), np.zeros(1), [{}])
    assert buffer.size() == 0 and buffer.num_frames_written == 0  # nothing half-stored


def test_far_outlier_warns_once():
    """One point at 1e6 m makes the frame's int16 step ~30 m: warned (once), not silently coarsened."""
    layout = PointCloudLayout(CHANNELS, 16, 1)
    space, action_space = PointCloudBox(layout), spaces.Box(-1, 1, (2,), np.float32)
    buffer = PointCloudReplayBuffer(10, space, action_space, "cpu")
    frame = np.random.default_rng(0).random((1, 16, 6), dtype=np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a cloud within 10 m gives no warning
        buffer.add(frame, frame, np.zeros((1, 2)), np.zeros(1), np.zeros(1), [{}])
    frame[0, 0, 0] = 1e6
    with pytest.warns(UserWarning, match="int16 coordinate step .* mm"):
        buffer.add(frame, frame, np.zeros((1, 2)), np.zeros(1), np.zeros(1), [{}])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        buffer.add(frame, frame, np.zeros((1, 2)), np.zeros(1), np.zeros(1), [{}])
    quiet = PointCloudReplayBuffer(10, space, action_space, "cpu", max_xyz_step=None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        quiet.add(frame, frame, np.zeros((1, 2)), np.zeros(1), np.zeros(1), [{}])


def test_wrong_observations_are_refused():
    layout = PointCloudLayout(CHANNELS, 16, 2)
    space, action_space = PointCloudBox(layout), spaces.Box(-1, 1, (2,), np.float32)
    args = (np.zeros((1, 2)), np.zeros(1), np.zeros(1), [{}])
    buffer = PointCloudReplayBuffer(10, space, action_space, "cpu")
    good = space.sample()[None]
    for bad in (good[:, :16], good[..., :6], np.concatenate([good, good])):
        with pytest.raises(ValueError, match=r"shape .* expected \(1, 32, 8\)"):
            buffer.add(bad, bad, *args)
    with pytest.raises(ValueError, match="observation space"):
        buffer.add({"points": good}, {"points": good}, *args)  # type: ignore[arg-type]
    dict_space = spaces.Dict({"points": space, "state": spaces.Box(-1, 1, (3,), np.float32)})
    dict_buffer = PointCloudReplayBuffer(10, dict_space, action_space, "cpu")
    with pytest.raises(ValueError, match="keys"):
        dict_buffer.add({"points": good}, {"points": good}, *args)


def test_segmentation_channels_and_int16_xyz():
    channels = (*CHANNELS, "seg", "f0")

    def env_fn():
        return SyntheticPointCloudEnv(2, points_per_frame=8, channels=channels)

    env = env_fn()
    ours, ref = make_pair(env, 40, 1, xyz_bound=20.0)
    assert ours.groups == {"xyz": [0, 1, 2], "rgb": [3, 4, 5], "int": [6], "f16": [7]}
    assert ours.frames["int"].dtype == ours.frames["xyz"].dtype == np.int16
    fill([ours, ref], [env_fn], 70)
    # f0 is float16-rounded: compare it with float16 rounding of the reference
    np.random.seed(3)
    o = ours.sample(32)
    np.random.seed(3)
    r = ref.sample(32)
    ref_points = r.observations.clone()
    ref_points[..., 7] = ref_points[..., 7].half().float()
    assert_points_close(o.observations, ref_points, env.layout, xyz_atol=20.0 / 65534 + 1e-5)
    with pytest.raises(ValueError, match="non-integer"):
        bad = env.observation_space.sample()[None]
        bad[..., 6] = 0.5
        ours.add(bad, bad, np.zeros((1, 2)), np.zeros(1), np.zeros(1), [{}])


def test_constant_channels_and_device_decode():
    """Channels fixed by the space are rebuilt, and the device (torch) decoder equals the numba one."""
    layout = PointCloudLayout((*CHANNELS, "seg", "f0", "f1"), 8, 2)
    low = np.full(layout.shape, -np.inf, dtype=np.float32)
    high = np.full(layout.shape, np.inf, dtype=np.float32)
    low[:, 8] = high[:, 8] = 0.25  # f1 is constant
    space = PointCloudBox(layout, low=low, high=high)  # type: ignore[arg-type]
    action_space = spaces.Box(-1, 1, (2,), np.float32)
    ours = PointCloudReplayBuffer(30, space, action_space, "cpu")
    ref = ReplayBuffer(30, space, action_space, "cpu")
    assert ours.const_channels == [8, 9, 10] and ours.groups["f16"] == [7]
    rng = np.random.default_rng(0)
    frames = [rng.random((8, 9), dtype=np.float32) for _ in range(40)]
    for frame in frames:
        frame[:, 6], frame[:, 7], frame[:, 8] = rng.integers(0, 5, 8), np.float16(frame[:, 7]), 0.25
    for t in range(38):
        obs, next_obs = stack(frames[t : t + 2])[None], stack(frames[t + 1 : t + 3])[None]
        ours.add(obs, next_obs, np.zeros((1, 2)), np.zeros(1), np.array([t % 9 == 8]), [{}])
        ref.add(obs, next_obs, np.zeros((1, 2)), np.zeros(1), np.array([t % 9 == 8]), [{}])
    np.random.seed(0)
    o = ours.sample(16)
    np.random.seed(0)
    r = ref.sample(16)
    assert_points_close(o.observations, r.observations, layout)
    assert_points_close(o.next_observations, r.next_observations, layout)
    cells = ours.frame_indices[:, 0].reshape(-1, 2, 2) % ours.num_frame_cells
    th.testing.assert_close(
        ours._decode_numba(cells), ours._decode_torch(cells, th.device("cpu")), rtol=0, atol=0
    )


def test_torch_decoder_without_numba(monkeypatch):
    """Without numba the CPU samples come from the torch decoder, still equal to SB3's within the bounds."""
    monkeypatch.setattr(buffers_module, "numba_available", lambda: False)

    def env_fn():
        return SyntheticPointCloudEnv(3, points_per_frame=8, use_dict=True)

    env = env_fn()
    ours, ref = make_pair(env, 40, 2)
    fill([ours, ref], [env_fn] * 2, 30)
    assert_same_samples(ours, ref, env.layout)


def test_ring_grows_for_unshared_frames():
    """Stacks with no frame-stacking structure (random clouds) are stored frame by frame, the ring grows."""
    layout = PointCloudLayout(CHANNELS, 8, 3)
    space = PointCloudBox(layout)
    action_space = spaces.Box(-1, 1, (2,), np.float32)
    ours = PointCloudReplayBuffer(20, space, action_space, "cpu", n_envs=2, frame_headroom=0.0)
    ref = ReplayBuffer(20, space, action_space, "cpu", n_envs=2)
    initial_cells = ours.num_frame_cells
    rng = np.random.default_rng(0)
    prev_next = None
    for step in range(45):
        obs = stack([rng.random((8, 6), dtype=np.float32) for _ in range(3)])[None].repeat(2, 0)
        if prev_next is not None and step % 2:
            obs = prev_next  # sometimes continuing
        next_obs = stack([rng.random((8, 6), dtype=np.float32) for _ in range(3)])[None].repeat(2, 0)
        done = np.array([step % 5 == 0, step % 7 == 0], dtype=np.float32)
        infos = [{"TimeLimit.truncated": bool(step % 10 == 0)}, {}]
        action, reward = rng.random((2, 2)), rng.random(2)
        for buffer in (ours, ref):
            buffer.add(obs, next_obs, action, reward, done, infos)
        prev_next = next_obs
    assert ours.num_frame_cells > initial_cells
    assert_same_samples(ours, ref, layout)


def test_frames_stored_once_and_memory():
    def env_fn():
        return SyntheticPointCloudEnv(3, points_per_frame=16, use_dict=True)

    env = env_fn()
    ours, ref = make_pair(env, 200, 1)
    fill([ours, ref], [env_fn], 150)
    episodes = int(ours.dones[:149].sum())  # the last done starts no stored episode
    # One new frame per step, plus one per episode start (the reset stack's k equal frames are one)
    assert ours.num_frames_written == 150 + episodes + 1
    ref_nbytes = sum(a.nbytes for a in (*ref.observations.values(), *ref.next_observations.values()))
    assert ours.nbytes_per_transition < 0.25 * ref_nbytes / 200


def test_memory_warning(monkeypatch):
    fake = SimpleNamespace(virtual_memory=lambda: SimpleNamespace(available=1000))
    monkeypatch.setattr(buffers_module, "psutil", fake)
    env = SyntheticPointCloudEnv(1)
    with pytest.warns(UserWarning, match=r"GB > 0\.00GB"):
        PointCloudReplayBuffer(100, env.observation_space, env.action_space, "cpu")


def test_vec_normalize_env():
    class Normalizer:
        def normalize_obs(self, obs):
            if isinstance(obs, dict):
                return {key: val * 2.0 for key, val in obs.items()}
            return obs * 2.0

        def normalize_reward(self, reward):
            return reward + 1.0

    def env_fn():
        return SyntheticPointCloudEnv(2, points_per_frame=8, use_dict=True)

    env = env_fn()
    ours, ref = make_pair(env, 50, 1)
    fill([ours, ref], [env_fn], 40)
    np.random.seed(0)
    o = ours.sample(16, env=Normalizer())  # type: ignore[arg-type]
    np.random.seed(0)
    raw = ours.sample(16)
    np.random.seed(0)
    r = ref.sample(16, env=Normalizer())  # type: ignore[arg-type]
    # the normalised values: the normaliser's, of the same transitions, and SB3's buffer's
    th.testing.assert_close(o.rewards, raw.rewards + 1.0)
    th.testing.assert_close(o.rewards, r.rewards)
    for which in ("observations", "next_observations"):
        for key in ("points", "state"):
            normalised, plain = getattr(o, which)[key], getattr(raw, which)[key]
            th.testing.assert_close(normalised, 2.0 * plain, msg=f"{which}[{key!r}]")
            assert not th.equal(normalised, plain)
        th.testing.assert_close(getattr(o, which)["state"], getattr(r, which)["state"])
        ours_points, sb3_points = getattr(o, which)["points"], getattr(r, which)["points"]
        xyz_atol = float(sb3_points[..., :3].abs().max()) * XYZ_FRAME_RTOL  # the storage's rounding, doubled
        np.testing.assert_allclose(ours_points[..., :3], sb3_points[..., :3], rtol=0, atol=xyz_atol)
        np.testing.assert_allclose(ours_points[..., 3:], sb3_points[..., 3:], atol=2 * 2 * RGB_ATOL)


def test_pickle_round_trip():
    def env_fn():
        return SyntheticPointCloudEnv(3, points_per_frame=8)

    env = env_fn()
    ours, _ = make_pair(env, 30, 2)
    fill([ours], [env_fn] * 2, 25)
    file = io.BytesIO()
    save_to_pkl(file, ours)
    file.seek(0)
    loaded = load_from_pkl(file)
    for buf in (ours, loaded):
        np.random.seed(5)
        batch = buf.sample(20)
        if buf is ours:
            expected = batch
    for name in expected._fields[:5]:
        th.testing.assert_close(getattr(batch, name), getattr(expected, name), rtol=0, atol=0)


class ShadowedBuffer(PointCloudReplayBuffer):
    """Feeds every ``add`` to an SB3 buffer too, to compare after a real SAC run."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        ref_cls = DictReplayBuffer if self.is_dict else ReplayBuffer
        self.shadow = ref_cls(*args, **kwargs)

    def add(self, *args, **kwargs):
        super().add(*args, **kwargs)
        self.shadow.add(*args, **kwargs)


@pytest.mark.parametrize("use_dict", [False, True])
def test_sac_smoke_run_save_load(tmp_path, use_dict):
    warnings.filterwarnings("ignore", message=".*Box.*precision.*")
    env = SyntheticPointCloudEnv(frame_stack=3, points_per_frame=32, use_dict=use_dict)
    model = SAC(
        "MultiInputPolicy" if use_dict else "MlpPolicy",
        env,
        buffer_size=40,  # wraps around during learn(64)
        learning_starts=16,
        batch_size=8,
        policy_kwargs=dict(net_arch=[16]),
        replay_buffer_class=ShadowedBuffer,
        seed=0,
        device="cpu",
    )
    model.learn(64)
    buffer = model.replay_buffer
    assert isinstance(buffer, ShadowedBuffer) and buffer.full
    assert_same_samples(buffer, buffer.shadow, env.layout, batch_size=32)

    model.save_replay_buffer(tmp_path / "buffer.pkl")
    model.load_replay_buffer(tmp_path / "buffer.pkl")
    loaded = model.replay_buffer
    assert loaded is not buffer and isinstance(loaded, PointCloudReplayBuffer)
    for buf in (buffer, loaded):
        np.random.seed(7)
        batch = buf.sample(16)
        if buf is buffer:
            expected = batch
    obs, exp = batch.observations, expected.observations
    if use_dict:
        obs, exp = obs["points"], exp["points"]
    th.testing.assert_close(obs, exp, rtol=0, atol=0)
    model.learn(8, reset_num_timesteps=False)
