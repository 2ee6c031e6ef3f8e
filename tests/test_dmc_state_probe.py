"""``benchmarks/dmc_state_probe.py``: its linear R^2, its dataset of held-out episodes, and a tiny run of the
supervised probe and of the trained-agent probe."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch as th

ROOT = Path(__file__).resolve().parents[1]
sys.path.append(str(ROOT / "benchmarks"))  # appended: first, benchmarks/envs.py shadows tests/envs.py

import dmc_state_probe  # noqa: E402

from sb3_pointcloud.experiments.configs import DMC_FEATURES_DIM  # noqa: E402


def test_linear_r2_is_one_for_a_linear_map_and_near_zero_for_noise():
    generator = th.Generator().manual_seed(0)
    states = th.randn(600, 3, generator=generator)
    features = states @ th.randn(3, 8, generator=generator) + 2.0  # any affine map of the state
    assert dmc_state_probe.linear_r2(features, states, 500) == pytest.approx([1, 1, 1], abs=1e-4)
    noise = th.randn(600, 8, generator=generator)
    assert (dmc_state_probe.linear_r2(noise, states, 500) < 0.1).all()


def test_the_held_out_clouds_are_whole_episodes_labelled_with_the_last_frames_state():
    # cartpole-swingup: 125 agent steps per episode, so 300 samples are episodes 0, 1 and part of 2
    clouds, states, groups, test_start, space = dmc_state_probe.state_dataset("cartpole", "swingup", 300)
    assert clouds.shape == (300, *space.shape) and states.shape == (300, 5)
    assert [key for key, _ in groups] == ["position", "velocity"]
    assert test_start == 250  # the only episode that begins in the last sixth


def _run(*args: str) -> list[str]:
    cmd = [sys.executable, "benchmarks/dmc_state_probe.py", "--task", "cartpole-swingup", *args]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    run = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600, check=True)
    return run.stdout.splitlines()


def test_the_supervised_probe_prints_r2_per_state_group_and_saves_an_encoder_the_agent_loads(tmp_path):
    file = tmp_path / "encoder.pt"
    lines = _run(
        "--samples", "300", "--steps", "3", "--encoders", "pointnet", "--shift", "0.04,0,0.04",
        "--save-encoder", str(file),
    )  # fmt: skip
    assert lines[0].startswith("cartpole-swingup: 300 random-policy stacked clouds"), lines
    assert "trained on clouds shifted by c=0.04,0,0.04" in lines[0], lines
    row = lines[1].split()
    assert row[0] == "pointnet" and row[1] == "position" and row[5] == "velocity", lines
    assert lines[2] == f"encoder weights: {file}", lines
    # the PlaNet-100k point agent's encoder takes them (issue 44's second bound)
    from sb3_pointcloud.drq import DrQ
    from sb3_pointcloud.envs.dmc import make_dmc

    features_extractor_kwargs = dict(
        features_dim=DMC_FEATURES_DIM, **dmc_state_probe.encoder_kwargs("pointnet")
    )
    policy_kwargs = dict(
        features_extractor_kwargs=features_extractor_kwargs, encoder_weights=str(file), encoder_lr_scale=0.0
    )
    model = DrQ(
        "PointCloudPolicy", make_dmc("cartpole", "swingup"), policy_kwargs=policy_kwargs, buffer_size=10
    )
    saved = th.load(file, weights_only=True)
    assert all(th.equal(model.policy.encoder.state_dict()[k], v) for k, v in saved.items())


def test_save_encoder_takes_one_probe_encoder(capsys):
    with pytest.raises(SystemExit):
        dmc_state_probe.main(["--encoders", "pointnet,pointnet_late", "--save-encoder", "x.pt"])
    assert "--save-encoder saves one probe-trained encoder" in capsys.readouterr().err


def test_the_model_probe_compares_a_trained_agent_with_a_fresh_encoder(tmp_path):
    from sb3_pointcloud.drq import DrQ
    from sb3_pointcloud.envs.dmc import make_dmc

    env = make_dmc("cartpole", "swingup")
    model = DrQ("PointCloudPolicy", env, batch_size=4, learning_starts=4, buffer_size=100, K=1, M=1)
    model.learn(6)
    model.save(tmp_path / "model.zip")
    lines = _run("--samples", "300", "--model", str(tmp_path / "model.zip"))
    assert "the agent's own (stochastic policy) stacked clouds" in lines[0], lines
    assert "linear, frozen features" in lines[0], lines
    assert [line.split()[0] for line in lines[1:]] == ["trained", "fresh"], lines
    random_data = _run("--samples", "300", "--model", str(tmp_path), "--random-data")  # a run folder
    assert "300 random-policy stacked clouds" in random_data[0], random_data


def test_the_model_probe_names_what_is_missing(tmp_path):
    with pytest.raises(FileNotFoundError, match="No trained agent"):
        dmc_state_probe.load_agent(str(tmp_path))


def test_the_agent_drives_the_probe_episodes():
    actions = []

    def act(points):
        actions.append(points.shape)
        return th.zeros(1).numpy()  # cartpole's one actuator, held still

    clouds, *_ = dmc_state_probe.state_dataset("cartpole", "swingup", 130, act=act)
    assert len(actions) == 130 and actions[0] == tuple(clouds.shape[1:])  # one per cloud, on its points


def test_the_state_policy_drives_the_probe_episodes_and_both_kinds_are_held_out(tmp_path, capsys):
    """``--state-policy``: a DrQ-state agent acts in the episodes after the random share (the states a
    solving agent visits); every sixth whole episode is held out."""
    from sb3_pointcloud.drq import DrQ
    from sb3_pointcloud.envs.dmc import make_dmc

    model = DrQ(
        "MlpPolicy", make_dmc("cartpole", "swingup", obs_mode="state"), learning_starts=4, buffer_size=50
    )
    model.learn(6)
    model.save(tmp_path / "model.zip")
    # cartpole: 125 agent steps an episode; 700 samples -> 6 whole episodes, 3 of them random
    clouds, states, _, test_start, space = dmc_state_probe.state_policy_dataset(
        "cartpole-swingup", tmp_path, 700, 0.5
    )
    assert clouds.shape == (750, *space.shape) and states.shape == (750, 5) and test_start == 625
    with pytest.raises(FileNotFoundError, match="no DrQ-state model"):
        dmc_state_probe.state_policy_dataset("cartpole-swingup", tmp_path / "missing", 700, 0.5)
    with pytest.raises(SystemExit):
        dmc_state_probe.main(["--state-policy", str(tmp_path), "--model", str(tmp_path)])
    assert "--state-policy chooses the probe's training episodes" in capsys.readouterr().err
