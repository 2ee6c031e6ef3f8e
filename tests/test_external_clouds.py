"""Point clouds from any simulator or sensor: DepthToPointCloud and RawPointCloud
(sb3_pointcloud.common.wrappers.external)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from envs import check_fresh_process_load, quiet_env_checks
from gymnasium import spaces
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from sb3_pointcloud.common.wrappers import DepthCamera, DepthToPointCloud, PointCloudFrameStack, RawPointCloud
from sb3_pointcloud.drq import DrQ
from sb3_pointcloud.envs.mujoco_scene import MujocoCameraFrames
from sb3_pointcloud.pointcloud import GroupSampler, PointCloudProcessor, SegmentationGroups

NEAR, FAR = 0.05, 100.0


class DepthObservations(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """A MuJoCo env that returns its camera's images as observations, as another simulator would: depth in
    one of the DepthCamera conventions, rgb, the geom-id label image and the env's own state. The camera
    matrices are those of the last frames (``frames``), read by the DepthCamera's callables."""

    def __init__(self, env: gym.Env, depth: str = "z"):
        gym.utils.RecordConstructorArgs.__init__(self, depth=depth)
        super().__init__(env)
        self.depth = depth
        self.frames = None
        frame = self._frames()[0]
        h, w = frame.shape
        self.observation_space = spaces.Dict(
            {
                "depth": spaces.Box(0, np.inf, (h, w), np.float64),
                "rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
                "label": spaces.Box(-1, 2**20, (h, w), np.int64),
                "state": env.observation_space,
            }
        )

    def _frames(self):
        self.frames = self.env.get_wrapper_attr("render_camera_frames")()
        return self.frames

    def _obs(self, obs):
        frame = self._frames()[0]
        z = np.asarray(frame.depth, np.float64)
        if self.depth == "ray":
            v, u = np.mgrid[0 : z.shape[0], 0 : z.shape[1]] + 0.5
            k = frame.intrinsics
            rays = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u)], -1)
            z = z * np.linalg.norm(rays, axis=-1)
        elif self.depth == "opengl_buffer":
            with np.errstate(divide="ignore", invalid="ignore"):
                z = np.where(np.isfinite(z), FAR * (z - NEAR) / (z * (FAR - NEAR)), 1.0)
        return {"depth": z, "rgb": frame.rgb, "label": frame.segmentation.astype(np.int64), "state": obs}

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return self._obs(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._obs(obs), reward, terminated, truncated, info


def mujoco_frames_env(size: int = 32) -> gym.Env:
    return MujocoCameraFrames(gym.make("HalfCheetah-v5"), cameras=["track"], width=size, height=size)


def camera(depth: str = "z") -> DepthCamera:
    return DepthCamera(
        intrinsics=lambda env: env.get_wrapper_attr("frames")[0].intrinsics,
        cam_to_world=lambda env: env.get_wrapper_attr("frames")[0].cam_to_world,
        depth_key="depth",
        rgb_key="rgb",
        label_key="label",
        depth=depth,
        near=NEAR if depth == "opengl_buffer" else None,
        far=FAR if depth == "opengl_buffer" else None,
        convention="opengl",
    )


PROCESSOR = PointCloudProcessor(GroupSampler({"agent": 128}), far=50.0)


@pytest.mark.parametrize("depth", ["z", "ray", "opengl_buffer"])
def test_depth_lifting_matches_the_mujoco_path(depth):
    """The same rendered depth, given as an observation in each convention, lifts to the points of the
    package's own MuJoCo path within 1 mm (same pixels, same order), with the same colours and labels."""
    env = DepthToPointCloud(DepthObservations(mujoco_frames_env(), depth), camera(depth), processor=PROCESSOR)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"points", "state"} and obs["points"].shape == (128, 6)
    for _ in range(3):
        obs, *_ = env.step(env.action_space.sample())
    reference = PROCESSOR.filter(env.get_wrapper_attr("frames"))
    lifted = PROCESSOR.filter(env.camera_frames())
    assert len(lifted) == len(reference) > 100
    assert np.abs(lifted.xyz - reference.xyz).max() < 1e-3
    np.testing.assert_array_equal(lifted.rgb, reference.rgb)
    np.testing.assert_array_equal(lifted.segmentation, reference.segmentation)


def test_depth_wrapper_checks_its_input():
    inner = DepthObservations(mujoco_frames_env())
    with pytest.raises(ValueError, match="not in the observation space"):
        DepthToPointCloud(inner, DepthCamera(np.eye(3), np.eye(4), depth_key="distance"))
    with pytest.raises(ValueError, match="near < far"):
        DepthCamera(np.eye(3), np.eye(4), depth="opengl_buffer")
    with pytest.raises(ValueError, match="depth must be one of"):
        DepthCamera(np.eye(3), np.eye(4), depth="disparity")
    env = DepthToPointCloud(inner, camera(), processor=PROCESSOR)
    env.reset(seed=0)
    env.counter.raw = {**env.counter.raw, "depth": np.full((32, 32), np.nan)}
    with pytest.raises(ValueError, match=r"episode 1 step 0: depth image .* NaN"):
        env.camera_frames()
    env.counter.raw = {**env.counter.raw, "depth": np.zeros((32, 32))}  # no return anywhere
    with pytest.raises(ValueError, match="episode 1 step 0: the cloud is empty"):
        env._points({})


def test_depth_wrapper_stacks_frames_and_passes_the_checkers():
    env = PointCloudFrameStack(
        DepthToPointCloud(DepthObservations(mujoco_frames_env()), camera(), PROCESSOR), 3
    )
    obs, _ = env.reset(seed=0)
    assert obs["points"].shape == (3 * 128, 6 + 3)
    quiet_env_checks(DepthToPointCloud(DepthObservations(mujoco_frames_env()), camera(), PROCESSOR))


def test_y_up_world_is_turned_to_z_up():
    pose_y_up = np.eye(4)
    pose_y_up[:3, 3] = [1.0, 2.0, 3.0]  # 2 m up in a y-up world
    cam = DepthCamera(np.eye(3), pose_y_up, world_up="y")
    _, pose = cam.matrices(None)  # type: ignore[arg-type]
    np.testing.assert_allclose(pose[:3, 3], [1.0, -3.0, 2.0])


# --- RawPointCloud -------------------------------------------------------------------------------------


class VariableCloudEnv(gym.Env):
    """Returns clouds of a different size every step (``sizes`` in turn), xyz + rgb (0-255) + label, as a
    stacked gymnasium Sequence, in a Dict with proprioception (``dict_obs``) or bare."""

    def __init__(self, sizes=(7, 300, 40, 0), dict_obs: bool = True, graph: bool = False):
        point = spaces.Box(-10, 300, (7,), np.float32)
        cloud = spaces.Graph(point, None) if graph else spaces.Sequence(point, stack=True)
        self.observation_space = (
            spaces.Dict({"cloud": cloud, "qpos": spaces.Box(-1, 1, (2,))}) if dict_obs else cloud
        )
        self.action_space = spaces.Box(-1, 1, (2,), np.float32)
        self.sizes, self.dict_obs, self.graph = sizes, dict_obs, graph
        self.t = 0

    def _obs(self):
        n = self.sizes[self.t % len(self.sizes)]
        rng = np.random.default_rng(self.t)
        pts = np.c_[rng.uniform(-1, 1, (n, 3)), rng.integers(0, 256, (n, 3)), rng.integers(0, 2, (n, 1))]
        pts = pts.astype(np.float32)
        cloud = spaces.GraphInstance(pts, None, None) if self.graph else pts
        return {"cloud": cloud, "qpos": np.zeros(2, np.float32)} if self.dict_obs else cloud

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        return self._obs(), -float(np.abs(action).sum()), False, self.t >= 20, {}


CHANNELS = ("x", "y", "z", "r", "g", "b", "label")


def raw(env=None, **kwargs) -> RawPointCloud:
    kwargs = {"channels": CHANNELS, "num_points": 64, "rgb_scale": 1 / 255, **kwargs}
    return RawPointCloud(env or VariableCloudEnv(sizes=(7, 300, 640, 1)), key="cloud", **kwargs)


def test_raw_clouds_of_any_size_come_out_fixed_and_are_real_points():
    """From 1 point to 10x the target: always 64 of the step's own points (padding repeats them)."""
    env = raw()
    obs, _ = env.reset(seed=0)
    for t in range(4):
        source = env.counter.raw["cloud"]
        points = obs["points"]
        assert points.shape == (64, 6) and obs["state"].shape == (2,)
        rows = {tuple(np.round(r, 5)) for r in np.c_[source[:, :3], source[:, 3:6] / 255]}
        assert all(tuple(np.round(p, 5)) in rows for p in points)
        assert len({tuple(p) for p in points}) == min(64, len(source))
        if t < 3:
            obs, *_ = env.step(env.action_space.sample())


def test_raw_clouds_bad_input_names_the_step():
    env = raw(VariableCloudEnv(sizes=(5, 0)))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="episode 1 step 1: the observation holds no point"):
        env.step(env.action_space.sample())
    env = raw(VariableCloudEnv(sizes=(5,)))
    env.reset(seed=0)
    env.counter.raw = {"cloud": np.full((5, 7), np.nan, np.float32), "qpos": np.zeros(2)}
    with pytest.raises(ValueError, match="episode 1 step 0: 5 of 5 points have NaN"):
        env.read_points()
    env.counter.raw = {"cloud": np.zeros((5, 6), np.float32), "qpos": np.zeros(2)}
    with pytest.raises(ValueError, match=r"shape \(5, 6\), expected \(M, 7\)"):
        env.read_points()
    with pytest.raises(ValueError, match="lack"):
        raw(channels=("x", "y", "r"))
    with pytest.raises(ValueError, match="not in the observation space"):
        RawPointCloud(VariableCloudEnv(), key="points")


def test_raw_label_channel_feeds_the_groups():
    env = raw(label_groups={0: "robot", 1: "target"}, num_points=40)
    obs, _ = env.reset(seed=0)
    labels = env.counter.raw["cloud"][:, 6]
    counts = env.last_cloud.counts
    assert counts == {
        "agent": 0,
        "other": 0,
        "robot": int((labels == 0).sum()),
        "target": int((labels == 1).sum()),
    }
    assert obs["points"].shape == (40, 6)


@pytest.mark.parametrize("graph", [False, True])
def test_raw_bare_sequence_and_graph_observations(graph):
    env = RawPointCloud(VariableCloudEnv(dict_obs=False, graph=graph), channels=CHANNELS, num_points=16)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (16, 6)


def test_raw_wrapper_passes_the_checkers_and_stacks():
    quiet_env_checks(raw())
    obs, _ = PointCloudFrameStack(raw(), 2).reset(seed=0)
    assert obs["points"].shape == (128, 6 + 2)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    cloud=hnp.arrays(
        np.float32,
        st.tuples(st.integers(0, 200), st.integers(3, 8)),
        elements=st.one_of(st.floats(-1e6, 1e6, width=32), st.sampled_from([np.nan, np.inf, -np.inf])),
    )
)
def test_fuzzed_raw_clouds_give_points_of_the_cloud_or_a_clear_error(cloud):
    """Any array: a fixed-size cloud of its own points, or a ValueError (never NaN or zero filler)."""
    channels = ("x", "y", "z", *("_",) * (cloud.shape[1] - 3))
    env = RawPointCloud(
        VariableCloudEnv(dict_obs=False, sizes=(1,)), channels=("x", "y", "z", "r", "g", "b", "label")
    )
    env.reset(seed=0)
    env.channels = channels  # then read the fuzzed columns instead
    env.counter.raw = cloud
    try:
        points = env._points({})
    except ValueError as error:
        assert "episode 1 step 0" in str(error)
        assert len(cloud) == 0 or not np.isfinite(cloud[:, :3]).all()
        return
    assert points.shape == (512, 6) and np.isfinite(points).all()
    source = {tuple(r) for r in cloud[:, :3]}
    assert all(tuple(p) in source for p in points[:, :3])


# --- DrQ through each wrapper -------------------------------------------------------------------------


TINY = dict(learning_starts=100, batch_size=8, buffer_size=300, seed=0, policy_kwargs=dict(net_arch=[16]))


@pytest.mark.parametrize("wrapper", ["depth", "raw"])
def test_drq_smoke_run_200_steps_saves_and_loads(wrapper, tmp_path):
    if wrapper == "depth":
        processor = PointCloudProcessor(GroupSampler({"agent": 64}), far=50.0)
        env = DepthToPointCloud(DepthObservations(mujoco_frames_env(24)), camera(), processor)
    else:
        env = raw()
    model = DrQ("PointCloudPolicy", env, **TINY)
    model.learn(200)
    assert model.logger.name_to_value["train/n_updates"] == 100
    check_fresh_process_load({wrapper: model}, tmp_path, "sb3_pointcloud.drq", "DrQ")


# --- a real non-MuJoCo simulator: PyBullet's TinyRenderer through DepthToPointCloud ---------------------


class PyBulletScene(gym.Env):
    """A 5 cm cube at (0.1, -0.05) on PyBullet's plane, seen by one oblique camera: the observation is what
    ``getCameraImage`` returns (OpenGL depth buffer, colours, body ids)."""

    def __init__(self, size: int = 96):
        self.p = pytest.importorskip(
            "pybullet", reason="pybullet is an extra: pip install sb3_pointcloud[pybullet]"
        )
        import pybullet_data

        self.client = self.p.connect(self.p.DIRECT)
        self.p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        self.p.loadURDF("plane.urdf", physicsClientId=self.client)
        self.p.loadURDF(
            "cube_small.urdf", [0.1, -0.05, 0.025], useFixedBase=True, physicsClientId=self.client
        )
        self.size = size
        self.view = self.p.computeViewMatrix([0.4, -0.6, 0.5], [0.1, -0.05, 0.0], [0, 0, 1])
        self.proj = self.p.computeProjectionMatrixFOV(fov=50, aspect=1.0, nearVal=0.1, farVal=3.0)
        s = size
        self.observation_space = spaces.Dict(
            {
                "depth": spaces.Box(0, 1, (s, s), np.float32),
                "rgb": spaces.Box(0, 255, (s, s, 3), np.uint8),
                "label": spaces.Box(-1, 2**24, (s, s), np.int32),
            }
        )
        self.action_space = spaces.Box(-1, 1, (1,), np.float32)

    def _obs(self):
        s = self.size
        _, _, rgba, depth, label = self.p.getCameraImage(
            s, s, self.view, self.proj, renderer=self.p.ER_TINY_RENDERER, physicsClientId=self.client
        )
        return {
            "depth": np.asarray(depth, np.float32).reshape(s, s),
            "rgb": np.asarray(rgba, np.uint8).reshape(s, s, 4)[..., :3],
            "label": np.asarray(label, np.int32).reshape(s, s),
        }

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._obs(), {}

    def step(self, action):
        return self._obs(), 0.0, False, False, {}


def test_pybullet_depth_buffer_lifts_onto_the_scene():
    """opengl_camera's intrinsics, pose and depth-buffer linearisation, with the TinyRenderer's sample
    offset, put PyBullet's plane at z = 0 and the cube's points on the cube, within 1 mm."""
    from sb3_pointcloud.common.wrappers import TINY_RENDERER_OFFSET, opengl_camera

    scene = PyBulletScene()
    size = scene.size
    matrices = opengl_camera(scene.view, scene.proj, size, size, sample_offset=TINY_RENDERER_OFFSET)
    cam = DepthCamera(**matrices, rgb_key="rgb", label_key="label")
    processor = PointCloudProcessor(
        GroupSampler({"plane": 256, "cube": 256}), steps=[SegmentationGroups({0: "plane", 1: "cube"})]
    )
    env = DepthToPointCloud(scene, cam, processor)
    env.reset(seed=0)
    cloud = processor.filter(env.camera_frames())
    plane = cloud.xyz[cloud.segmentation == 0]
    cube = cloud.xyz[cloud.segmentation == 1]
    assert len(plane) > 1000 and len(cube) > 50
    assert np.abs(plane[:, 2]).max() < 1e-3
    low, high = np.array([0.075, -0.075, 0.0]), np.array([0.125, -0.025, 0.05])
    assert ((cube > low - 1e-3) & (cube < high + 1e-3)).all()
    assert cube[:, 2].max() > 0.045  # the top face is seen
