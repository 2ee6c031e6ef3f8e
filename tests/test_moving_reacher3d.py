"""Moving-target 3D Reacher: spaces per mode and frame count, what the frames show, references, errors."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_pointcloud  # noqa: F401  (registers the ids)
from sb3_pointcloud.envs import CHASE_KWARGS, MOVING_REACHER3D_ID, env_ids
from sb3_pointcloud.envs.moving_reacher3d import (
    MAX_FRAMES,
    MovingReacher3DEnv,
    bounce,
    chase_reference_returns,
    main,
    reference_distances,
)
from sb3_pointcloud.pointcloud.layout import PointCloudBox

CHANNELS = {"rgb": 3, "rgbd": 4}


def make(obs_mode: str, frame_stack: int, **kwargs) -> gym.Env:
    if obs_mode in CHANNELS:
        kwargs.setdefault("image_size", 24)
    return gym.make(MOVING_REACHER3D_ID, obs_mode=obs_mode, frame_stack=frame_stack, **kwargs)


@pytest.mark.parametrize("frame_stack", [1, 2, 3])
@pytest.mark.parametrize("obs_mode", ["state", "rgb", "rgbd", "pointcloud"])
def test_spaces_per_mode_and_frame_count(obs_mode, frame_stack):
    env = make(obs_mode, frame_stack)
    space = env.observation_space
    obs, info = env.reset(seed=0)
    assert space.contains(obs) and 3.0 <= info["speed"] <= 6.0
    if obs_mode == "state":
        assert space.shape == (8 * frame_stack,)
    elif obs_mode == "pointcloud":
        assert isinstance(space, PointCloudBox) and space.layout.frame_stack == frame_stack
        assert space.shape == (128 * frame_stack, 6 + (frame_stack if frame_stack > 1 else 0))
    else:
        assert space.shape == (24, 24, CHANNELS[obs_mode] * frame_stack) and space.dtype == np.uint8
    obs, reward, terminated, _, info = env.step(env.action_space.sample())
    assert space.contains(obs) and terminated and reward == -info["distance"]
    env.close()


def test_checkers_and_registration():
    assert MOVING_REACHER3D_ID in env_ids()
    for obs_mode in ("state", "rgbd", "pointcloud"):
        env = make(obs_mode, 2)
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*(infinity|unconventional shape|unwrapped).*")
            gym_check_env(env.unwrapped if obs_mode != "pointcloud" else env, skip_render_check=True)
            sb3_check_env(env)
        env.close()


def test_frames_show_the_trajectory_before_the_goal():
    env = MovingReacher3DEnv(obs_mode="state", frame_stack=3)
    obs, _ = env.reset(seed=3)
    frames = obs.reshape(3, 8)
    np.testing.assert_allclose(frames[:, :3], np.tile(env.agent_pos, (3, 1)), atol=1e-5)  # the agent waits
    seen = frames[:, 4:7]
    np.testing.assert_allclose(np.diff(seen, axis=0), np.tile(env.velocity, (2, 1)), atol=1e-4)
    np.testing.assert_allclose(seen[-1] + env.velocity, env.goal, atol=1e-4)  # the goal is one step ahead
    assert np.all(np.abs(env.goal - np.arange(MAX_FRAMES + 1)[:, None] * env.velocity) <= 10.0)
    # moving onto the goal solves it
    _, reward, *_ = env.step((env.goal - env.agent_pos) / env.action_scale)
    assert reward == pytest.approx(0.0, abs=1e-6)


def test_the_task_is_the_same_whatever_the_frame_count():
    """(goal, velocity, agent) do not depend on frame_stack, so 1-, 2- and 3-frame scores compare."""
    draws = []
    for k in (1, 2, 3):
        env = MovingReacher3DEnv(obs_mode="state", frame_stack=k)
        env.reset(seed=11)
        draws.append(np.concatenate([env.agent_pos, env.goal, env.velocity, env.radii]))
    np.testing.assert_array_equal(draws[0], draws[1])
    np.testing.assert_array_equal(draws[0], draws[2])


def test_point_cloud_frames_move_with_the_target_and_never_show_the_goal():
    env = make("pointcloud", 2)
    obs, _ = env.reset(seed=5)
    inner = env.unwrapped
    assert isinstance(inner, MovingReacher3DEnv)
    green = obs[:, 4] > 0.5  # the target sphere is green
    old, new = obs[:, 6] == 1, obs[:, 7] == 1
    assert (green & old).sum() > 5 and (green & new).sum() > 5
    shift = obs[green & new, :3].mean(0) - obs[green & old, :3].mean(0)
    # centroids of the visible caps: close to the velocity (the visible side changes a little)
    assert np.linalg.norm(shift - inner.velocity) < 0.3 * np.linalg.norm(inner.velocity) + 0.5
    # the camera frame the viewer gets is the last observed one, not the goal
    last = inner.render_camera_frames()[0]
    np.testing.assert_array_equal(last.depth, inner.render_sequence()[-1][0].depth)
    before_goal = inner.seen_target_positions()[-1]
    assert not np.allclose(before_goal, inner.goal)
    env.close()


def test_reference_distances_bracket_the_task(capsys):
    refs = reference_distances(episodes=300, seed=0)
    assert refs["oracle"] == pytest.approx(0.0, abs=1e-9)
    assert 3.0 < refs["single_frame"] < 6.0  # the mean speed
    assert refs["random"] > 3 * refs["single_frame"]
    main(["--episodes", "50"])
    out = capsys.readouterr().out
    assert "single_frame" in out and "oracle" in out


@pytest.mark.parametrize("frame_stack", [0, MAX_FRAMES + 1, 1.5])
def test_bad_frame_counts_are_refused(frame_stack):
    with pytest.raises(ValueError, match="frame_stack"):
        make("state", frame_stack)


def test_bad_speed_and_num_points_are_refused():
    with pytest.raises(ValueError, match="speed_range"):
        make("state", 2, speed_range=(5.0, 8.0))
    with pytest.raises(ValueError, match="num_points"):
        make("rgb", 2, num_points=64)


def test_chase_moves_the_target_on_and_ends_by_time_limit():
    """The multi-step chase: after each step the newest frame is where the goal was, the target moves on at
    its velocity (bouncing off the walls), the frames show both spheres' past positions; 10 steps, then a
    truncation (a time limit), never a termination."""
    env = MovingReacher3DEnv(obs_mode="state", frame_stack=2, **CHASE_KWARGS)
    env.reset(seed=5)
    assert env.episode_steps == 10 and env.action_scale == 8.0
    for t in range(10):
        goal, velocity, agent = env.goal.copy(), env.velocity.copy(), env.agent_pos.copy()
        obs, reward, terminated, truncated, _ = env.step(np.ones(3))
        assert reward == pytest.approx(-np.linalg.norm(goal - env.agent_pos))
        assert np.all(np.abs(env.agent_pos) <= 10.0 + 1e-9)  # the agent stays in view
        frames = obs.reshape(2, 8)
        np.testing.assert_allclose(frames[1, 4:7], goal, atol=1e-5)  # the newest frame: the old goal
        np.testing.assert_allclose(frames[0, :3], agent, atol=1e-5)  # the agent one frame earlier
        np.testing.assert_allclose(frames[1, :3], env.agent_pos, atol=1e-5)
        expected, _ = bounce(goal + velocity, velocity)
        np.testing.assert_allclose(env.goal, expected)
        assert np.all(np.abs(env.goal) <= 10.0) and not terminated and truncated == (t == 9)
    # a bounce reflects the position into the workspace and flips that axis of the velocity
    position, velocity = bounce(np.array([11.0, -12.5, 3.0]), np.array([4.0, -5.0, 1.0]))
    np.testing.assert_allclose(position, [9.0, -7.5, 3.0])
    np.testing.assert_allclose(velocity, [-4.0, 5.0, 1.0])


def test_chase_references_and_point_clouds():
    refs = reference_distances(episodes=100, seed=0, **CHASE_KWARGS)
    # the oracle intercepts the target within a step or two, a single frame trails it by about its speed
    assert refs["oracle"] < 0.5 < 2.5 < refs["single_frame"] < 5.0 < 2 * refs["single_frame"] < refs["random"]
    returns = chase_reference_returns(episodes=100)
    assert returns["oracle"] == pytest.approx(-10 * refs["oracle"])
    env = make("pointcloud", 2, num_points=32, **CHASE_KWARGS)
    obs, _ = env.reset(seed=0)
    for _ in range(10):
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs) and not terminated
    assert truncated
    env.close()
