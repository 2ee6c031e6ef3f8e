"""The point-cloud viewer (``python -m sb3_pointcloud.viz``), the TensorBoard callback and the docs build."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from sb3_pointcloud.common.wrappers import PointCloudFrameStack, PointCloudObservation
from sb3_pointcloud.pointcloud import (
    CameraFrame,
    GroundSplit,
    GroupSampler,
    PointCloudProcessor,
    intrinsics_from_fovy,
    look_at,
)
from sb3_pointcloud.viz.render import GROUP_COLORS, PointCloudFigure
from sb3_pointcloud.viz.view import EpisodeViewer, main, run_viewer

ROOT = Path(__file__).resolve().parents[1]
H = W = 24


class SphereEnv(gym.Env):
    """A camera over a floor (z = 0) and a red sphere moved by the action; depth is ray-cast."""

    observation_space = spaces.Box(-5, 5, (3,), np.float32)
    action_space = spaces.Box(-1, 1, (3,), np.float32)

    def __init__(self, max_steps: int = 4):
        self.max_steps, self.t = max_steps, 0
        self.centre = np.array([0.0, 0.0, 0.5])
        self.pose = look_at(np.array([0.0, -2.5, 2.0]), np.zeros(3))
        self.K = intrinsics_from_fovy(60, W, H)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.centre = 0, np.array([0.0, 0.0, 0.5])
        return self.centre.astype(np.float32), {}

    def step(self, action):
        self.t += 1
        self.centre = np.clip(self.centre + 0.1 * np.asarray(action), [-1, -1, 0.3], [1, 1, 1])
        return (
            self.centre.astype(np.float32),
            -float(np.linalg.norm(self.centre)),
            False,
            self.t >= self.max_steps,
            {},
        )

    def render_camera_frames(self):
        rows, cols = np.mgrid[0:H, 0:W] + 0.5
        f, c = self.K[0, 0], self.K[0, 2]
        rays = np.stack([(cols - c) / f, -(rows - c) / f, -np.ones((H, W))], axis=-1) @ self.pose[:3, :3].T
        origin = self.pose[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_floor = np.where(rays[..., 2] < 0, -origin[2] / rays[..., 2], np.inf)
        oc = origin - self.centre  # sphere of radius 0.3
        b = rays @ oc
        a = np.einsum("ijk,ijk->ij", rays, rays)
        disc = b**2 - a * (oc @ oc - 0.09)
        t_sphere = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / a, np.inf)
        depth = np.minimum(t_floor, t_sphere)  # ray z-component in camera frame is -1: t is axis depth
        rgb = np.where((t_sphere < t_floor)[..., None], [200, 30, 30], [60, 140, 60]).astype(np.uint8)
        return [CameraFrame(rgb, depth, self.K, self.pose, name="top")]


def make_cloud_env(frames: int = 1) -> gym.Env:
    processor = PointCloudProcessor(GroupSampler({"agent": 48, "ground": 32}), steps=[GroundSplit(0.01)])
    env: gym.Env = PointCloudObservation(SphereEnv(), processor)
    return PointCloudFrameStack(env, frames) if frames > 1 else env


gym.register("test_viz/Sphere-v0", entry_point=make_cloud_env)


def read_png(path: Path) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(path).convert("RGB"))


def test_cli_writes_pngs_of_figure_size(tmp_path):
    written = main(["test_viz/Sphere-v0", "--steps", "5", "--out", str(tmp_path), "--dpi", "50"])
    pngs = sorted(tmp_path.glob("step_*.png"))
    assert len(pngs) == 7 and pngs == written  # reset, 4 steps (episode end), reset, 1 step
    expected = PointCloudFigure(1, dpi=50).size
    for path in pngs:
        image = read_png(path)
        assert image.shape == (expected[1], expected[0], 3) and image.std() > 0


@pytest.mark.parametrize(
    ("env_id", "module"),
    [("sb3_pointcloud/Reacher3D-v0", "mujoco"), ("sb3_pointcloud/dmc-cartpole-swingup-v0", "dm_control")],
)
def test_cli_on_package_envs(tmp_path, env_id, module):
    if importlib.util.find_spec(module) is None:
        pytest.skip(f"{module} not installed (dmc extra)")
    written = main([env_id, "--steps", "2", "--out", str(tmp_path), "--dpi", "40", "--color", "group"])
    expected = PointCloudFigure(1, dpi=40).size  # one camera: rgb, depth and two cloud views
    assert written
    for path in written:
        image = read_png(path)
        assert image.shape == (expected[1], expected[0], 3) and image.std() > 0
        assert _colour_pixels(image, GROUP_COLORS["agent"]) > 10


def _colour_pixels(image: np.ndarray, colour, tol: int = 6) -> int:
    target = np.round(np.asarray(colour) * 255)
    return int((np.abs(image.astype(int) - target).max(axis=-1) <= tol).sum())


@pytest.mark.parametrize("frames", [1, 2])
def test_group_colours_ground_grey_agent_orange(frames):
    env = make_cloud_env(frames)
    viewer = EpisodeViewer(env, color="group", dpi=50)
    obs, _ = env.reset(seed=0)
    viewer.render(obs, first=True)
    obs, *_ = env.step(env.action_space.sample())
    image = viewer.render(obs)
    assert viewer.group_names[:2] == ["agent", "ground"]
    xyz, _, groups = viewer.cloud(obs, env.unwrapped.render_camera_frames(), first=False)
    assert (groups >= 0).all()  # every observed point matched to its group
    assert (xyz[groups == 1, 2] < 0.01).all() and (xyz[groups == 0, 2] > 0.1).all()
    assert _colour_pixels(image, GROUP_COLORS["ground"]) > 50
    assert _colour_pixels(image, GROUP_COLORS["agent"]) > 20
    env.close()


def test_seg_channels_and_non_cloud_observation():
    processor = PointCloudProcessor(
        GroupSampler({"agent": 24, "ground": 8}), steps=[GroundSplit(0.01)], group_channels=["ground"]
    )
    env = PointCloudObservation(SphereEnv(), processor)
    viewer = EpisodeViewer(env, color="group", dpi=40)
    viewer._obs_wrapper = None  # groups from the seg_ground channel only
    obs, _ = env.reset(seed=0)
    _, _, groups = viewer.cloud(obs, None, first=True)
    assert (groups[obs[:, 6] > 0.5] == viewer.group_names.index("ground")).all()
    # An env without a cloud observation is shown through the default processor.
    image = EpisodeViewer(SphereEnv(), color="group", dpi=50).render(SphereEnv().reset()[0], first=True)
    assert _colour_pixels(image, GROUP_COLORS["ground"]) > 30


def test_gif_and_frame_colours(tmp_path):
    from PIL import Image

    env = make_cloud_env(2)
    written = run_viewer(env, steps=6, out=tmp_path, color="frame", gif=True, png=False, dpi=40)
    assert written == [tmp_path / "episode.gif"]
    with Image.open(written[0]) as gif:
        assert gif.n_frames == 8  # reset, 4 steps (episode end), reset, 2 steps


def test_model_actions(tmp_path):
    class Zero:
        calls = 0

        def predict(self, obs, deterministic=False):
            Zero.calls += 1
            return np.zeros(3, np.float32), None

    run_viewer(make_cloud_env(), steps=2, out=tmp_path, model=Zero(), dpi=40)
    assert Zero.calls == 2


def test_saved_drq_model_drives_the_viewer(tmp_path):
    from sb3_pointcloud.drq import DrQ
    from sb3_pointcloud.policy_aliases import register_policy_aliases

    register_policy_aliases()
    DrQ("PointCloudPolicy", make_cloud_env(), learning_starts=1000, buffer_size=10).save(tmp_path / "m.zip")
    args = ["test_viz/Sphere-v0", "--steps", "2", "--out", str(tmp_path / "out"), "--dpi", "40"]
    written = main([*args, "--model", str(tmp_path / "m.zip"), "--algo", "drq"])
    assert len(written) == 3


@pytest.mark.parametrize("source", ["new_obs", "replay_buffer"])
def test_tensorboard_callback_logs_mesh(tmp_path, source):
    from stable_baselines3 import SAC
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    from sb3_pointcloud.common.callbacks import PointCloudTensorboardCallback

    model = SAC(
        "MlpPolicy", make_cloud_env(), learning_starts=100, buffer_size=50, tensorboard_log=str(tmp_path)
    )
    callback = PointCloudTensorboardCallback(log_freq=3, max_points=40, color="group", source=source)
    model.learn(7, callback=callback)
    events = list(tmp_path.rglob("events.out.tfevents.*"))
    assert events
    plugins, tags = set(), set()
    for path in events:
        for event in EventFileLoader(str(path)).Load():
            for value in event.summary.value:
                plugins.add(value.metadata.plugin_data.plugin_name)
                tags.add(value.tag)
    assert "mesh" in plugins and any(t.startswith("observation/point_cloud") for t in tags)
    assert callback.num_logged == 2  # steps 3 and 6


def test_callback_without_tensorboard_is_a_no_op():
    from stable_baselines3 import SAC

    from sb3_pointcloud.common.callbacks import PointCloudTensorboardCallback

    model = SAC("MlpPolicy", make_cloud_env(), learning_starts=100, buffer_size=50)
    callback = PointCloudTensorboardCallback(log_freq=1)
    with pytest.warns(UserWarning, match="TensorBoard"):
        model.learn(2, callback=callback)
    assert callback.num_logged == 0


@pytest.mark.skipif(importlib.util.find_spec("mkdocs") is None, reason="mkdocs not installed (docs extra)")
def test_docs_build_strict(tmp_path):
    for module in ("material", "mkdocstrings_handlers.python"):
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"{module} not installed (docs extra)")
    site = tmp_path / "site"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "mkdocs",
            "build",
            "--strict",
            "-q",
            "-f",
            str(ROOT / "mkdocs.yml"),
            "-d",
            str(site),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert (site / "index.html").exists() and (site / "api" / "index.html").exists()
    shutil.rmtree(site)
