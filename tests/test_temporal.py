"""Temporal encoders (late fusion, motion, keypoints): spaces, invariances, DrQ, buffer, save/load."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from envs import RandomCloudEnv, projection_loss
from gymnasium import spaces

import sb3_pointcloud  # noqa: F401  (registers the ids)
from sb3_pointcloud import DrQ
from sb3_pointcloud.common.buffers import PointCloudReplayBuffer
from sb3_pointcloud.common.extractors import PointCloudDictExtractor, get_extractor_class
from sb3_pointcloud.common.temporal import (
    KeypointPointNetExtractor,
    LateFusionPointNetExtractor,
    MotionPointNetExtractor,
    latent_differences,
    nearest_displacements,
    soft_keypoints,
    split_frames,
)
from sb3_pointcloud.envs.moving_reacher3d import reference_distances
from sb3_pointcloud.pointcloud.layout import PointCloudBox, PointCloudLayout
from sb3_pointcloud.pointcloud.stacking import stack_frames

ENCODERS = {
    "pointnet_late": LateFusionPointNetExtractor,
    "pointnet_motion": MotionPointNetExtractor,
    "pointnet_keypoints": KeypointPointNetExtractor,
}
SMALL = dict(features_dim=12, mlp_dims=(8, 16))
N = 16


def stacked_space(k: int, n: int = N) -> PointCloudBox:
    single = PointCloudLayout(("x", "y", "z", "r", "g", "b"), n, 1)
    return PointCloudBox(single.stacked(k) if k > 1 else single)


def stacked_batch(k: int, b: int = 4, seed: int = 0) -> th.Tensor:
    rng = np.random.default_rng(seed)
    return th.as_tensor(
        np.stack(
            [
                stack_frames([rng.uniform(-1, 1, (N, 6)).astype(np.float32) for _ in range(k)])
                for _ in range(b)
            ]
        )
    )


@pytest.mark.parametrize("k", [1, 2, 3])
@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_shapes_for_every_encoder_and_frame_count(name, k):
    th.manual_seed(0)
    cls = get_extractor_class(name)
    assert cls is ENCODERS[name]
    space = stacked_space(k)
    extractor = cls(space, **SMALL)
    out = extractor(stacked_batch(k))
    assert out.shape == (4, 12) and out.dtype == th.float32 and th.isfinite(out).all()
    projection_loss(out).backward()
    assert all(p.grad is not None for p in extractor.parameters() if p.requires_grad)
    # the same encoder as the visual part of the Dict extractor (ManiSkill-style observations)
    dict_space = spaces.Dict({"points": space, "state": spaces.Box(-1, 1, (3,), np.float32)})
    dict_extractor = PointCloudDictExtractor(
        dict_space, name, features_dim=12, visual_extractor_kwargs={"mlp_dims": (8,)}
    )
    assert dict_extractor({"points": stacked_batch(k), "state": th.zeros(4, 3)}).shape == (4, 15)


def test_late_fusion_ignores_point_order_within_a_frame_but_not_frame_order():
    th.manual_seed(0)
    extractor = LateFusionPointNetExtractor(stacked_space(3), **SMALL).eval()
    x = stacked_batch(3)
    out = extractor(x)
    permuted = x.clone().reshape(4, 3, N, -1)
    permuted = permuted[:, :, th.randperm(N)].reshape(4, 3 * N, -1)  # shuffle points inside every frame
    th.testing.assert_close(extractor(permuted), out)
    swapped = x.clone().reshape(4, 3, N, -1)
    swapped[:, [0, 1]] = swapped[:, [1, 0]]  # swap the contents of frames 0 and 1 (ids stay in place)
    assert not th.allclose(extractor(swapped.reshape(4, 3 * N, -1)), out, atol=1e-4)


def test_keypoints_ignore_point_order_and_padding_within_frames_but_not_frame_order():
    th.manual_seed(0)
    n, pad = N, 7
    extractor = KeypointPointNetExtractor(stacked_space(3), **SMALL, num_keypoints=4).double().eval()
    padded_extractor = KeypointPointNetExtractor(stacked_space(3, n + pad), **SMALL, num_keypoints=4)
    padded_extractor.double()
    padded_extractor.load_state_dict(extractor.state_dict())
    x = stacked_batch(3).double()
    frames = x.reshape(4, 3, n, -1)
    out = extractor(x)
    permuted = frames[:, :, th.randperm(n)].reshape(4, 3 * n, -1)
    th.testing.assert_close(extractor(permuted), out)
    repeats = th.randint(0, n, (pad,))  # padding repeats points of each frame (its one-hot id with them)
    padded = th.cat([frames, frames[:, :, repeats]], dim=2).reshape(4, 3 * (n + pad), -1)
    th.testing.assert_close(padded_extractor.eval()(padded), out)
    swapped = frames.clone()
    swapped[:, [0, 1], :, :6] = swapped[:, [1, 0], :, :6]  # the contents of frames 0 and 1 (ids stay)
    assert not th.allclose(extractor(swapped.reshape(4, 3 * n, -1)), out, atol=1e-4)


def test_soft_keypoints_are_weighted_means_and_their_differences_follow_a_moving_body():
    rng = np.random.default_rng(0)
    body = rng.uniform(-0.2, 0.2, (10, 3))
    scene = rng.uniform(-3, 3, (6, 3))  # static points the keypoint gives no weight
    velocity = np.array([0.5, -0.25, 0.125])
    frames = [np.r_[body + t * velocity, scene] for t in range(3)]
    points = th.as_tensor(np.stack(frames), dtype=th.float64)  # (3 frames, 16, 3)
    logits = th.tensor([50.0] * 10 + [-50.0] * 6, dtype=th.float64)[None, :, None].expand(3, -1, 1)
    keypoints = soft_keypoints(logits, points)  # (3, 1, 3): the body's centroid per frame
    expected = th.as_tensor(np.stack([f[:10].mean(0) for f in frames]))[:, None]
    th.testing.assert_close(keypoints, expected)
    temporal = latent_differences(keypoints.reshape(1, 3, 3))  # newest, then each frame's change
    th.testing.assert_close(temporal[0, 3:], th.as_tensor(velocity).repeat(2))
    # a copy of a point (padding) weighs as the point itself
    padded = th.cat([points, points[:, :1].expand(-1, 5, -1)], dim=1)
    uniform = th.zeros(3, 21, 1, dtype=th.float64)
    th.testing.assert_close(soft_keypoints(uniform, padded), points.mean(1, True))


def test_keypoints_need_a_keypoint_and_features_for_the_frame_encoder():
    with pytest.raises(ValueError, match="num_keypoints"):
        KeypointPointNetExtractor(stacked_space(2), num_keypoints=0)
    with pytest.raises(ValueError, match="keypoint_features"):
        KeypointPointNetExtractor(stacked_space(2), features_dim=8, keypoint_features=8)


def test_split_frames_recovers_the_frames_oldest_first():
    rng = np.random.default_rng(0)
    frames = [rng.uniform(-1, 1, (N, 6)).astype(np.float32) for _ in range(3)]
    x = th.as_tensor(stack_frames(frames))[None]
    split = split_frames(x, stacked_space(3).layout)
    assert split.shape == (1, 3, N, 6)  # one-hot ids dropped
    for t_, frame in enumerate(frames):
        np.testing.assert_array_equal(split[0, t_].numpy(), frame)


def test_motion_features_are_the_displacement_to_the_previous_frame():
    rng = np.random.default_rng(0)
    first = rng.uniform(-1, 1, (N, 3)) * 10  # points far apart relative to the motion
    velocity = np.array([0.05, -0.02, 0.03])
    second = (first + velocity)[rng.permutation(N)]  # moved, and stored in another order
    frames = th.as_tensor(np.stack([first, second])[None], dtype=th.float32)
    motion = nearest_displacements(frames)
    th.testing.assert_close(motion[0, 0], th.zeros(N, 3))
    th.testing.assert_close(
        motion[0, 1], th.as_tensor(velocity, dtype=th.float32).expand(N, 3), atol=1e-5, rtol=0
    )
    # a shift of the whole stack (the default 3D augmentation) leaves the displacements unchanged
    shifted = frames + th.tensor([1.0, 2.0, -3.0])
    th.testing.assert_close(nearest_displacements(shifted), motion, atol=1e-5, rtol=0)


def test_a_static_scene_far_from_the_origin_has_no_motion():
    """cdist's matrix-multiply path loses small distances 30 m from the origin (3% of the points of such a
    scene got false displacements of up to 29 mm); the displacements must be exactly zero."""
    rng = np.random.default_rng(1)
    scene = rng.uniform(-0.3, 0.3, (16, 3, 341, 3)) + np.array([30.0, -30.0, 30.0])  # a body 0.6 m across
    static = th.as_tensor(scene[:, :1].repeat(3, axis=1), dtype=th.float32)  # 3 equal frames
    static[:, 1:] = static[:, 1:, th.randperm(341)]  # stored in another order
    assert th.equal(nearest_displacements(static), th.zeros(16, 3, 341, 3))


def test_plain_box_is_one_frame():
    plain = spaces.Box(-np.inf, np.inf, (N, 6), np.float32)
    for cls in ENCODERS.values():
        assert cls(plain, **SMALL)(th.rand(2, N, 6)).shape == (2, 12)


@pytest.mark.parametrize("k", [1, 2, 3])
@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_drq_smoke_run_saves_and_loads_with_each_encoder(name, k, tmp_path):
    env = RandomCloudEnv(n_points=N, frame_stack=k, max_steps=5)
    model = DrQ(
        "PointCloudPolicy",
        env,
        learning_starts=20,
        batch_size=8,
        buffer_size=200,
        policy_kwargs=dict(features_extractor_class=name, features_extractor_kwargs=SMALL, net_arch=[16]),
        seed=0,
    )
    assert isinstance(model.replay_buffer, PointCloudReplayBuffer)
    assert isinstance(model.policy.actor.features_extractor, ENCODERS[name])
    model.learn(40)
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model")
    loaded = DrQ.load(tmp_path / "model", env=env)
    assert isinstance(loaded.policy.actor.features_extractor, ENCODERS[name])
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], action, atol=1e-6)
    assert loaded.observation_space.layout.frame_stack == k


@pytest.mark.slow
@pytest.mark.parametrize(
    "name", ["pointnet_late", pytest.param("pointnet_motion", marks=pytest.mark.extended)]
)
def test_drq_learns_the_velocity_task_with_each_encoder(name):
    """DrQ on MovingReacher3D with 2 frames, in a tiny budget (64 points per frame, K = M = 1, 6000 steps):
    its deterministic policy beats the best single-frame policy (4.1 m), so it reads the target's velocity
    from the two frames (the ``temporal`` experiment's longer runs: docs/results.md, "Temporal encoding").
    Shown to fail untrained: with ``learning_starts=7000`` (no update in the 6000 steps) late fusion ended
    at 11.84 m against the single-frame policy's 4.09 m. The motion encoder's run (6.7 min) is an extended
    check, outside the test command's budget: ``pytest -m extended``."""
    env = gym.make("sb3_pointcloud/MovingReacher3D-v0", frame_stack=2, num_points=64, image_size=42)
    model = DrQ(
        "PointCloudPolicy",
        env,
        learning_starts=100,
        batch_size=32,
        buffer_size=10_000,
        learning_rate=1e-3,
        K=1,
        M=1,
        policy_kwargs=dict(
            features_extractor_class=name,
            features_extractor_kwargs=dict(features_dim=128, mlp_dims=[32, 64, 128]),
            net_arch=[256, 256],
        ),
        seed=0,
    )
    model.learn(6000)
    distances = []
    for episode in range(100):
        obs, _ = env.reset(seed=10_000 + episode)
        distances.append(env.step(model.predict(obs, deterministic=True)[0])[4]["distance"])
    single_frame = reference_distances(episodes=500)["single_frame"]
    assert np.mean(distances) < single_frame, (np.mean(distances), single_frame)


def test_temporal_figure_and_gains_table(tmp_path, capsys):
    from sb3_pointcloud.experiments.configs import EXPERIMENTS
    from sb3_pointcloud.experiments.temporal_figure import main

    rows = {}
    for agent in EXPERIMENTS["temporal"].agents:
        k = agent.env_kwargs.get("frame_stack", 1)
        offset = 0.5 if "state" in agent.label else 0.0  # a row of its own, not one-hot PointNet's
        rows[agent.label] = {"eval_distance": [5.0 / k + offset, 5.0 / k + offset + 0.2]}
    summary = {
        "rows": rows,
        "references": {"random policy": -21.0, "best single-frame policy": -4.1, "oracle": 0},
    }
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    main([str(tmp_path)])
    out = capsys.readouterr().out
    assert (tmp_path / "frames.png").stat().st_size > 10_000
    # every encoder's row: 5.1 m with 1 frame, 2.6 m with 2, a gain of 2.50 m
    assert out.count("| 5.10 ± 0.10 | 2.60 ± 0.10 |") == 6 and out.count("| 2.50 |") == 7
    assert "| true state (MLP, the reference) | 5.60 ± 0.10 | 3.10 ± 0.10 |" in out


def test_chase_figure_reads_the_mean_distance_per_step(tmp_path, capsys):
    from sb3_pointcloud.experiments.configs import EXPERIMENTS
    from sb3_pointcloud.experiments.temporal_figure import main

    rows = {}
    for agent in EXPERIMENTS["temporal-chase"].agents:
        k = agent.env_kwargs["frame_stack"]
        rows[agent.label] = {"eval_distance": [9.0, 9.0], "eval_return": [-60.0 / k, -60.0 / k - 2.0]}
    summary = {"rows": rows, "references": {"random policy": -139.0, "best single-frame policy": -38.3}}
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    main([str(tmp_path), "--experiment", "temporal-chase"])
    out = capsys.readouterr().out
    assert (tmp_path / "frames.png").stat().st_size > 10_000
    # -return / 10 steps: 6.1 m per step with 1 frame, 3.1 m with 2 (the final-step distance is not used)
    # the CNN and one-hot PointNet with 1 and 2 frames, the other four encoders with 2
    assert out.count("| 6.10 ± 0.10 | 3.10 ± 0.10 | 3.00 |") == 2
    assert out.count("| - | 3.10 ± 0.10 | - |") == 4
