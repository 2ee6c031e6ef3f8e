"""Reacher3D and the PlaNet DMC tasks in every observation mode, registration, seeding, vec envs, stats."""

import multiprocessing as mp
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from envs import quiet_env_checks
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from sb3_pointcloud.envs import (
    DMC_FRAME_STACK,
    DMC_TASKS,
    MOVING_REACHER3D_ID,
    dmc_env_id,
    env_ids,
    register_envs,
)
from sb3_pointcloud.envs.obs_modes import OBS_MODES, ChannelFrameStack, depth_to_uint8
from sb3_pointcloud.pointcloud import PointCloudBox

pytest.importorskip("dm_control")
from sb3_pointcloud.envs.dmc import PLANET_TASKS, DMCEnv, dmc_processor, make_dmc
from sb3_pointcloud.envs.ids import ARENA_CROPS
from sb3_pointcloud.envs.reacher3d import REACHER3D_ID as REACHER_ID
from sb3_pointcloud.envs.reacher3d import Reacher3DEnv, make_reacher3d
from sb3_pointcloud.envs.stats import agent_geom_shares
from sb3_pointcloud.envs.stats import main as stats_main

register_envs()
ENV_IDS = env_ids()
CHEETAH = "sb3_pointcloud/dmc-cheetah-run-v0"
FLOOR_HEIGHT = {"cartpole": -0.05}  # the other PlaNet floors are at z = 0


_ENVS: dict[tuple[str, str], gym.Env] = {}


def cached_env(env_id: str, obs_mode: str) -> gym.Env:
    """One env per (id, mode) for the whole module: building a DMC env's render context takes ~0.5 s."""
    if (env_id, obs_mode) not in _ENVS:
        _ENVS[env_id, obs_mode] = gym.make(env_id, obs_mode=obs_mode)
    return _ENVS[env_id, obs_mode]


@pytest.fixture(scope="module", autouse=True)
def _close_cached_envs():
    yield
    for env in _ENVS.values():
        env.close()
    _ENVS.clear()


@pytest.mark.parametrize("obs_mode", OBS_MODES)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_every_env_and_mode(env_id, obs_mode):
    env = cached_env(env_id, obs_mode)
    space = env.observation_space
    obs, _ = env.reset(seed=0)
    for _ in range(2):
        assert space.contains(obs), (env_id, obs_mode)
        obs, reward, _terminated, truncated, info = env.step(env.action_space.sample())
        assert np.isfinite(reward) and not truncated
    # default frames: Reacher3D 1, MovingReacher3D 2 (the fewest that solve it), DMC the paper's 3
    k = {REACHER_ID: 1, MOVING_REACHER3D_ID: 2}.get(env_id, DMC_FRAME_STACK)
    if obs_mode in ("rgb", "rgbd"):
        assert space.shape == (84, 84, k * (3 if obs_mode == "rgb" else 4)) and space.dtype == np.uint8
        assert is_image_space(space)
    elif obs_mode == "pointcloud":
        assert isinstance(space, PointCloudBox) and space.dtype == np.float32
        assert space.layout.frame_stack == k
        frame_ids = tuple(f"frame{i}" for i in range(k)) if k > 1 else ()
        assert space.layout.channel_names == ("x", "y", "z", "r", "g", "b", *frame_ids)
        assert not info["point_cloud"]["empty"]
    else:
        assert len(space.shape) == 1 and space.dtype == np.float32


# Both checkers on every env and mode take ~30 s: a fast subset, the rest marked slow.
CHECKED = [(env_id, mode) for env_id in (ENV_IDS[0], CHEETAH) for mode in OBS_MODES]
CHECKED += [(env_id, "pointcloud") for env_id in ENV_IDS if env_id not in (ENV_IDS[0], CHEETAH)]


@pytest.mark.parametrize(
    ("env_id", "obs_mode"),
    [
        (e, m) if (e, m) in CHECKED else pytest.param(e, m, marks=pytest.mark.slow)
        for e in ENV_IDS
        for m in OBS_MODES
    ],
)
def test_env_checkers(env_id, obs_mode):
    quiet_env_checks(cached_env(env_id, obs_mode))


def test_registration_is_idempotent_and_complete():
    register_envs()
    for env_id in env_ids(with_modes=True):
        assert env_id in gym.registry
    assert len(ENV_IDS) == 2 + len(DMC_TASKS) and set(DMC_TASKS) == set(PLANET_TASKS)
    env = gym.make("sb3_pointcloud/dmc-walker-walk-rgb-v0")
    assert env.observation_space.shape == (84, 84, 3 * DMC_FRAME_STACK)
    env.close()


@pytest.mark.parametrize(("obs_mode", "single_frame_shape"), [("state", (5,)), ("rgb", (84, 84, 3))])
def test_dmc_stacks_three_frames_by_default_and_one_on_request(obs_mode, single_frame_shape):
    """The paper's code and DrQ stack 3 frames in every DMC experiment; frame_stack=1 still gives one."""
    assert DMC_FRAME_STACK == 3
    stacked = gym.make("sb3_pointcloud/dmc-cartpole-swingup-v0", obs_mode=obs_mode)
    single = gym.make("sb3_pointcloud/dmc-cartpole-swingup-v0", obs_mode=obs_mode, frame_stack=1)
    *rest, last = single_frame_shape
    assert single.observation_space.shape == single_frame_shape
    assert stacked.observation_space.shape == (*rest, 3 * last)
    stacked.close()
    single.close()


def test_frame_stack_and_render():
    env = gym.make(CHEETAH, frame_stack=3, render_mode="rgb_array")
    assert env.observation_space.shape == (3 * (256 + 85), 6 + 3)
    env.reset(seed=0)
    assert env.render().shape == (84, 84, 3)
    env.close()
    env = gym.make("sb3_pointcloud/Reacher3D-v0", obs_mode="rgbd", frame_stack=2)
    assert env.observation_space.shape == (84, 84, 8) and is_image_space(env.observation_space)
    env.close()


def test_channel_frame_stack_keeps_order():
    env = ChannelFrameStack(make_reacher3d("state"), 2)
    first, _ = env.reset(seed=0)
    np.testing.assert_array_equal(first[:8], first[8:])
    second, *_ = env.step(np.zeros(3, dtype=np.float32))
    np.testing.assert_array_equal(second[:8], first[8:])


def test_depth_to_uint8():
    depth = np.array([0.0, 5.0, 10.0, 20.0, np.inf, np.nan])
    np.testing.assert_array_equal(depth_to_uint8(depth, 0.0, 10.0), [0, 128, 255, 255, 255, 255])


def test_reacher3d_dynamics():
    env = Reacher3DEnv("state")
    for seed in range(20):
        obs, info = env.reset(seed=seed)
        x0, r0, x1, r1 = obs[:3], obs[3], obs[4:7], obs[7]
        assert (
            np.all(np.abs(x0) <= 10) and np.all(np.abs(x1) <= 10) and 1.0 <= min(r0, r1) <= max(r0, r1) <= 2.5
        )
        assert 5.0 <= info["initial_distance"] <= 15.0
        action = ((x1 - x0) / env.action_scale).astype(np.float32)  # the perfect move
        _, reward, terminated, truncated, info = env.step(action)
        assert terminated and not truncated and info["is_success"]
        assert reward == pytest.approx(0.0, abs=1e-4) and info["distance"] == pytest.approx(0.0, abs=1e-4)
    _, info = env.reset(seed=0)
    _, reward, *_ = env.step(np.zeros(3, dtype=np.float32))
    assert reward == pytest.approx(-info["initial_distance"])


def test_reacher3d_cloud_drops_the_background():
    env = make_reacher3d("pointcloud")
    obs, _info = env.reset(seed=3)
    assert np.all(np.abs(obs[:, :3]) <= 12.5)
    # Only the two spheres remain: red or green points.
    red, green = obs[:, 3] > 2 * obs[:, 4], obs[:, 4] > 2 * obs[:, 3]
    assert np.all(red | green) and red.any() and green.any()


def test_action_repeat_sums_rewards():
    repeated, single = (
        DMCEnv("cartpole", "swingup", action_repeat=4),
        DMCEnv("cartpole", "swingup", action_repeat=1),
    )
    obs_r, _ = repeated.reset(seed=5)
    obs_s, _ = single.reset(seed=5)
    np.testing.assert_array_equal(obs_r, obs_s)
    rng = np.random.default_rng(0)
    for _ in range(3):
        action = rng.uniform(-1, 1, size=1).astype(np.float32)
        obs_r, reward_r, *_ = repeated.step(action)
        steps = [single.step(action) for _ in range(4)]
        obs_s, rewards = steps[-1][0], [step[1] for step in steps]
        assert reward_r == pytest.approx(sum(rewards), rel=1e-12)
        np.testing.assert_array_equal(obs_r, obs_s)


def test_dmc_episode_is_truncated_after_1000_sim_steps():
    env = DMCEnv("cartpole", "swingup")  # action repeat 8: 125 agent steps
    env.reset(seed=0)
    for step in range(125):
        _, _, terminated, truncated, _ = env.step(np.zeros(1, dtype=np.float32))
        assert not terminated and truncated == (step == 124)


@pytest.mark.parametrize("env_id", ["sb3_pointcloud/Reacher3D-v0", CHEETAH])
def test_seeded_episodes_reproduce(env_id):
    def rollout(seed):
        env = gym.make(env_id)
        env.action_space.seed(seed)
        obs, _ = env.reset(seed=seed)
        trace = [obs]
        for _ in range(2):
            obs, reward, terminated, *_ = env.step(env.action_space.sample())
            trace += [obs, np.array(reward)]
            if terminated:
                obs, _ = env.reset()
                trace.append(obs)
        env.close()
        return trace

    first, again, other = rollout(1), rollout(1), rollout(2)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(first[0], other[0])


@pytest.mark.parametrize(("domain", "task"), list(PLANET_TASKS))
def test_dmc_ground_points_lie_on_the_floor(domain, task):
    floor = FLOOR_HEIGHT.get(domain, 0.0)
    agent = PLANET_TASKS[(domain, task)][1]
    env = cached_env(dmc_env_id(domain, task), "pointcloud")  # default frame: camera_xy
    env.reset(seed=0)
    frames = env.unwrapped.render_camera_frames()
    clouds = {
        frame: dmc_processor(domain, task, frame)(frames, np.random.default_rng(0))
        for frame in ("world", "camera_xy")
    }
    for cloud in clouds.values():
        ground = cloud.points[cloud.groups == cloud.group_names.index("ground")]
        assert cloud.counts["ground"] > agent // 3 and len(ground) == agent // 3
        assert np.abs(ground[:, 2] - floor).max() < 1e-2
        assert cloud.points[cloud.groups == 0, 2].min() > floor + 0.007
    world, local = clouds["world"].points, clouds["camera_xy"].points
    np.testing.assert_allclose(local[:, :2], world[:, :2] - frames[0].position[:2], atol=1e-5)
    np.testing.assert_array_equal(local[:, 2:], world[:, 2:])


def test_dmc_crop_drops_reacher_walls_and_keeps_the_arm_and_target():
    """The paper's ground split counts reacher's arena walls as agent points (they fill the image border);
    ``crop=ARENA_CROPS["reacher"]`` drops them before the split: every agent point inside the arena (the arm
    and target) is kept, and the floor still gives the ground."""
    env = cached_env(dmc_env_id("reacher", "easy"), "pointcloud")
    env.reset(seed=0)
    frames = env.unwrapped.render_camera_frames()
    lifted = {
        crop: dmc_processor("reacher", "easy", "world", crop=crop).filter(frames)
        for crop in (None, ARENA_CROPS["reacher"])
    }
    paper, cropped = lifted[None], lifted[ARENA_CROPS["reacher"]]
    outside = np.abs(paper.xyz[:, :2]).max(axis=1) > 0.29
    assert len(cropped) == len(paper) - outside.sum() and np.abs(cropped.xyz[:, :2]).max() <= 0.29
    paper_agent = paper.groups == paper.group_id("agent")
    cropped_agent = cropped.groups == cropped.group_id("agent")
    # most of the paper's agent points are the walls; the crop keeps every agent point inside the arena
    assert (paper_agent & outside).sum() > 0.5 * paper_agent.sum()
    assert cropped_agent.sum() == (paper_agent & ~outside).sum() > 150
    # the floor is still in view, so the ground split is unchanged: ground points at the floor's height
    assert np.abs(cropped.xyz[~cropped_agent, 2]).max() < 1e-2 and (~cropped_agent).sum() > 1000
    with pytest.raises(ValueError, match="crop only applies"):
        make_dmc("reacher", "easy", obs_mode="rgb", crop=ARENA_CROPS["reacher"])
    with pytest.raises(ValueError, match="low <= high"):
        dmc_processor("reacher", "easy", crop=((1, 1, 1), (0, 0, 0)))


def test_dmc_ground_points_sets_or_removes_the_ground_sample():
    """``ground_points`` replaces the paper's third: 0 keeps only agent points (the observation shrinks by
    the ground's share), a number gives exactly that many floor points; the agent sample is unchanged."""
    agent = PLANET_TASKS[("ball_in_cup", "catch")][1]
    env = cached_env(dmc_env_id("ball_in_cup", "catch"), "pointcloud")
    env.reset(seed=0)
    frames = env.unwrapped.render_camera_frames()
    for ground_points in (0, 10, None):
        cloud = dmc_processor("ball_in_cup", "catch", "world", ground_points=ground_points)(
            frames, np.random.default_rng(0)
        )
        expected = agent // 3 if ground_points is None else ground_points
        is_ground = cloud.groups == cloud.group_names.index("ground")
        assert is_ground.sum() == expected and (~is_ground).sum() == agent
        assert cloud.points.shape[0] == agent + expected
    no_ground = make_dmc("ball_in_cup", "catch", frame_stack=2, ground_points=0)
    assert no_ground.observation_space.shape == (2 * agent, 8)
    no_ground.close()
    with pytest.raises(ValueError, match="ground_points must be"):
        dmc_processor("ball_in_cup", "catch", ground_points=-1)
    with pytest.raises(ValueError, match="ground_points only applies"):
        make_dmc("ball_in_cup", "catch", obs_mode="state", ground_points=0)


def test_agent_geom_shares_find_reacher_walls_and_the_crop_removes_them(capsys):
    env_id = dmc_env_id("reacher", "easy")
    paper = agent_geom_shares(env_id, frames=3)
    walls = sum(share for name, share in paper.items() if name.startswith("wall"))
    assert walls > 0.4 and {"target", "arm", "hand"} <= set(paper) and abs(sum(paper.values()) - 1) < 1e-9
    cropped = agent_geom_shares(env_id, frames=3, env_kwargs={"crop": ARENA_CROPS["reacher"]})
    assert not any(name.startswith("wall") for name in cropped) and cropped["arm"] > 2 * paper["arm"]
    with pytest.raises(ValueError, match="needs a DMC env"):
        agent_geom_shares(REACHER_ID, frames=1)
    stats_main(["--env", env_id, "--by-geom"])
    assert "wall_x" in capsys.readouterr().out
    stats_main(["--env", env_id, "--by-geom", "--crop", "reacher"])  # by name, or as six numbers
    assert "wall_x" not in capsys.readouterr().out
    stats_main(["--env", env_id, "--episodes", "1", "--steps", "1", "--crop=-0.29,-0.29,-1,0.29,0.29,1"])
    assert "agent" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        stats_main(["--env", env_id, "--crop", "0,1"])


def test_vec_envs():
    def make():
        from sb3_pointcloud.envs import register_envs

        register_envs()
        return gym.make(CHEETAH)

    # Workers fork from a forkserver that has imported SB3 and dm_control but holds no GL context
    # (EGL contexts do not survive a fork); this saves each worker importing torch again.
    mp.set_forkserver_preload(["stable_baselines3.common.vec_env.subproc_vec_env", "sb3_pointcloud.envs.dmc"])
    for vec_cls, kwargs in ((DummyVecEnv, {}), (SubprocVecEnv, {"start_method": "forkserver"})):
        venv = vec_cls([make, make], **kwargs)
        venv.seed(0)
        obs = venv.reset()
        stacked = (2, DMC_FRAME_STACK * (256 + 85), 6 + DMC_FRAME_STACK)  # 3 frames by default
        assert obs.shape == stacked and not np.array_equal(obs[0], obs[1])
        obs, rewards, _dones, _ = venv.step(np.zeros((2, 6), dtype=np.float32))
        assert obs.shape == stacked and rewards.shape == (2,)
        venv.close()


def test_point_statistics():
    from sb3_pointcloud.envs.stats import format_table, point_statistics

    stats = point_statistics(CHEETAH, episodes=1, steps=2)
    assert set(stats) == {"agent", "ground"}
    assert stats["agent"].target == 256 and stats["ground"].target == 85
    for group in stats.values():
        assert 50 < group.mean < 84 * 84 and group.std >= 0 and group.min <= group.mean <= group.max
    assert "agent" in format_table(stats)


def test_include_state_gives_dict():
    env = make_reacher3d("pointcloud", include_state=True)
    assert isinstance(env.observation_space, spaces.Dict)
    obs, _ = env.reset(seed=0)
    assert obs["points"].shape == (128, 6) and obs["state"].shape == (8,)


def test_pointcloud_mode_is_refused_by_base_classes():
    with pytest.raises(ValueError, match="factory"):
        DMCEnv("cheetah", "run", obs_mode="pointcloud")


@pytest.mark.parametrize("env_id", [REACHER_ID, "sb3_pointcloud/dmc-cartpole-swingup-v0"])
@pytest.mark.parametrize("obs_mode", ["pointcloud", "rgb"])
@pytest.mark.parametrize("frame_stack", [0, -1, 2.5, True])
def test_bad_frame_stack_is_refused(env_id, obs_mode, frame_stack):
    with pytest.raises(ValueError, match="frame_stack"):
        gym.make(env_id, obs_mode=obs_mode, frame_stack=frame_stack)


def test_whole_float_frame_stack_is_accepted():
    env = gym.make(REACHER_ID, obs_mode="rgb", frame_stack=2.0, image_size=16)
    assert env.observation_space.shape == (16, 16, 6)


@pytest.mark.parametrize("env_id", [REACHER_ID, "sb3_pointcloud/dmc-cartpole-swingup-v0"])
@pytest.mark.parametrize("obs_mode", ["rgb", "rgbd", "state"])
def test_num_points_outside_pointcloud_mode_is_refused(env_id, obs_mode):
    with pytest.raises(ValueError, match="num_points=64 only applies to obs_mode='pointcloud'"):
        gym.make(env_id, obs_mode=obs_mode, num_points=64)
    assert gym.make(env_id, obs_mode="pointcloud", num_points=64).observation_space.shape[0] >= 64


EXIT_SCRIPT = """
import gymnasium as gym
import sb3_pointcloud
reacher = gym.make("sb3_pointcloud/Reacher3D-v0")
reacher.reset(seed=0)
{second}
print("done")
"""


@pytest.mark.parametrize(
    "second",
    [
        # dm_control registers its EGL termination on import, after the first camera's exit hook
        'dmc = gym.make("sb3_pointcloud/dmc-cartpole-swingup-v0"); dmc.reset(seed=0)',
        # ... and here after the last camera was created
        "import sb3_pointcloud.envs.dmc",
    ],
)
def test_interpreter_exit_is_silent_with_envs_left_open(second):
    result = subprocess.run(
        [sys.executable, "-c", EXIT_SCRIPT.format(second=second)], capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0 and result.stdout.strip() == "done", result.stderr
    assert "Exception ignored" not in result.stderr and "EGL" not in result.stderr, result.stderr
