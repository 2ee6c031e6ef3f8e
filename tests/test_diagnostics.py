"""``EncoderDiagnosticsCallback``: what the critic's encoder keeps of the state, logged during training."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import torch as th
from envs import TINY, RandomCloudEnv, RandomImageEnv

from sb3_pointcloud.common.diagnostics import DIAGNOSTICS_FILE, EncoderDiagnosticsCallback, point_groups
from sb3_pointcloud.drq import DrQ

KEYS = {"feature_std", "feature_std_ratio", "dq_dfeatures", "dq_daction", "dq_ratio"}


@pytest.mark.parametrize("dict_obs", [False, True])
def test_the_callback_writes_its_scalars_to_tensorboard_and_the_run_folder(tmp_path, dict_obs):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    env = RandomCloudEnv(n_points=16, frame_stack=2, dict_obs=dict_obs)
    model = DrQ(
        "PointCloudPolicy", env, policy_kwargs=dict(net_arch=[16]), tensorboard_log=str(tmp_path), **TINY
    )
    callback = EncoderDiagnosticsCallback(every=8, batch_size=8, log_path=tmp_path / "run")
    model.learn(48, callback=callback, log_interval=1)  # 32 updates: measured at 8, 16, 24, 32
    assert [m["n_updates"] for m in callback.measurements] == [8, 16, 24, 32]
    lines = [json.loads(line) for line in (tmp_path / "run" / DIAGNOSTICS_FILE).read_text().splitlines()]
    assert len(lines) == 4
    for values in lines:
        assert KEYS | {"maxpool_share_ground", "maxpool_share_agent"} <= set(values)
        assert all(np.isfinite(v) for v in values.values())
        assert values["maxpool_share_ground"] + values["maxpool_share_agent"] == pytest.approx(1.0)
        assert 0 < values["feature_std_ratio"] < 2 and values["dq_daction"] > 0
    (events,) = list(tmp_path.glob("DrQ_1/events.out.tfevents.*"))
    tags = EventAccumulator(str(events)).Reload().Tags()["scalars"]
    assert {f"diagnostics/{k}" for k in KEYS} <= set(tags)


def test_an_image_encoder_gets_every_scalar_but_the_max_pool_shares():
    model = DrQ("CnnPolicy", RandomImageEnv(), policy_kwargs=dict(net_arch=[16]), **TINY)
    callback = EncoderDiagnosticsCallback(every=16, batch_size=8)
    model.learn(40, callback=callback)
    assert callback.measurements and set(callback.measurements[0]) == KEYS | {"n_updates"}


def test_point_groups_by_segmentation_or_by_the_ground_split_per_frame():
    points = th.zeros(1, 4, 5)
    points[0, :, 2] = th.tensor([0.0, 0.005, 1.0, 2.0])  # z; frame 0: the first two, frame 1: the last two
    points[0, :2, 3], points[0, 2:, 4] = 1.0, 1.0
    groups = point_groups(points, ("x", "y", "z", "frame0", "frame1"), 0.008)
    assert groups["ground"].tolist() == [[True, True, True, False]]  # each frame's lowest z, within 8 mm
    seg = point_groups(points, ("x", "y", "z", "seg_robot", "seg_target"), 0.008)
    assert set(seg) == {"robot", "target"} and seg["robot"].tolist() == [[True, True, False, False]]


def test_a_measurement_costs_little_against_the_updates_between_two():
    """One measurement (batch 32) against one DrQ update of the same batch: at the default of one measurement
    every 1000 updates, it must stay below 5% of them, so below 50 updates (it takes a few)."""
    env = RandomCloudEnv(n_points=64, frame_stack=2)
    model = DrQ("PointCloudPolicy", env, policy_kwargs=dict(net_arch=[64]), **{**TINY, "batch_size": 32})
    callback = EncoderDiagnosticsCallback(every=1000, batch_size=32)
    model.learn(40, callback=callback)
    start = time.perf_counter()
    for _ in range(5):
        model.train(gradient_steps=1, batch_size=32)
    update = (time.perf_counter() - start) / 5
    start = time.perf_counter()
    callback.measure()
    measure = time.perf_counter() - start
    assert measure < 50 * update, (measure, update)


def test_bad_settings_and_models_are_refused():
    with pytest.raises(ValueError, match="every"):
        EncoderDiagnosticsCallback(every=0)
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", "Pendulum-v1", n_steps=16, batch_size=16)
    with pytest.raises(ValueError, match="critic"):
        model.learn(16, callback=EncoderDiagnosticsCallback(every=1))


def test_measuring_leaves_the_run_as_it_would_have_been():
    def trained(callback):
        model = DrQ(
            "PointCloudPolicy", RandomCloudEnv(n_points=16), policy_kwargs=dict(net_arch=[16]), **TINY
        )
        model.learn(40, callback=callback)
        return model.policy.state_dict()

    plain, measured = trained(None), trained(EncoderDiagnosticsCallback(every=4, batch_size=8))
    assert all(th.equal(v, measured[k]) for k, v in plain.items())


def test_the_experiment_runner_writes_the_diagnostics_of_each_run(tmp_path):
    import dataclasses

    from test_checkpoints import reacher_spec

    from sb3_pointcloud.experiments.runner import execute

    spec = dataclasses.replace(reacher_spec(tmp_path / "run", timesteps=60), diagnostics_every=10)
    execute(spec)
    lines = (tmp_path / "run" / DIAGNOSTICS_FILE).read_text().splitlines()
    assert [json.loads(line)["n_updates"] for line in lines] == [10, 20, 30, 40]  # 40 updates after 20 steps
