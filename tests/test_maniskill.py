"""ManiSkill3 point-cloud adapters (sb3_pointcloud.envs.maniskill).

Tests that need ManiSkill3 skip only when mani-skill is not installed or SAPIEN finds no Vulkan device
(probed once, in a subprocess). The batched torch processing is tested on CPU tensors without ManiSkill.
"""

from __future__ import annotations

import functools
import importlib.util
import os
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_pointcloud.envs.maniskill import (
    TASKS,
    UnsupportedTaskError,
    register_maniskill_envs,
)
from sb3_pointcloud.envs.maniskill.processing import (
    CHANNEL_GROUPS,
    GROUPS,
    allocate_quota_batched,
    process_batched,
    to_base_frame,
)
from sb3_pointcloud.pointcloud.processing import allocate_quota

PICK_ID = "sb3_pointcloud/ManiSkill-PickCube-pointcloud-v0"
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
# mani_skill's own np.isnan(torch tensor) in base_agent.py (NumPy 2 deprecation), not ours
pytestmark = pytest.mark.filterwarnings("ignore:__array_wrap__ must accept context:DeprecationWarning")


@functools.lru_cache(maxsize=1)
def maniskill_unavailable() -> str | None:
    """Why ManiSkill tests cannot run here (``None`` when they can). Probed once per session."""
    if importlib.util.find_spec("mani_skill") is None:
        return "mani-skill is not installed (pip install sb3_pointcloud[maniskill])"
    probe = (
        "from sb3_pointcloud.envs.maniskill.vulkan import ensure_vulkan_icd; ensure_vulkan_icd()\n"
        "import sapien; sapien.render.RenderSystem(sapien.Device('cpu'))"
    )
    result = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=180, env=ENV, check=False
    )
    if result.returncode != 0:
        return (
            f"no Vulkan device for SAPIEN (SB3PC_MANISKILL=1 bash scripts/setup.sh): {result.stderr[-300:]}"
        )
    return None


def needs_maniskill():
    reason = maniskill_unavailable()
    if reason is not None:
        pytest.skip(reason)


@pytest.fixture(scope="module")
def pick_env():
    needs_maniskill()
    register_maniskill_envs()
    env = gym.make(PICK_ID)
    yield env
    env.close()


# ---- no ManiSkill needed ----------------------------------------------------------------------------
def test_import_does_not_load_maniskill():
    code = textwrap.dedent(
        """
        import sys, gymnasium as gym
        import sb3_pointcloud
        from sb3_pointcloud.envs.maniskill import register_maniskill_envs, REGISTERED_IDS
        ids = register_maniskill_envs()
        assert all(i in gym.registry for i in ids) and len(ids) == 9, ids
        assert gym.registry[ids[0]].max_episode_steps == 50
        assert "mani_skill" not in sys.modules and "sapien" not in sys.modules
        """
    )
    subprocess.run([sys.executable, "-c", code], check=True, env=ENV, timeout=120)


@pytest.mark.parametrize("name", ["PushChair", "MoveBucket"])
def test_maniskill2_only_tasks_fail_clearly(name):
    register_maniskill_envs()
    with pytest.raises(UnsupportedTaskError, match="ManiSkill2"):
        gym.make(f"sb3_pointcloud/ManiSkill-{name}-pointcloud-v0")


def test_allocate_quota_batched_matches_numpy():
    rng = np.random.default_rng(0)
    for _ in range(50):
        g = int(rng.integers(1, 5))
        targets = rng.integers(0, 20, size=g)
        targets[0] += 1
        available = rng.integers(0, 3, size=(8, g)) * rng.integers(0, 50, size=(8, g))
        got = allocate_quota_batched(th.as_tensor(targets), th.as_tensor(available)).numpy()
        want = np.stack([allocate_quota(list(targets), list(a)) for a in available])
        np.testing.assert_array_equal(got, want)


def _synthetic_batch():
    """3 envs of 300 points; ids 1-2 robot, 3 target, 4 ground; env 1: 3 target points; env 2: none;
    env 3 (index 3): only background."""
    b, m = 4, 300
    g = th.Generator().manual_seed(0)
    xyzw = th.rand((b, m, 4), generator=g)
    xyzw[..., 3] = 1.0
    rgb = th.randint(0, 256, (b, m, 3), generator=g, dtype=th.uint8)
    seg = th.randint(1, 5, (b, m, 1), generator=g, dtype=th.int16)
    seg[1, :, 0] = th.where(seg[1, :, 0] == 3, 1, seg[1, :, 0])
    seg[1, :3, 0] = 3
    seg[2, :, 0] = th.where(seg[2, :, 0] == 3, 2, seg[2, :, 0])
    xyzw[3, :, 3] = 0.0  # all background
    xyzw[0, :10, 3] = 0.0  # some background with a robot id
    lut = th.full((b, 5), GROUPS.index("other"))
    lut[:, 0] = GROUPS.index("background")
    lut[:, 1:3] = GROUPS.index("robot")
    lut[:, 3] = GROUPS.index("target")
    lut[:, 4] = GROUPS.index("ground")
    return xyzw, rgb, seg, lut


def test_process_batched_groups_counts_padding():
    xyzw, rgb, seg, lut = _synthetic_batch()
    targets = {"target": 16, "robot": 8, "other": 0}
    out = process_batched(xyzw, rgb, seg, lut, targets, th.Generator().manual_seed(1))
    points, groups = out["points"], out["groups"]
    assert points.shape == (4, 24, 9) and points.dtype == th.float32
    assert out["empty"].tolist() == [False, False, False, True]
    t, r = GROUPS.index("target"), GROUPS.index("robot")
    # env 0: exact per-group targets, never ground / background
    assert (groups[0] == t).sum() == 16 and (groups[0] == r).sum() == 8
    # env 1: 3 target points, all present, then repeated (no dummy point)
    tgt = points[1][groups[1] == t]
    assert len(tgt) == 16
    real = xyzw[1, :3, :3]
    assert th.cdist(tgt[:, :3], real).min(dim=1).values.max() < 1e-6
    assert len(th.unique(tgt[:, :3], dim=0)) == 3
    # env 2: no target point: its quota goes to the robot
    assert (groups[2] == r).sum() == 24
    # env 3: empty cloud -> zeros, group -1
    assert th.all(points[3] == 0) and th.all(groups[3] == -1)
    # one-hot channels match groups; rgb in [0, 1]; no background point (w = 0) was sampled
    for j, name in enumerate(CHANNEL_GROUPS):
        assert th.equal(points[:3, :, 6 + j] == 1, groups[:3] == GROUPS.index(name))
    assert points[..., 3:6].min() >= 0 and points[..., 3:6].max() <= 1
    bg = xyzw[0, :10, :3]
    assert th.cdist(points[0, :, :3], bg).min() > 0
    assert out["counts"][0, GROUPS.index("ground")] > 0  # counted before dropping
    # seeded: same generator seed, same sample
    again = process_batched(xyzw, rgb, seg, lut, targets, th.Generator().manual_seed(1))
    assert th.equal(again["points"], points)


def test_to_base_frame_numpy_torch_agree():
    rng = np.random.default_rng(0)
    yaw = 0.7
    pose = np.eye(4)
    pose[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
    pose[:3, 3] = [-0.6, 0.1, 0.0]
    xyz = rng.normal(size=(5, 3)).astype(np.float32)
    local = to_base_frame(xyz, pose)
    np.testing.assert_allclose(local @ pose[:3, :3].T + pose[:3, 3], xyz, atol=1e-5)
    batched = to_base_frame(th.as_tensor(xyz)[None], th.as_tensor(pose)[None])
    np.testing.assert_allclose(batched[0].numpy(), local, atol=1e-5)


def test_vulkan_icd_set_when_unset_and_clear_error():
    code = textwrap.dedent(
        """
        import os, sys
        from sb3_pointcloud.envs.maniskill import vulkan
        icd = vulkan.ensure_vulkan_icd()
        nvidia = vulkan._find(vulkan.NVIDIA_ICD_NAMES) is not None  # then the GPU's ICD is left to the loader
        assert icd == (None if nvidia else vulkan.find_lavapipe_icd()), icd
        assert os.environ.get("VK_ICD_FILENAMES") == icd
        vulkan_error_message = vulkan.vulkan_error_message
        assert "SB3PC_MANISKILL=1 bash scripts/setup.sh" in vulkan_error_message(RuntimeError("x"))
        """
    )
    env = {k: v for k, v in ENV.items() if k not in ("VK_ICD_FILENAMES", "VK_DRIVER_FILES")}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=120)


# ---- ManiSkill3 -------------------------------------------------------------------------------------
def test_registered_ids_cover_tasks():
    ids = register_maniskill_envs()
    for name in (
        "PushCube",
        "PullCube",
        "PokeCube",
        "StackCube",
        "PlaceSphere",
        "LiftPegUpright",
        "PickCube",
    ):
        assert f"sb3_pointcloud/ManiSkill-{name}-pointcloud-v0" in ids
        assert gym.registry[TASKS[name].registered_id].max_episode_steps == 50


@pytest.mark.maniskill
def test_pickcube_spaces_shapes_dtypes(pick_env):
    obs, info = pick_env.reset(seed=0)
    assert pick_env.observation_space["points"].shape == (1200, 9)
    assert obs["points"].shape == (1200, 9) and obs["points"].dtype == np.float32
    assert obs["state"].dtype == np.float32 and obs["state"].ndim == 1
    assert pick_env.observation_space.contains(obs)
    assert pick_env.observation_space["points"].layout.channel_names[-3:] == (
        "seg_robot",
        "seg_target",
        "seg_other",
    )
    obs, reward, terminated, truncated, info = pick_env.step(pick_env.action_space.sample())
    assert isinstance(reward, float) and isinstance(terminated, bool) and isinstance(truncated, bool)
    assert pick_env.observation_space.contains(obs)
    assert isinstance(info["is_success"], bool)


@pytest.mark.maniskill
def test_pickcube_passes_sb3_env_checker(pick_env):
    from stable_baselines3.common.env_checker import check_env

    check_env(pick_env, warn=False)


@pytest.mark.maniskill
def test_pickcube_ground_removed_and_counts(pick_env):
    obs, info = pick_env.reset(seed=1)
    points = obs["points"]
    counts = info["point_cloud"]["counts"]
    assert counts["ground"] > 0 and counts["table"] > 0  # in ManiSkill's cloud ...
    assert points[:, 2].min() > -0.01  # ... but not in ours: table top is z = 0, the ground z < -0.9
    onehot = points[:, 6:9]
    np.testing.assert_array_equal(onehot.sum(1), 1)
    assert onehot[:, 0].sum() == 400 and onehot[:, 1].sum() == 800 and onehot[:, 2].sum() == 0
    assert 0 <= points[:, 3:6].min() and points[:, 3:6].max() <= 1


@pytest.mark.maniskill
def test_pickcube_segmentation_channels(pick_env):
    obs, _ = pick_env.reset(seed=2)
    base = pick_env.unwrapped
    cube = base.cube.pose.p[0].numpy()
    target = obs["points"][obs["points"][:, 7] == 1, :3]
    # every target point lies on the cube (half size 0.02 m, any yaw): within its half diagonal
    assert np.linalg.norm(target - cube, axis=1).max() < 0.02 * np.sqrt(3) + 2e-3
    robot = obs["points"][obs["points"][:, 6] == 1, :3]
    assert np.linalg.norm(robot - cube, axis=1).min() > 0.01


@pytest.mark.maniskill
def test_pickcube_seeded_determinism(pick_env):
    actions = np.random.default_rng(0).uniform(-1, 1, (3, 8)).astype(np.float32)

    def rollout():
        obs, _ = pick_env.reset(seed=7)
        out = [obs]
        for a in actions:
            out.append(pick_env.step(a)[0])
        return out

    first, second = rollout(), rollout()
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a["points"], b["points"])
        np.testing.assert_array_equal(a["state"], b["state"])


@pytest.mark.maniskill
def test_vec_env_cpu_backend_batched_path():
    """The GPU VecEnv's code on the CPU simulation (num_envs=1): batched torch processing of real clouds,
    SB3 VecEnv API, partial reset with terminal_observation."""
    needs_maniskill()
    from sb3_pointcloud.envs.maniskill.vec_env import ManiSkillPointCloudVecEnv

    venv = ManiSkillPointCloudVecEnv(
        "PickCube", num_envs=1, sim_backend="physx_cpu", max_episode_steps=3, seed=0
    )
    try:
        obs = venv.reset()
        assert obs["points"].shape == (1, 1200, 9) and obs["state"].shape == (1, 29)
        assert venv.observation_space["points"].shape == (1200, 9)
        onehot = obs["points"][0, :, 6:9]
        assert onehot[:, 0].sum() == 400 and onehot[:, 1].sum() == 800
        assert obs["points"][0, :, 2].min() > -0.01
        for _ in range(3):
            obs, rewards, dones, infos = venv.step(np.zeros((1, 8), dtype=np.float32))
            assert rewards.shape == (1,) and dones.dtype == bool
        assert dones[0] and infos[0]["TimeLimit.truncated"]
        assert infos[0]["terminal_observation"]["points"].shape == (1200, 9)
        assert venv.base.elapsed_steps[0] == 0  # reset in place
    finally:
        venv.close()


@pytest.mark.maniskill
def test_no_vulkan_device_fails_clearly():
    if importlib.util.find_spec("mani_skill") is None:
        pytest.skip("mani-skill is not installed")
    code = textwrap.dedent(
        """
        import gymnasium as gym
        from sb3_pointcloud.envs.maniskill import register_maniskill_envs, VulkanUnavailableError
        register_maniskill_envs()
        try:
            gym.make("sb3_pointcloud/ManiSkill-PickCube-pointcloud-v0")
        except VulkanUnavailableError as error:
            assert "SB3PC_MANISKILL=1 bash scripts/setup.sh" in str(error), error
            print("VULKAN-ERROR-OK")
        """
    )
    env = {**ENV, "VK_ICD_FILENAMES": "/nonexistent/icd.json"}
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120, check=False
    )
    assert result.returncode == 0 and "VULKAN-ERROR-OK" in result.stdout, result.stdout + result.stderr


@pytest.mark.maniskill
@pytest.mark.parametrize("name", ["OpenCabinetDrawer", "OpenCabinetDoor"])
def test_missing_partnet_assets_fail_without_prompt(tmp_path, name):
    if importlib.util.find_spec("mani_skill") is None:
        pytest.skip("mani-skill is not installed")
    code = textwrap.dedent(
        f"""
        import gymnasium as gym
        from sb3_pointcloud.envs.maniskill import register_maniskill_envs, ManiSkillAssetError
        register_maniskill_envs()
        try:
            gym.make("sb3_pointcloud/ManiSkill-{name}-pointcloud-v0")
        except ManiSkillAssetError as error:
            msg = str(error)
            assert "PartNet-Mobility" in msg and "mani_skill.utils.download_asset" in msg, msg
            assert "MS_ASSET_DIR" in msg and {str(tmp_path)!r} in msg, msg
            print("ASSET-ERROR-OK")
        """
    )
    env = {**ENV, "MS_ASSET_DIR": str(tmp_path)}
    result = subprocess.run(
        [sys.executable, "-c", code],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0 and "ASSET-ERROR-OK" in result.stdout, result.stdout + result.stderr


@pytest.mark.slow
@pytest.mark.maniskill
def test_drq_pointnet_smoke_run_200_steps_on_pickcube(pick_env):
    from sb3_pointcloud.drq import DrQ

    model = DrQ(
        "PointCloudPolicy",
        pick_env,
        buffer_size=300,
        learning_starts=100,
        batch_size=16,
        gamma=0.95,
        actor_update_interval=8,
        target_update_interval=8,
        policy_kwargs=dict(
            net_arch=[32, 32],
            features_extractor_kwargs=dict(
                features_dim=32, visual_extractor_kwargs=dict(mlp_dims=[16, 16, 32])
            ),
        ),
        seed=0,
        device="cpu",
    )
    before = {k: v.clone() for k, v in model.policy.encoder.named_parameters()}
    model.learn(200)
    assert model.num_timesteps == 200
    assert model.logger.name_to_value["train/n_updates"] == 100  # a smoke run: learning is not measured
    assert any(not th.equal(v, before[k]) for k, v in model.policy.encoder.named_parameters())
    obs, _ = pick_env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (8,) and np.all(np.abs(action) <= 1)


def test_batched_vec_env_kwargs_only_for_our_maniskill_ids_with_a_backend():
    from sb3_pointcloud.envs.maniskill import batched_vec_env_kwargs

    assert batched_vec_env_kwargs(PICK_ID, {"sim_backend": "physx_cuda", "frame": "base"}) == {
        "task": "PickCube",
        "sim_backend": "physx_cuda",
        "frame": "base",
    }
    assert batched_vec_env_kwargs(PICK_ID, {"frame": "base"}) is None  # one env per process, as RL Zoo does
    assert batched_vec_env_kwargs("Pendulum-v1", {"sim_backend": "physx_cuda"}) is None


@pytest.mark.maniskill
def test_rl_zoo_ppo_on_the_batched_vec_env(tmp_path):
    """The literal RL Zoo command of zoo_hyperparams/maniskill_ppo.yml (GPU settings: 512 scenes in one
    ManiSkillPointCloudVecEnv), with the CPU simulation's one scene: the batched code path, end to end."""
    needs_maniskill()
    conf = os.path.join(os.path.dirname(os.path.dirname(__file__)), "zoo_hyperparams", "maniskill_ppo.yml")
    args = ["-m", "rl_zoo3.train", "--algo", "ppo", "--env", PICK_ID, "--conf-file", conf, "-f", "logs"]
    args += ["--env-kwargs", "sim_backend:'physx_cpu'", "-n", "64", "--eval-freq", "-1"]
    args += ["-params", "n_envs:1", "n_steps:32", "batch_size:32", "n_epochs:1"]
    result = subprocess.run(
        [sys.executable, *args], cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=600
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    run = tmp_path / "logs" / "ppo" / "sb3_pointcloud-ManiSkill-PickCube-pointcloud-v0_1"
    assert (run / "batched.monitor.csv").is_file()  # the batched VecEnv, not n_envs separate envs
    assert (run / "sb3_pointcloud-ManiSkill-PickCube-pointcloud-v0.zip").is_file()


def test_raw_point_cloud_sees_the_adapter_s_points_of_maniskill_s_native_cloud():
    """ManiSkill3's own obs_mode="pointcloud" dict through RawPointCloud and the package's adapter, same task
    and seed: the same points up to sampling (every valid point, once the targets exceed the cloud)."""
    needs_maniskill()
    from sb3_pointcloud.common.wrappers import RawPointCloud
    from sb3_pointcloud.envs.maniskill.adapter import ManiSkillPointCloudEnv, make_maniskill_env
    from sb3_pointcloud.envs.maniskill.tasks import get_task

    task = get_task("PickCube")
    raw = RawPointCloud(make_maniskill_env(task), num_points=512)
    obs, _ = raw.reset(seed=0)
    xyz, rgb, label = raw.read_points()
    assert obs["points"].shape == (512, 6) and label is not None and rgb is not None
    assert obs["state"].ndim == 1 and obs["state"].size > 0  # agent + extra, flattened
    big = {"robot": 20_000, "target": 20_000, "other": 20_000}
    adapter = ManiSkillPointCloudEnv(make_maniskill_env(task), task, big, drop_ground=False, drop_table=False)
    points = adapter.reset(seed=0)[0]["points"][:, :3]

    def rows(a):
        return {tuple(r) for r in np.round(np.asarray(a, np.float64), 5)}

    assert rows(points) == rows(xyz)  # the adapter drops only the w = 0 points, as RawPointCloud
    assert rows(obs["points"][:, :3]) <= rows(xyz)
    raw.close()
    adapter.close()
