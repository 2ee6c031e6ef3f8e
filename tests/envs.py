"""Tiny synthetic environments for the extractor / policy / DrQ tests.

The reward depends on the observation (the mean xyz of the cloud / mean pixel), so learning code paths are
exercised on something non-trivial, but nothing here is meant to be learned within the test budgets.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import warnings
from pathlib import Path
from types import ModuleType

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_pointcloud.pointcloud.layout import PointCloudBox, PointCloudLayout


class RandomCloudEnv(gym.Env):
    """Random clouds of ``n_points`` points (xyz in [-1, 1], rgb in [0, 1]), optionally frame-stacked and
    with a proprioceptive ``"state"`` (``dict_obs=True``); episodes of ``max_steps`` steps.

    :param n_points: points per frame.
    :param frame_stack: stacked frames (one-hot frame ids appended when > 1).
    :param dict_obs: observe ``{"points": cloud, "state": Box((state_dim,))}``.
    :param rgb: include rgb channels.
    """

    def __init__(
        self,
        n_points: int = 32,
        frame_stack: int = 1,
        dict_obs: bool = False,
        rgb: bool = True,
        state_dim: int = 3,
        action_dim: int = 2,
        max_steps: int = 10,
    ):
        channels = ("x", "y", "z", "r", "g", "b") if rgb else ("x", "y", "z")
        self.layout = PointCloudLayout(channels, n_points, frame_stack)
        cloud_space = PointCloudBox(self.layout)
        self.dict_obs = dict_obs
        self.state_dim = state_dim
        if dict_obs:
            self.observation_space = spaces.Dict(
                {"points": cloud_space, "state": spaces.Box(-1, 1, (state_dim,), np.float32)}
            )
        else:
            self.observation_space = cloud_space
        self.action_space = spaces.Box(-1, 1, (action_dim,), np.float32)
        self.max_steps = max_steps
        self._t = 0
        self._cloud = np.zeros(self.layout.shape, np.float32)

    def _obs(self):
        n, k = self.layout.points_per_frame, self.layout.frame_stack
        cloud = np.empty(self.layout.shape, np.float32)
        cloud[:, :3] = self.np_random.uniform(-1, 1, (n * k, 3))
        c = len(self.layout.frame_channels)
        if c > 3:
            cloud[:, 3:c] = self.np_random.uniform(0, 1, (n * k, c - 3))
        if k > 1:
            cloud[:, c:] = np.repeat(np.eye(k, dtype=np.float32), n, axis=0)
        self._cloud = cloud
        if self.dict_obs:
            return {
                "points": cloud,
                "state": self.np_random.uniform(-1, 1, self.state_dim).astype(np.float32),
            }
        return cloud

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action):
        self._t += 1
        target = self._cloud[:, : action.shape[0]].mean(axis=0)
        reward = -float(np.linalg.norm(np.asarray(action) - target))
        return self._obs(), reward, False, self._t >= self.max_steps, {}


class RandomImageEnv(gym.Env):
    """Random uint8 channels-last images (SB3 transposes them); ``channels=9`` mimics 3 stacked RGB frames."""

    def __init__(self, size: int = 40, channels: int = 3, action_dim: int = 2, max_steps: int = 10):
        self.observation_space = spaces.Box(0, 255, (size, size, channels), np.uint8)
        self.action_space = spaces.Box(-1, 1, (action_dim,), np.float32)
        self.max_steps = max_steps
        self._t = 0

    def _obs(self):
        return self.np_random.integers(0, 256, self.observation_space.shape, dtype=np.uint8)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action):
        self._t += 1
        return self._obs(), -float(np.abs(action).sum()), False, self._t >= self.max_steps, {}


# ---- helpers shared by test_policies.py and test_drq.py ----

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL_SPARSE = dict(voxel_size=0.25, point_mlp_dims=(16, 16), conv_dims=(8, 16, 16))
TINY = dict(learning_starts=16, batch_size=8, buffer_size=100, seed=0)


def make_env(kind: str):
    return {
        "box": lambda: RandomCloudEnv(),
        "dict": lambda: RandomCloudEnv(dict_obs=True, frame_stack=2, n_points=16),
        "image": lambda: RandomImageEnv(),
    }[kind]()


def extractor_kwargs(kind: str, extractor: str) -> dict:
    if extractor == "pointnet":
        return {}
    if kind == "dict":
        return dict(
            features_extractor_kwargs=dict(
                visual_extractor_class=extractor, visual_extractor_kwargs=SMALL_SPARSE
            )
        )
    return dict(features_extractor_class=extractor, features_extractor_kwargs=SMALL_SPARSE)


LOAD_SCRIPT = """
import sys, numpy as np
from {module} import {cls}
for name in sys.argv[1:]:
    model = {cls}.load(name + ".zip", device="cpu")
    obs = np.load(name + "_obs.npy", allow_pickle=True).item()["obs"]
    np.save(name + "_actions.npy", model.predict(obs, deterministic=True)[0])
"""


def _sample_batch(space, n: int = 4):
    samples = [space.sample() for _ in range(n)]
    if isinstance(samples[0], dict):
        return {k: np.stack([s[k] for s in samples]) for k in samples[0]}
    return np.stack(samples)


def check_fresh_process_load(models: dict, tmp_path, module: str, cls: str) -> None:
    """Save models, reload them in one new interpreter (where no alias is registered) and compare their
    deterministic actions with the originals'."""
    expected = {}
    for name, model in models.items():
        obs = _sample_batch(model.observation_space)
        expected[name] = model.predict(obs, deterministic=True)[0]
        model.save(tmp_path / f"{name}.zip")
        np.save(tmp_path / f"{name}_obs.npy", {"obs": obs}, allow_pickle=True)
    env = dict(
        os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""), OMP_NUM_THREADS="1"
    )
    script = LOAD_SCRIPT.format(module=module, cls=cls)
    subprocess.run([sys.executable, "-c", script, *models], check=True, env=env, cwd=tmp_path, timeout=120)
    for name, actions in expected.items():
        np.testing.assert_array_equal(np.load(tmp_path / f"{name}_actions.npy"), actions)


def quiet_env_checks(env: gym.Env) -> None:
    """Gymnasium's and SB3's env checkers, without the warnings that are documented choices here."""
    from gymnasium.utils.env_checker import check_env as gym_check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        # Documented: unbounded state / cloud spaces, (N, C) clouds, wrapped envs.
        warnings.filterwarnings("ignore", message=".*infinity.*")
        warnings.filterwarnings("ignore", message=".*unconventional shape.*")
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version.*")
        gym_check_env(env, skip_render_check=True)
        sb3_check_env(env)


def load_benchmark(name: str) -> ModuleType:
    """The module of ``benchmarks/<name>.py`` (the benchmarks are scripts, not a package)."""
    path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"benchmark_{name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def projection_loss(features):
    """A scalar with a gradient through LayerNorm'd features: their sum against a fixed random projection.

    ``features.sum()`` and ``features.square().sum()`` are constants of a LayerNorm output (0 and its width,
    up to eps), so gradient tests built on them compare or check gradients that are zero upstream of the
    last LayerNorm."""
    import torch as th

    generator = th.Generator().manual_seed(12345)
    weights = th.randn(features.shape[-1], generator=generator, dtype=th.float64)
    return (features * weights.to(features.device, features.dtype)).sum()


def filled_drq(kind: str, policy_kwargs: dict, updates: int = 8):
    """A ``TINY`` DrQ point-cloud agent on ``make_env(kind)`` with ``policy_kwargs``, trained just past its
    warm-up (``updates`` steps), so that its replay buffer can be sampled and its losses computed."""
    from sb3_pointcloud.drq import DrQ

    model = DrQ("PointCloudPolicy", make_env(kind), policy_kwargs=policy_kwargs, **TINY)
    model.learn(TINY["learning_starts"] + updates)
    return model


def saved_and_loaded(model, tmp_path, module: str):
    """Save the box-env DrQ ``model`` under ``tmp_path``, load it, and check that ``model.policy.<module>``'s
    weights and the deterministic action come back as they were; returns the loaded model."""
    import torch as th

    from sb3_pointcloud.drq import DrQ

    env = make_env("box")
    obs, _ = env.reset(seed=1)
    action = model.predict(obs, deterministic=True)[0]
    model.save(tmp_path / "model")
    loaded = DrQ.load(tmp_path / "model", env=env)
    saved, restored = getattr(model.policy, module), getattr(loaded.policy, module)
    assert restored is not None
    for a, b in zip(saved.parameters(), restored.parameters(), strict=True):
        assert th.equal(a, b)
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], action, atol=1e-6)
    return loaded
