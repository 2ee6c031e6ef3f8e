"""Observation pipeline: lifting against analytic scenes, post-processing, stacking, wrappers."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_pointcloud.common.wrappers import PointCloudFrameStack, PointCloudObservation
from sb3_pointcloud.pointcloud import (
    BoxCrop,
    CameraFrame,
    DistanceClip,
    DropGroups,
    GroundSplit,
    GroupSampler,
    PointCloud,
    PointCloudBox,
    PointCloudProcessor,
    SegmentationGroups,
    intrinsics_from_fovy,
    lift_depth,
    look_at,
    project_points,
    stack_frames,
)
from sb3_pointcloud.pointcloud.camera import opencv_pose
from sb3_pointcloud.pointcloud.processing import allocate_quota

H, W = 48, 64


def plane_depth(pose_gl: np.ndarray, K: np.ndarray, height: float) -> np.ndarray:
    """Analytic depth image of the plane z = height seen by an OpenGL-convention camera."""
    pose = opencv_pose(pose_gl, "opengl")
    v, u = np.mgrid[0:H, 0:W] + 0.5
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    rays_world = rays_cam @ pose[:3, :3].T  # unit-z camera rays, expressed in the world
    t = (height - pose[2, 3]) / rays_world[..., 2]  # depth along the optical axis
    return np.where(t > 0, t, np.inf)


def make_frame(depth, pose, K, convention="opengl", seg=None, rgb=None):
    rgb = np.full((*depth.shape, 3), 128, np.uint8) if rgb is None else rgb
    return CameraFrame(rgb, depth, K, pose, convention=convention, segmentation=seg)


@pytest.fixture
def camera():
    return look_at(np.array([0.5, -3.0, 2.0]), np.array([0.0, 0.0, 0.0])), intrinsics_from_fovy(60, W, H)


def test_plane_lifts_to_its_height(camera):
    pose, K = camera
    depth = plane_depth(pose, K, 0.25)
    lifted = lift_depth(make_frame(depth, pose, K))
    assert lifted.num_invalid == np.count_nonzero(~np.isfinite(depth))
    assert np.abs(lifted.xyz[:, 2] - 0.25).max() < 1e-6 * 10  # float32 output, metres-scale scene
    assert lifted.rgb.dtype == np.float32 and np.allclose(lifted.rgb, 128 / 255)


def test_box_top_and_size(camera):
    """A box of known size on the floor: its top face lifts to its height and its xy extent."""
    pose, K = camera
    top = 0.4
    depth_floor = plane_depth(pose, K, 0.0)
    depth_top = plane_depth(pose, K, top)
    # The top face covers pixels whose ray hits z=top inside |x|,|y| <= 0.5.
    pose_cv = opencv_pose(pose, "opengl")
    v, u = np.mgrid[0:H, 0:W] + 0.5
    rays = (
        np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1) @ pose_cv[:3, :3].T
    )
    hit = pose_cv[:3, 3] + rays * depth_top[..., None]
    on_top = (np.abs(hit[..., 0]) <= 0.5) & (np.abs(hit[..., 1]) <= 0.5)
    depth = np.where(on_top, depth_top, depth_floor)
    lifted = lift_depth(make_frame(depth, pose, K))
    top_pts = lifted.xyz[np.abs(lifted.xyz[:, 2] - top) < 1e-5]
    assert len(top_pts) == on_top.sum()
    assert np.abs(top_pts[:, :2]).max() <= 0.5 + 1e-6


@pytest.mark.parametrize("convention", ["opengl", "opencv"])
def test_round_trip_world_pixel_world(camera, convention):
    pose_gl, K = camera
    pose = pose_gl if convention == "opengl" else opencv_pose(pose_gl, "opengl")
    rng = np.random.default_rng(0)
    points = rng.uniform(-1, 1, size=(200, 3))
    uv, z = project_points(points, K, pose, convention)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H) & (z > 0)
    assert inside.sum() > 50
    # Put each point's depth at its pixel and shift K so that the pixel centre is the projection.
    for p, (u, v), d in zip(points[inside][:20], uv[inside][:20], z[inside][:20], strict=True):
        row, col = int(v), int(u)
        K_shift = K.copy()
        K_shift[0, 2] += (col + 0.5) - u
        K_shift[1, 2] += (row + 0.5) - v
        depth = np.full((H, W), np.nan)
        depth[row, col] = d
        lifted = lift_depth(make_frame(depth, pose, K_shift, convention))
        assert lifted.xyz.shape == (1, 3)
        np.testing.assert_allclose(lifted.xyz[0], p, atol=1e-6)


def test_conventions_agree(camera):
    """The same physical camera described in either convention lifts to the same world points."""
    pose_gl, K = camera
    depth = plane_depth(pose_gl, K, 0.0)
    a = lift_depth(make_frame(depth, pose_gl, K, "opengl")).xyz
    b = lift_depth(make_frame(depth, opencv_pose(pose_gl, "opengl"), K, "opencv")).xyz
    np.testing.assert_allclose(a, b, atol=1e-6)


def test_opengl_camera_looks_along_minus_z():
    K = intrinsics_from_fovy(90, W, H)
    depth = np.ones((H, W))
    xyz = lift_depth(make_frame(depth, np.eye(4), K, "opengl")).xyz
    assert np.allclose(xyz[:, 2], -1.0)
    xyz_cv = lift_depth(make_frame(depth, np.eye(4), K, "opencv")).xyz
    assert np.allclose(xyz_cv[:, 2], 1.0)
    # Row 0 is the top of the image: y up (OpenGL) → positive y; y down (OpenCV) → negative y.
    assert xyz[0, 1] > 0 and xyz_cv[0, 1] < 0


# ----- bad input -----


def test_nan_inf_depth_dropped_and_counted(camera):
    pose, K = camera
    depth = plane_depth(pose, K, 0.0)
    depth[0, :5] = np.nan
    depth[1, :3] = np.inf
    depth[2, :2] = -1.0
    lifted = lift_depth(make_frame(depth, pose, K))
    assert np.isfinite(lifted.xyz).all()
    assert lifted.num_invalid == np.count_nonzero(~(np.isfinite(depth) & (depth > 0)))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(rgb=np.zeros((H, W + 1, 3), np.uint8)), "rgb must be"),
        (dict(rgb=np.zeros((H, W, 3), np.float32)), "uint8"),
        (dict(segmentation=np.zeros((H - 1, W), np.int32)), "segmentation must be"),
        (dict(segmentation=np.zeros((H, W), np.float32)), "integer"),
        (dict(convention="directx"), "Unknown camera convention"),
        (dict(intrinsics=np.eye(4)), "intrinsics"),
    ],
)
def test_frame_validation(kwargs, match):
    base = dict(
        rgb=np.zeros((H, W, 3), np.uint8), depth=np.ones((H, W)), intrinsics=np.eye(3), cam_to_world=np.eye(4)
    )
    with pytest.raises(ValueError, match=match):
        CameraFrame(**{**base, **kwargs})


@pytest.mark.parametrize("targets", [{"agent": 0}, {"agent": -1}, {"agent": 2.5}, {}])
def test_bad_targets(targets):
    with pytest.raises(ValueError):
        GroupSampler(targets)


# ----- post-processing -----


def synthetic_cloud(rng, n_agent=100, n_ground=50, camera=(0.0, 0.0, 5.0)) -> PointCloud:
    agent = rng.uniform([-1, -1, 0.1], [1, 1, 1], size=(n_agent, 3))
    ground = np.c_[rng.uniform(-2, 2, size=(n_ground, 2)), rng.uniform(0, 0.005, n_ground)]
    xyz = np.concatenate([agent, ground]).astype(np.float32)
    n = len(xyz)
    return PointCloud(
        xyz=xyz,
        rgb=rng.uniform(size=(n, 3)).astype(np.float32),
        groups=np.zeros(n, np.int64),
        group_names=["agent"],
        camera_index=np.zeros(n, np.int64),
        camera_positions=np.array([camera]),
        segmentation=np.r_[np.full(n_agent, 7), np.full(n_ground, 3)].astype(np.int32),
    )


def test_ground_split():
    cloud = GroundSplit(0.008)(synthetic_cloud(np.random.default_rng(0)))
    assert cloud.counts() == {"agent": 100, "ground": 50}
    known_floor = GroundSplit(0.008, ground_height=-1.0)(synthetic_cloud(np.random.default_rng(0)))
    assert known_floor.counts()["ground"] == 0


def test_distance_clip_and_box_crop():
    cloud = synthetic_cloud(np.random.default_rng(0))
    dist = np.linalg.norm(cloud.xyz - cloud.camera_positions[0], axis=1)
    assert len(DistanceClip(5.0)(cloud)) == np.count_nonzero(dist <= 5.0)
    cropped = BoxCrop([-1, -1, 0.05], [1, 1, 1])(cloud)
    assert len(cropped) == 100 and cropped.xyz[:, 2].min() >= 0.05
    with pytest.raises(ValueError):
        BoxCrop([1, 1, 1], [0, 0, 0])
    with pytest.raises(ValueError):
        DistanceClip(0)


def test_segmentation_groups_and_drop():
    cloud = SegmentationGroups({7: "robot"}, default="other")(synthetic_cloud(np.random.default_rng(0)))
    assert cloud.counts() == {"agent": 0, "other": 50, "robot": 100}
    assert DropGroups(["other"])(cloud).counts()["other"] == 0
    no_seg = synthetic_cloud(np.random.default_rng(0))
    no_seg.segmentation = None
    with pytest.raises(ValueError, match="segmentation"):
        SegmentationGroups({7: "robot"})(no_seg)


def test_group_targets_honoured():
    cloud = GroundSplit()(synthetic_cloud(np.random.default_rng(0), n_agent=500, n_ground=300))
    sampler = GroupSampler({"agent": 64, "ground": 21})
    idx = sampler.indices(cloud, np.random.default_rng(1))
    assert len(idx) == 85 and len(np.unique(idx)) == 85
    names = np.array(cloud.group_names)[cloud.groups[idx]]
    assert (names == "agent").sum() == 64 and (names == "ground").sum() == 21


def test_padding_repeats_real_points():
    cloud = GroundSplit()(synthetic_cloud(np.random.default_rng(0), n_agent=10, n_ground=50))
    idx = GroupSampler({"agent": 64, "ground": 16}).indices(cloud, np.random.default_rng(0))
    agent_idx = idx[cloud.groups[idx] == cloud.group_names.index("agent")]
    assert len(agent_idx) == 64 and set(agent_idx) == set(range(10))  # every real point, only real points


def test_padding_invariance_of_max():
    """Max over points (what PointNet pools) of the padded cloud equals that of the real points."""
    rng = np.random.default_rng(0)
    cloud = synthetic_cloud(rng, n_agent=7, n_ground=0)
    processor = PointCloudProcessor(GroupSampler({"agent": 128}))
    proc_pts = processor.sampler.indices(cloud, rng)
    feats = np.c_[cloud.xyz, cloud.rgb]
    np.testing.assert_array_equal(feats[proc_pts].max(0), feats.max(0))
    np.testing.assert_array_equal(feats[proc_pts].min(0), feats.min(0))


def test_empty_group_gives_quota():
    cloud = GroundSplit(ground_height=-10)(synthetic_cloud(np.random.default_rng(0)))  # no ground
    idx = GroupSampler({"agent": 60, "ground": 20}).indices(cloud, np.random.default_rng(0))
    assert len(idx) == 80 and (cloud.groups[idx] == 0).all()
    np.testing.assert_array_equal(allocate_quota([3, 0, 5], [0, 4, 9]), [0, 0, 8])
    np.testing.assert_array_equal(allocate_quota([10, 5, 5], [0, 1, 1]), [0, 10, 10])


def make_frames(depth_value: float | None = None):
    pose = look_at(np.array([0.0, -2.0, 2.0]), np.zeros(3))
    K = intrinsics_from_fovy(60, W, H)
    depth = plane_depth(pose, K, 0.0) if depth_value is None else np.full((H, W), depth_value)
    return [make_frame(depth, pose, K)]


def test_empty_cloud_is_defined():
    processor = PointCloudProcessor(GroupSampler({"agent": 32, "ground": 8}), steps=[GroundSplit()])
    out = processor(make_frames(np.nan), np.random.default_rng(0))
    assert out.empty and out.points.shape == (40, 6) and not np.isnan(out.points).any()
    assert (out.points == 0).all() and out.num_invalid == H * W
    clipped = PointCloudProcessor(GroupSampler({"agent": 16}), steps=[DistanceClip(0.01)])
    assert clipped(make_frames(), np.random.default_rng(0)).empty


def test_processor_layout_and_determinism():
    processor = PointCloudProcessor(
        GroupSampler({"agent": 32, "ground": 8}),
        steps=[DistanceClip(10), GroundSplit()],
        group_channels=["ground"],
    )
    assert processor.layout.channel_names == ("x", "y", "z", "r", "g", "b", "seg_ground")
    a = processor(make_frames(), np.random.default_rng(3)).points
    b = processor(make_frames(), np.random.default_rng(3)).points
    np.testing.assert_array_equal(a, b)
    assert a.shape == (40, 7) and a.dtype == np.float32


def test_fps_spreads_points():
    rng = np.random.default_rng(0)
    cloud = synthetic_cloud(rng, n_agent=400, n_ground=0)
    fps = GroupSampler({"agent": 16}, method="fps").indices(cloud, np.random.default_rng(0))
    assert len(np.unique(fps)) == 16
    d = np.linalg.norm(cloud.xyz[fps, None] - cloud.xyz[None, fps], axis=-1) + np.eye(16) * 99
    uni = GroupSampler({"agent": 16}).indices(cloud, np.random.default_rng(0))
    du = np.linalg.norm(cloud.xyz[uni, None] - cloud.xyz[None, uni], axis=-1) + np.eye(16) * 99
    assert d.min() > du.min()


# ----- stacking -----


def test_stack_layout():
    frames = [np.full((5, 6), i, np.float32) for i in range(3)]
    out = stack_frames(frames)
    assert out.shape == (15, 9)
    for i in range(3):
        block = out[5 * i : 5 * (i + 1)]
        assert (block[:, :6] == i).all()
        np.testing.assert_array_equal(block[:, 6:], np.eye(3)[np.full(5, i)])
    assert stack_frames(frames[:1]).shape == (5, 6)
    with pytest.raises(ValueError):
        stack_frames([np.zeros((5, 6)), np.zeros((4, 6))])


@settings(max_examples=300, deadline=None)
@given(
    n_agent=st.integers(0, 60),
    n_ground=st.integers(0, 60),
    t_agent=st.integers(0, 50),
    t_ground=st.integers(0, 50),
    seed=st.integers(0, 2**32 - 1),
)
def test_sampler_properties(n_agent, n_ground, t_agent, t_ground, seed):
    """Any group sizes and targets: exact total, only real points, real points when available."""
    if t_agent + t_ground == 0:
        with pytest.raises(ValueError):
            GroupSampler({"agent": t_agent, "ground": t_ground})
        return
    cloud = GroundSplit()(synthetic_cloud(np.random.default_rng(seed), n_agent, n_ground))
    idx = GroupSampler({"agent": t_agent, "ground": t_ground}).indices(cloud, np.random.default_rng(seed))
    if n_agent + n_ground == 0:
        assert len(idx) == 0
        return
    assert len(idx) == t_agent + t_ground
    assert ((idx >= 0) & (idx < len(cloud))).all()
    counts = {
        g: np.count_nonzero(cloud.groups[idx] == cloud.group_names.index(g)) for g in ("agent", "ground")
    }
    real = cloud.counts()
    for g, t in (("agent", t_agent), ("ground", t_ground)):
        if real[g] > 0 and real[g] >= counts[g]:
            assert len(np.unique(idx[cloud.groups[idx] == cloud.group_names.index(g)])) == counts[g]
        if real[g] > 0 and all(v > 0 for v in real.values()):
            assert counts[g] == t


@settings(max_examples=200, deadline=None)
@given(
    h=st.integers(1, 12),
    w=st.integers(1, 12),
    seed=st.integers(0, 2**32 - 1),
    bad_fraction=st.floats(0, 1),
)
def test_lift_random_shapes_and_values(h, w, seed, bad_fraction):
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.1, 20, size=(h, w))
    bad = rng.uniform(size=(h, w)) < bad_fraction
    depth[bad] = rng.choice([np.nan, np.inf, -np.inf, 0.0, -1.0], size=bad.sum())
    frame = CameraFrame(
        rng.integers(0, 256, (h, w, 3), dtype=np.uint8), depth, intrinsics_from_fovy(45, w, h), np.eye(4)
    )
    lifted = lift_depth(frame)
    assert lifted.xyz.shape == (h * w - bad.sum(), 3) and lifted.num_invalid == bad.sum()
    assert np.isfinite(lifted.xyz).all() and ((lifted.rgb >= 0) & (lifted.rgb <= 1)).all()


# ----- wrappers -----


class PlaneEnv(gym.Env):
    """A camera over a floor plane with a floating square: implements render_camera_frames()."""

    observation_space = spaces.Box(-1, 1, (2,), np.float32)
    action_space = spaces.Box(-1, 1, (1,), np.float32)

    def __init__(self, empty: bool = False):
        self.empty, self.t = empty, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.full(2, self.t / 10, np.float32), 0.0, False, self.t >= 5, {}

    def render_camera_frames(self):
        return make_frames(np.nan if self.empty else None)


def make_processor():
    return PointCloudProcessor(GroupSampler({"agent": 24, "ground": 8}), steps=[GroundSplit()])


def test_observation_wrapper_space_and_info():
    env = PointCloudObservation(PlaneEnv(), make_processor())
    assert isinstance(env.observation_space, PointCloudBox)
    assert env.channel_names == ("x", "y", "z", "r", "g", "b")
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert info["point_cloud"]["counts"]["ground"] > 0 and not info["point_cloud"]["empty"]
    dict_env = PointCloudObservation(PlaneEnv(), make_processor(), include_state=True)
    obs, _ = dict_env.reset(seed=0)
    assert set(obs) == {"points", "state"} and dict_env.observation_space.contains(obs)


def test_wrapper_needs_protocol():
    with pytest.raises(TypeError, match="render_camera_frames"):
        PointCloudObservation(gym.make("Pendulum-v1"), make_processor())


def test_wrapper_seeded_determinism():
    obs = []
    for _ in range(2):
        env = PointCloudObservation(PlaneEnv(), make_processor())
        first, _ = env.reset(seed=42)
        second, *_ = env.step(env.action_space.sample())
        obs.append((first, second))
    np.testing.assert_array_equal(obs[0][0], obs[1][0])
    np.testing.assert_array_equal(obs[0][1], obs[1][1])
    assert not np.array_equal(obs[0][0], obs[0][1])  # fresh draw each step


def test_frame_stack_wrapper_never_mixes_episodes():
    env = PointCloudFrameStack(PointCloudObservation(PlaneEnv(), make_processor(), include_state=True), 3)
    assert env.observation_space["points"].shape == (96, 9)
    assert env.channel_names[-3:] == ("frame0", "frame1", "frame2")
    obs, _ = env.reset(seed=0)
    blocks = obs["points"].reshape(3, 32, 9)
    assert all(np.array_equal(blocks[0, :, :6], b[:, :6]) for b in blocks)  # k copies of the first frame
    obs2, *_ = env.step(env.action_space.sample())
    blocks2 = obs2["points"].reshape(3, 32, 9)
    np.testing.assert_array_equal(blocks2[1, :, :6], blocks[2, :, :6])
    assert env.observation_space.contains(obs2)
    with pytest.raises(TypeError):
        PointCloudFrameStack(PlaneEnv(), 2)


class MovingCameraPlaneEnv(PlaneEnv):
    """:class:`PlaneEnv` whose camera rises with every step and every episode, so that no two frames of a
    run are the same."""

    def __init__(self):
        super().__init__()
        self.episode = -1

    def reset(self, *, seed=None, options=None):
        self.episode += 1
        return super().reset(seed=seed, options=options)

    def render_camera_frames(self):
        pose = look_at(np.array([0.0, -2.0, 2.0 + 0.1 * self.t + 0.03 * self.episode]), np.zeros(3))
        K = intrinsics_from_fovy(60, W, H)
        return [make_frame(plane_depth(pose, K, 0.0), pose, K)]


def test_frame_stack_starts_each_episode_afresh():
    """Across an episode boundary (truncation after 5 steps): the last observation of an episode holds its
    last 3 frames, and the next episode's first observation holds only its own first frame, 3 times."""
    env = PointCloudFrameStack(PointCloudObservation(MovingCameraPlaneEnv(), make_processor()), 3)
    obs, _ = env.reset(seed=0)
    seen = [obs.reshape(3, 32, 9)[-1, :, :6]]  # the newest frame of each observation
    truncated = False
    while not truncated:
        obs, _, _, truncated, _ = env.step(env.action_space.sample())
        seen.append(obs.reshape(3, 32, 9)[-1, :, :6])
    assert len(seen) == 6  # frames t = 0..5 of episode 0, all different
    assert not any(np.array_equal(a, b) for i, a in enumerate(seen) for b in seen[i + 1 :])
    last = obs.reshape(3, 32, 9)[..., :6]
    for block, frame in zip(last, seen[-3:], strict=True):
        np.testing.assert_array_equal(block, frame)
    first, _ = env.reset()
    blocks = first.reshape(3, 32, 9)[..., :6]
    assert all(np.array_equal(blocks[0], b) for b in blocks)  # 3 copies of the new episode's first frame
    assert not any(np.array_equal(blocks[0], frame) for frame in seen)  # nothing of the old episode


def test_empty_cloud_through_wrapper():
    env = PointCloudObservation(PlaneEnv(empty=True), make_processor())
    obs, info = env.reset(seed=0)
    assert info["point_cloud"]["empty"] and obs.shape == (32, 6) and np.isfinite(obs).all()


@pytest.mark.parametrize("max_distance", [2.5, 3.0, 4.0, 100.0])
def test_leading_clip_in_lift_equals_clip_step(max_distance):
    """The processor folds a leading DistanceClip into the lift: same points as clipping afterwards."""
    frames = make_frames()
    frames[0].depth[0, :4] = np.nan
    folded = PointCloudProcessor(
        GroupSampler({"agent": 8}), steps=[DistanceClip(max_distance), GroundSplit()]
    )
    reference = GroundSplit()(DistanceClip(max_distance)(PointCloud.from_frames(frames)))
    cloud = folded.filter(frames)
    np.testing.assert_allclose(cloud.xyz, reference.xyz, atol=1e-6)
    assert cloud.counts() == reference.counts() and cloud.num_invalid == reference.num_invalid == 4
