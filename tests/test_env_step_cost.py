"""DMC step cost: the cheap default shadow map keeps the image, the lift's index gathers keep the points,
and ``benchmarks/envs.py`` compares a point-cloud step with a state step plus the same camera's render."""

import numpy as np
import pytest
from envs import load_benchmark

from sb3_pointcloud.envs.dmc import DMCEnv, dmc_processor
from sb3_pointcloud.envs.rendering import MujocoCamera
from sb3_pointcloud.pointcloud.camera import DepthLifter, opencv_pose


@pytest.mark.parametrize("domain, task", [("cheetah", "run"), ("walker", "walk")])
def test_default_shadow_map_keeps_the_image(domain, task):
    env = DMCEnv(domain, task)
    assert env.camera.shadow_size == 256
    size = env.image_size
    reference = MujocoCamera(env.physics.model.ptr, env.camera_id, size, size, shadow_size=4096)
    env.reset(seed=0)
    differences = []
    for _ in range(4):
        for _ in range(5):
            env.step(env.action_space.sample())
        ours, full = env.render_camera_frames()[0], reference.render(env.physics.data.ptr)
        np.testing.assert_array_equal(ours.depth, full.depth)  # shadows never touch the geometry
        differences.append(np.abs(ours.rgb.astype(int) - full.rgb.astype(int)).mean())
    reference.close()
    env.close()
    assert max(differences) < 0.5  # grey levels out of 255, averaged over the image


def _masked_lift(lifter: DepthLifter, frame):
    """The lift as written before the index gathers: boolean masks."""
    depth = frame.depth.reshape(-1)
    valid = np.isfinite(depth) & (depth > 0) & (depth < lifter.far)
    rays = lifter.rays(frame.intrinsics, *frame.shape)
    valid &= depth * np.linalg.norm(rays, axis=1) <= lifter.max_distance
    pose = opencv_pose(frame.cam_to_world, frame.convention)
    xyz = (rays[valid] * depth[valid, None].astype(np.float64)) @ pose[:3, :3].T + pose[:3, 3]
    return xyz.astype(np.float32), frame.rgb.reshape(-1, 3)[valid].astype(np.float32) / 255


def test_lift_matches_masked_lift_on_dmc_frames():
    env = DMCEnv("cheetah", "run")
    env.reset(seed=1)
    lifter = DepthLifter(max_distance=10.0)
    for _ in range(3):
        env.step(env.action_space.sample())
        frame = env.render_camera_frames()[0]
        lifted = lifter(frame)
        xyz, rgb = _masked_lift(lifter, frame)
        assert len(lifted.xyz) > 500
        np.testing.assert_allclose(lifted.xyz, xyz, rtol=0, atol=1e-6)
        np.testing.assert_allclose(lifted.rgb, rgb, rtol=0, atol=1e-7)
    env.close()


def test_bare_render_draws_the_env_image():
    bench = load_benchmark("envs")
    env = DMCEnv("finger", "spin")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    frame = env.render_camera_frames()[0]
    bare = bench.BareRender(env.camera)
    assert bare(env.physics.data.ptr) > 0
    np.testing.assert_array_equal(np.flipud(bare._rgb), frame.rgb)  # GL rows start at the bottom
    np.testing.assert_array_equal(env.camera._linear_depth(np.flipud(bare._depth)), frame.depth)
    bare.close()
    env.close()


def test_step_cost_reports_the_three_times_and_their_ratio():
    bench = load_benchmark("envs")
    result = bench.step_cost("cartpole", "swingup", steps=4, frame_stack=3)
    assert set(result) == {"state", "render", "pointcloud", "ratio"}
    assert all(result[key] > 0 for key in ("state", "render", "pointcloud"))
    assert result["ratio"] == pytest.approx(result["pointcloud"] / (result["state"] + result["render"]))
    # No timing inequality here: a loaded CI machine can make a 4-step median say anything.


def test_pointcloud_step_renders_the_camera_once(monkeypatch):
    """What the benchmark's denominator assumes: a stacked point-cloud step is one render (plus physics),
    however many frames are stacked and however often the observation is read."""
    import gymnasium as gym

    from sb3_pointcloud.envs import dmc_env_id, register_envs

    register_envs()

    env = gym.make(dmc_env_id("cartpole", "swingup"), obs_mode="pointcloud", frame_stack=3)
    env.reset(seed=0)
    camera = env.unwrapped.camera
    calls = []
    original = camera.render
    monkeypatch.setattr(camera, "render", lambda data: calls.append(1) or original(data))
    for step in range(1, 4):
        env.step(env.action_space.sample())
        env.unwrapped.render_camera_frames()  # a second read of the same state must hit the cache
        assert len(calls) == step
    env.close()


def test_processor_cost_is_small_against_the_render():
    """Not a timing test of the machine: the lift and sampling of one frame must stay a small part of
    one render of it (both timed here, medians of 20)."""
    import time

    env = DMCEnv("cheetah", "run")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    processor, rng = dmc_processor("cheetah", "run"), np.random.default_rng(0)
    renders, processing = [], []
    for _ in range(20):
        start = time.perf_counter()
        frame = env.camera.render(env.physics.data.ptr)
        middle = time.perf_counter()
        processor([frame], rng)
        renders.append(middle - start)
        processing.append(time.perf_counter() - middle)
    env.close()
    assert np.median(processing) < 0.5 * np.median(renders)
