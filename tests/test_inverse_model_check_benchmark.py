"""``benchmarks/inverse_model_check.py`` on a tiny agent: it scores the inverse model on random-policy
transitions of the run's env, and refuses an agent without one."""

import json
import re

import gymnasium as gym
import pytest
from envs import TINY, load_benchmark

from sb3_pointcloud.drq import DrQ

ENV = {"env_id": "sb3_pointcloud/Reacher3D-pointcloud-v0", "env_kwargs": {"image_size": 16, "num_points": 32}}


def run_folder(tmp_path, **policy_kwargs):
    env = gym.make(ENV["env_id"], **ENV["env_kwargs"])
    model = DrQ("PointCloudPolicy", env, policy_kwargs=dict(net_arch=[16], **policy_kwargs), **TINY)
    model.learn(TINY["learning_starts"] + 4)
    model.save(tmp_path / "model.zip")
    (tmp_path / "config.json").write_text(json.dumps({"agent": ENV}))
    return str(tmp_path)


def test_scores_the_inverse_model_on_random_transitions(tmp_path, capsys):
    folder = run_folder(tmp_path, inverse_dynamics_coef=1.0, predictor_hidden=16)
    load_benchmark("inverse_model_check").main([folder, "--episodes", "6"])
    line = capsys.readouterr().out
    match = re.search(
        r"6 random-policy transitions: inverse-model MSE ([\d.]+), action variance ([\d.]+), R\^2 (-?[\d.]+)",
        line,
    )
    assert match, line
    mse, variance, r2 = map(float, match.groups())
    assert variance > 0 and r2 == pytest.approx(1 - mse / variance, abs=0.01)


def test_refuses_an_agent_without_an_inverse_model(tmp_path):
    folder = run_folder(tmp_path)
    with pytest.raises(SystemExit, match="has no inverse model"):
        load_benchmark("inverse_model_check").main([folder])
