"""Any MuJoCo scene as a point-cloud env: Gymnasium MuJoCo envs, dm_control suite tasks, several cameras."""

from __future__ import annotations

import multiprocessing as mp

import gymnasium as gym
import numpy as np
import pytest
from envs import quiet_env_checks

import sb3_pointcloud  # noqa: F401  (registers the ids and the policy alias)
from sb3_pointcloud.envs.dmc_suite import make_dmc_suite, suite_tasks
from sb3_pointcloud.envs.gym_mujoco import (
    GYM_MUJOCO_TASKS,
    gym_mujoco_env_id,
    gym_mujoco_env_ids,
    make_gym_mujoco,
)
from sb3_pointcloud.envs.mujoco_scene import (
    FreeCamera,
    MujocoCameraFrames,
    MujocoCameraRig,
    ground_geoms,
    segmentation_groups,
    subtree_geoms,
)
from sb3_pointcloud.envs.pointcloud_env import make_pointcloud_env
from sb3_pointcloud.pointcloud import (
    DropGroups,
    GroupSampler,
    PointCloud,
    PointCloudBox,
    PointCloudProcessor,
    VoxelDeduplicate,
)

pytest.importorskip("dm_control")
mujoco = pytest.importorskip("mujoco")
pytest.importorskip("gymnasium.envs.mujoco.mujoco_env")

CHEETAH_CAMERAS = {
    "track": ["track"],
    "free": [FreeCamera(lookat=(0.0, 0.0, 0.3), distance=3.0, azimuth=60.0, elevation=-30.0)],
    "tracking free": [FreeCamera(distance=2.5, azimuth=120.0, elevation=-20.0, track_body="torso")],
}


def _filtered(env: gym.Env) -> PointCloud:
    """The unsampled cloud of the current step, with its groups."""
    return env.get_wrapper_attr("processor").filter(env.get_wrapper_attr("render_camera_frames")())


@pytest.mark.parametrize("cameras", list(CHEETAH_CAMERAS.values()), ids=list(CHEETAH_CAMERAS))
def test_halfcheetah_lifting_is_exact(cameras):
    env = make_pointcloud_env("HalfCheetah-v5", cameras, frame="world")
    env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step(env.action_space.sample())
    cloud = _filtered(env)
    ground = cloud.groups == cloud.group_names.index("ground")
    assert ground.sum() > 500 and (~ground).sum() > 100
    assert np.abs(cloud.xyz[ground, 2]).max() < 1e-3  # the floor at z = 0 +- 1 mm
    assert cloud.xyz[~ground, 2].min() > -1e-3  # nothing below the floor
    # The agent group is the cheetah: every point within its bounding sphere around the torso.
    torso = env.unwrapped.data.body("torso").xpos
    assert np.linalg.norm(cloud.xyz[~ground] - torso, axis=1).max() < 1.2
    # The observation is a sample of those points (world frame here), agent target + a third.
    assert obs.shape == (256 + 85, 6) and np.abs(obs[:, 2]).min() < 1e-3
    env.close()


def test_tracking_camera_defaults_to_camera_xy():
    env = gym.make("sb3_pointcloud/HalfCheetah-v5")
    assert env.get_wrapper_attr("processor").frame == "camera_xy"
    env.reset(seed=0)
    camera = env.get_wrapper_attr("render_camera_frames")()[0].position
    obs, *_ = env.step(env.action_space.sample())
    frame = env.get_wrapper_attr("render_camera_frames")()[0]
    assert not np.allclose(frame.position, camera)  # the track camera moved with the cheetah
    world = env.get_wrapper_attr("processor").filter([frame]).xyz
    # camera_xy: world height kept, x / y relative to the camera (here the cheetah is about 3 m ahead in y).
    assert 2.0 < np.median(obs[:, 1]) < 4.0 and np.abs(obs[:, 0]).max() < 10
    assert np.abs(obs[:, 2]).min() < 1e-3 and obs[:, 2].max() <= world[:, 2].max() + 1e-6
    env.close()


SPHERE = """
<mujoco>
  <visual><quality numslices="256" numstacks="128"/></visual>
  <worldbody>
    <light pos="0 0 3"/>
    <geom name="floor" type="plane" size="3 3 0.1" rgba=".8 .8 .8 1"/>
    <camera name="front" pos="0 -1.2 0.9" xyaxes="1 0 0 0 0.5 1"/>
    <body name="ball" pos="0.05 0.02 0.5">
      <freejoint/>
      <geom name="ball" type="sphere" size="0.15" rgba="1 0 0 1"/>
    </body>
  </worldbody>
</mujoco>
"""


def test_two_cameras_fuse_on_the_sphere_surface():
    model = mujoco.MjModel.from_xml_string(SPHERE)
    model.opt.gravity[:] = 0
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    side = FreeCamera(lookat=(0.0, 0.0, 0.5), distance=1.4, azimuth=0.0, elevation=-20.0)  # from -x
    rig = MujocoCameraRig(model, ["front", side], 96, 96)
    frames = rig.render(data)
    assert [f.name for f in frames] == ["front", "free1"]
    processor = PointCloudProcessor(
        GroupSampler({"ball": 512}),
        steps=[
            segmentation_groups(model, bodies={"ball": "ball"}, default="scene"),
            DropGroups(["scene"]),
            VoxelDeduplicate(0.004),
        ],
    )
    cloud = processor.filter(frames)
    assert set(np.unique(cloud.camera_index)) == {0, 1}  # both cameras see the ball
    centre = data.body("ball").xpos
    radial = np.linalg.norm(cloud.xyz - centre, axis=1)
    np.testing.assert_allclose(radial, 0.15, atol=1e-3)  # fused points on the surface +- 1 mm
    # The cameras overlap (the ball's -x, -y quarter): both saw it, de-duplication kept one per voxel.
    raw = PointCloudProcessor(GroupSampler({"ball": 512}), steps=list(processor.steps)[:2]).filter(frames)
    voxels = {tuple(v) for v in np.floor(cloud.xyz / 0.004).astype(int)}
    assert len(voxels) == len(cloud) < len(raw)
    raw_voxels = {tuple(v) for v in np.floor(raw.xyz / 0.004).astype(int)}
    assert voxels == raw_voxels  # every occupied voxel keeps a point
    out = processor(frames, np.random.default_rng(0))
    assert out.points.shape == (512, 6)
    np.testing.assert_allclose(np.linalg.norm(out.points[:, :3] - centre, axis=1), 0.15, atol=1e-3)
    rig.close()


def test_voxel_deduplicate_keeps_the_nearest_point_per_group():
    xyz = np.array([[0.001, 0, 0], [0.002, 0, 0], [0.003, 0, 0], [0.5, 0, 0]], dtype=np.float32)
    cloud = PointCloud(
        xyz=xyz,
        rgb=np.zeros_like(xyz),
        groups=np.array([0, 0, 1, 0]),
        group_names=["agent", "object"],
        camera_index=np.array([0, 1, 1, 0]),
        camera_positions=np.array([[-2.0, 0, 0], [1.0, 0, 0]]),
    )
    kept = VoxelDeduplicate(0.01)(cloud)
    # Voxel 0 of "agent": points 0 (2.001 m from camera 0) and 1 (0.998 m from camera 1) -> point 1.
    np.testing.assert_array_equal(kept.xyz, xyz[[1, 2, 3]])
    np.testing.assert_array_equal(kept.groups, [0, 1, 0])
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="voxel_size"):
            VoxelDeduplicate(bad)


PUSHER_CAMERAS = [
    FreeCamera(lookat=(0.0, 0.2, -0.3), distance=1.8, azimuth=90.0, elevation=-50.0),
    FreeCamera(lookat=(0.0, 0.2, -0.3), distance=1.8, azimuth=180.0, elevation=-40.0),
]


def make_pusher() -> gym.Env:
    """A manipulation scene seen by two cameras, groups by body name."""
    env = gym.make("Pusher-v5")
    model = env.unwrapped.model
    processor = PointCloudProcessor(
        GroupSampler({"robot": 256, "object": 128, "goal": 64}),
        steps=[
            segmentation_groups(
                model,
                bodies={"robot": "r_shoulder_pan_link", "object": "object", "goal": "goal"},
                default="table",
            ),
            DropGroups(["table"]),
            VoxelDeduplicate(0.005),
        ],
        group_channels=("robot", "object", "goal"),
    )
    return make_pointcloud_env(env, PUSHER_CAMERAS, processor, width=96, height=96)


KINDS = {
    "gymnasium HalfCheetah-v5": lambda: gym.make("sb3_pointcloud/HalfCheetah-v5"),
    "dm_control hopper-stand": lambda: make_pointcloud_env(("hopper", "stand")),
    "two cameras Pusher-v5": make_pusher,
}


@pytest.mark.parametrize("make", list(KINDS.values()), ids=list(KINDS))
def test_env_checkers_on_each_kind(make):
    env = make()
    assert isinstance(env.observation_space, PointCloudBox)
    quiet_env_checks(env)
    env.close()


def test_pusher_groups_by_body_name():
    env = make_pusher()
    obs, info = env.reset(seed=0)
    assert env.observation_space.layout.channel_names[6:] == ("seg_robot", "seg_object", "seg_goal")
    counts = info["point_cloud"]["counts"]
    assert counts["robot"] > 256 and counts["object"] > 20 and counts["goal"] > 20
    onehot = obs[:, 6:]
    np.testing.assert_array_equal(onehot.sum(axis=1), 1)
    np.testing.assert_array_equal(onehot.sum(axis=0), [256, 128, 64])
    data = env.unwrapped.data
    for column, body, radius in ((1, "object", 0.08), (2, "goal", 0.12)):
        points = obs[onehot[:, column] == 1, :3]
        assert np.linalg.norm(points - data.body(body).xpos, axis=1).max() < radius
    env.close()


def test_segmentation_groups_by_body_and_geom():
    env = gym.make("HalfCheetah-v5")
    model = env.unwrapped.model
    step = segmentation_groups(model, bodies={"robot": "torso", "front": "fthigh"}, geoms={"ground": "floor"})
    names = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g): n for g, n in step.mapping.items()}
    assert names["floor"] == "ground" and names["head"] == "robot" and names["ffoot"] == "front"
    assert names["bthigh"] == "robot" and len(names) == model.ngeom
    assert set(subtree_geoms(model, "fthigh")) == {
        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in ("fthigh", "fshin", "ffoot")
    }
    assert ground_geoms(model).tolist() == [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")]
    with pytest.raises(ValueError, match=r"Unknown body 'tail'.*'torso'"):
        segmentation_groups(model, bodies={"robot": "tail"})
    with pytest.raises(ValueError, match=r"Unknown geom 'ground'.*'floor'"):
        segmentation_groups(model, geoms={"ground": "ground"})
    env.close()


def test_clear_errors():
    with pytest.raises(ValueError, match=r"Unknown camera 'top'; the model's cameras are \['track'\]"):
        make_pointcloud_env("HalfCheetah-v5", cameras=["top"])
    with pytest.raises(ValueError, match=r"Camera id 3 out of range: the model has 1 cameras"):
        make_pointcloud_env("HalfCheetah-v5", cameras=[3])
    with pytest.raises(ValueError, match="non-empty list of cameras"):
        make_pointcloud_env("HalfCheetah-v5", cameras="track")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="CartPoleEnv is not a MuJoCo env"):
        make_pointcloud_env("CartPole-v1")
    with pytest.raises(ValueError, match="CartPoleEnv is not a MuJoCo env"):
        MujocoCameraFrames(gym.make("CartPole-v1"))
    with pytest.raises(
        ValueError, match=r"domain 'hopper' has no task 'run'; its tasks are \['stand', 'hop'\]"
    ):
        make_pointcloud_env(("hopper", "run"))
    with pytest.raises(ValueError, match="Unknown dm_control domain 'hoper'"):
        make_dmc_suite("hoper", "hop")
    with pytest.raises(ValueError, match="distance must be positive"):
        FreeCamera(distance=0.0)
    with pytest.raises(ValueError, match=r"Unknown FreeCamera fields \['fovy'\]"):
        make_pointcloud_env("HalfCheetah-v5", cameras=[{"distance": 3.0, "fovy": 60}])
    dict_camera = make_pointcloud_env("HalfCheetah-v5", cameras=[{"lookat": [0, 0, 0.3], "distance": 3.0}])
    assert dict_camera.get_wrapper_attr("camera_specs")[0] == {"lookat": [0, 0, 0.3], "distance": 3.0}
    assert dict_camera.get_wrapper_attr("rig").cameras[0].name == "free0"
    dict_camera.close()
    with pytest.raises(ValueError, match=r"Unknown body 'tail'"):
        make_pointcloud_env("HalfCheetah-v5", cameras=[FreeCamera(track_body="tail")])
    with pytest.raises(ValueError, match="num_points=64 only applies"):
        gym.make("sb3_pointcloud/Hopper-v5", obs_mode="rgb", num_points=64)
    from sb3_pointcloud.envs.rendering import MujocoCamera

    model = mujoco.MjModel.from_xml_string(SPHERE)
    fixed = mujoco.MjvCamera()  # type mjCAMERA_FREE by default
    fixed.type = mujoco.mjtCamera.mjCAMERA_FIXED
    with pytest.raises(ValueError, match="mjCAMERA_FREE or mjCAMERA_TRACKING"):
        MujocoCamera(model, fixed)
    ortho = FreeCamera().to_mjv(model)
    ortho.orthographic = 1
    with pytest.raises(NotImplementedError, match="perspective"):
        MujocoCamera(model, ortho)


def test_obs_modes_and_include_state():
    env = gym.make("sb3_pointcloud/Hopper-v5", obs_mode="rgbd", frame_stack=2)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (84, 84, 8) and obs.dtype == np.uint8
    env.close()
    env = gym.make("sb3_pointcloud/Hopper-v5", include_state=True, frame_stack=3)
    obs, _ = env.reset(seed=0)
    assert obs["points"].shape == (3 * (192 + 64), 9) and obs["state"].shape == (11,)
    env.close()
    env = gym.make("sb3_pointcloud/Hopper-state-v5")
    assert env.observation_space.shape == (11,)
    assert len(env.get_wrapper_attr("render_camera_frames")()) == 1  # frames are still there
    env.close()


def test_every_registered_locomotion_env():
    for gym_id, agent in GYM_MUJOCO_TASKS.items():
        env = gym.make(gym_mujoco_env_id(gym_id))
        obs, info = env.reset(seed=0)
        obs, reward, *_, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs) and obs.shape == (agent + agent // 3, 6), gym_id
        assert np.isfinite(reward) and info["point_cloud"]["counts"]["agent"] > 50, gym_id
        env.close()
    assert all(env_id in gym.registry for env_id in gym_mujoco_env_ids(with_modes=True))
    # What num_points=None resolves to, for the Optuna sampler of sb3_pointcloud.zoo.
    resolve = make_gym_mujoco.default_num_points  # type: ignore[attr-defined]
    assert resolve(gym.registry["sb3_pointcloud/Ant-pointcloud-v5"].kwargs) == 512


def test_point_statistics_cli_on_a_locomotion_env(capsys):
    from sb3_pointcloud.envs.stats import main

    main(["--env", "sb3_pointcloud/Hopper-v5", "--episodes", "1", "--steps", "3"])
    out = capsys.readouterr().out
    lines = {line.split()[0]: line.split() for line in out.splitlines()[2:]}
    assert set(lines) == {"agent", "ground"} and lines["agent"][1] == "192" and lines["ground"][1] == "64"
    assert 50 < float(lines["agent"][2]) < 84 * 84


def test_dm_control_planet_task_observes_like_the_registered_env():
    ours = make_pointcloud_env(("cheetah", "run"))  # both stack the paper's 3 frames by default
    planet = gym.make("sb3_pointcloud/dmc-cheetah-run-v0")
    assert ours.observation_space.shape == planet.observation_space.shape == (3 * 341, 9)
    a, _ = ours.reset(seed=3)
    b, _ = planet.reset(seed=3)
    np.testing.assert_array_equal(a, b)
    action = np.full(6, 0.3, dtype=np.float32)
    np.testing.assert_array_equal(ours.step(action)[0], planet.step(action)[0])
    ours.close()
    planet.close()


@pytest.mark.parametrize(
    ("domain", "task"), [("hopper", "hop"), ("point_mass", "easy"), ("quadruped", "walk"), ("walker", "run")]
)
def test_non_planet_dm_control_tasks(domain, task):
    env = make_pointcloud_env((domain, task))
    env.reset(seed=0)
    env.step(env.action_space.sample())
    cloud = _filtered(env)
    ground = cloud.groups == cloud.group_names.index("ground")
    assert ground.any() and (~ground).any()
    floor = env.unwrapped.physics.named.model.geom_pos[0, 2]  # each domain's first geom is its floor
    assert np.abs(cloud.xyz[ground, 2] - floor).max() < 1e-3
    assert env.unwrapped.action_repeat == 2
    env.close()


@pytest.mark.slow
def test_every_dm_control_domain():
    """One task of every suite domain builds, resets and steps with the default cameras and processor."""
    first_task = dict(reversed(suite_tasks()))  # domain -> its first task
    for domain, task in sorted(first_task.items()):
        env = make_pointcloud_env((domain, task))
        obs, info = env.reset(seed=0)
        obs, _, _, _, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs) and not info["point_cloud"]["empty"], (domain, task)
        env.close()


def _make_cheetah():
    return gym.make("sb3_pointcloud/HalfCheetah-v5")


def test_subproc_vec_env():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    mp.set_forkserver_preload(["stable_baselines3.common.vec_env.subproc_vec_env", "sb3_pointcloud.envs.dmc"])
    venv = SubprocVecEnv([_make_cheetah, _make_cheetah], start_method="forkserver")
    venv.seed(0)
    obs = venv.reset()
    assert obs.shape == (2, 341, 6) and not np.array_equal(obs[0], obs[1])
    obs, rewards, _dones, infos = venv.step(np.zeros((2, 6), dtype=np.float32))
    assert (
        obs.shape == (2, 341, 6) and rewards.shape == (2,) and infos[0]["point_cloud"]["counts"]["ground"] > 0
    )
    venv.close()


def test_sac_point_cloud_policy_smoke_run_on_halfcheetah():
    import torch as th
    from stable_baselines3 import SAC

    env = gym.make("sb3_pointcloud/HalfCheetah-v5", num_points=96)
    model = SAC(
        "PointCloudPolicy",
        env,
        learning_starts=100,
        batch_size=32,
        buffer_size=1000,
        train_freq=2,  # 100 gradient steps
        policy_kwargs=dict(
            net_arch=[64, 64], features_extractor_kwargs=dict(mlp_dims=(32, 64), features_dim=32)
        ),
        seed=0,
        device="cpu",
    )
    before = [p.detach().clone() for p in model.policy.actor.parameters()]
    model.learn(300)
    assert model.num_timesteps == 300 and model.replay_buffer.size() == 300
    changed = [not th.equal(a, b) for a, b in zip(before, model.policy.actor.parameters(), strict=True)]
    assert all(changed)  # the gradient steps moved every actor parameter (extractor included)
    assert np.isfinite(model.logger.name_to_value["train/critic_loss"])
    action, _ = model.predict(env.reset(seed=1)[0], deterministic=True)
    assert env.action_space.contains(action)
    env.close()
