"""Frame stacking in one origin (``stack_origin="newest"``, issue 45): stacked frames of a tracking camera
keep the body's motion; fixed cameras and the world frame are unchanged."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from sb3_pointcloud.common.wrappers import PointCloudFrameStack
from sb3_pointcloud.pointcloud.layout import PointCloudBox, PointCloudLayout

N, DT = 20, 0.05
LAYOUT = PointCloudLayout(("x", "y", "z", "r", "g", "b"), N)


class CameraXYCloudEnv(gym.Env):
    """Clouds in the ``camera_xy`` frame of a camera that moves by ``camera_step`` per step over world points
    that move by ``body_velocity * DT`` per step; ``info["point_cloud"]["origin"]``: camera (x, y, 0)."""

    observation_space = PointCloudBox(LAYOUT)
    action_space = spaces.Box(-1, 1, (1,), np.float32)

    def __init__(self, camera_step=(0.0, 0.0), body_velocity=(0.0, 0.0)):
        self.camera_step = np.array([*camera_step, 0.0])
        self.body_velocity = np.array([*body_velocity, 0.0])
        self.world = np.random.default_rng(0).uniform(-1, 1, (N, 3))

    def _obs(self):
        camera = self.t * self.camera_step
        body = self.world + self.t * DT * self.body_velocity
        points = np.zeros((N, 6), np.float32)
        points[:, :3] = body - camera
        points[:, 3:] = 0.5
        return points, {"point_cloud": {"origin": camera.astype(np.float32)}}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs()

    def step(self, action):
        self.t += 1
        obs, info = self._obs()
        return obs, 0.0, False, False, info


def frames(obs: np.ndarray, k: int) -> np.ndarray:
    return obs.reshape(k, N, -1)[..., :3]


def test_a_static_scene_seen_by_a_moving_camera_gives_identical_frames():
    env = PointCloudFrameStack(CameraXYCloudEnv(camera_step=(0.3, -0.2)), 3, stack_origin="newest")
    env.reset(seed=0)
    for _ in range(4):
        obs, *_ = env.step(env.action_space.sample())
    blocks = frames(obs, 3)
    for block in blocks:  # identical up to float32 rounding of the shift (well within 1 mm)
        np.testing.assert_allclose(block, blocks[0], atol=1e-6)
    each = PointCloudFrameStack(CameraXYCloudEnv(camera_step=(0.3, -0.2)), 3)  # each frame its own origin
    each.reset(seed=0)
    for _ in range(4):
        obs_each, *_ = each.step(each.action_space.sample())
    assert not np.allclose(frames(obs_each, 3)[0], frames(obs_each, 3)[2])
    np.testing.assert_array_equal(frames(obs_each, 3)[2], blocks[2])  # the newest frame is the same


@pytest.mark.parametrize("velocity", [(4.0, 0.0), (-2.5, 1.5)])
def test_a_tracked_body_moving_at_v_is_displaced_by_v_times_the_frame_interval(velocity):
    """The camera follows the body (cheetah's tracking camera): in each frame's own origin the body does not
    move between the frames; in the newest frame's, it moves by v x dt (within 1 mm)."""
    step = np.array(velocity) * DT
    for origin, expected in (("each", np.zeros(2)), ("newest", step)):
        env = PointCloudFrameStack(
            CameraXYCloudEnv(camera_step=tuple(step), body_velocity=velocity), 2, stack_origin=origin
        )
        env.reset(seed=0)
        obs, *_ = env.step(env.action_space.sample())
        old, new = frames(obs, 2)
        np.testing.assert_allclose(new[:, :2] - old[:, :2], np.broadcast_to(expected, (N, 2)), atol=1e-3)
        np.testing.assert_allclose(new[:, 2], old[:, 2], atol=1e-6)


def test_newest_origin_needs_the_origin_and_a_known_name():
    class NoOrigin(CameraXYCloudEnv):
        def _obs(self):
            return super()._obs()[0], {}

    with pytest.raises(ValueError, match="origin"):
        PointCloudFrameStack(NoOrigin(), 2, stack_origin="newest").reset(seed=0)
    with pytest.raises(ValueError, match="stack_origin"):
        PointCloudFrameStack(CameraXYCloudEnv(), 2, stack_origin="oldest")
    PointCloudFrameStack(NoOrigin(), 2).reset(seed=0)  # the default needs none


def _rollout(domain: str, task: str, stack_origin: str, steps: int = 6):
    from sb3_pointcloud.envs.dmc import make_dmc

    env = make_dmc(domain, task, frame_stack=3, stack_origin=stack_origin)
    obs, info = env.reset(seed=3)
    origins = [info["point_cloud"]["origin"]] * 3
    env.action_space.seed(3)
    for _ in range(steps):
        obs, _, _, _, info = env.step(env.action_space.sample())
        origins = [*origins[1:], info["point_cloud"]["origin"]]
    env.close()
    return obs, np.array(origins)


def test_dmc_cheetah_frames_are_moved_into_the_newest_camera_origin():
    each, origins = _rollout("cheetah", "run", "each")
    newest, _ = _rollout("cheetah", "run", "newest")
    n = each.shape[0] // 3
    a, b = each.reshape(3, n, -1), newest.reshape(3, n, -1)
    assert np.abs(origins[0] - origins[-1]).max() > 1e-3  # the tracking camera moved
    for i in range(3):
        np.testing.assert_allclose(b[i, :, :3], a[i, :, :3] + (origins[i] - origins[-1]), atol=1e-5)
        np.testing.assert_array_equal(b[i, :, 3:], a[i, :, 3:])


@pytest.mark.parametrize("domain,task", [("cartpole", "swingup"), ("ball_in_cup", "catch")])
def test_fixed_cameras_give_the_same_clouds_either_way(domain, task):
    each, origins = _rollout(domain, task, "each")
    newest, _ = _rollout(domain, task, "newest")
    assert np.ptp(origins, axis=0).max() == 0  # a fixed camera
    np.testing.assert_array_equal(each, newest)
