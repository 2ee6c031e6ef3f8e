"""The shipped RL Zoo hyperparameter files hold the paper's values, and no entry is a silent no-op."""

from __future__ import annotations

import copy
from pathlib import Path

import gymnasium as gym
import pytest
import torch as th
import yaml
from stable_baselines3 import SAC

ROOT = Path(__file__).resolve().parents[1]
ZOO = ROOT / "zoo_hyperparams"


def load(name: str) -> dict:
    return yaml.load((ZOO / name).read_text(), Loader=yaml.UnsafeLoader)


@pytest.mark.parametrize(
    "name", ["drq_pc.yml", "maniskill_drq_pc.yml", "drq_pc_sparseconv.yml", "drq_pc_pointpatch.yml"]
)
def test_default_3d_augmentation_is_the_shift_alone(name):
    """The paper shifts *or* rotates (Appendix A); the default is the shift, the analogue of DrQ's (the
    paper code's DMC preset shifts too, by its own ranges)."""
    entries = load(name)
    preset = entries.pop("dmc-paper-code", None)
    assert entries and all(entry["augmentations"] == "shift" for entry in entries.values())
    assert preset is None or list(preset["augmentations"]) == ["shift"]


def test_sac_file_sets_no_target_update_interval():
    """Stock SAC counts target updates with the gradient-step index of one train() call: with
    gradient_steps=1 an interval of 2 still updates every step, so the file must not pretend otherwise."""
    assert all("target_update_interval" not in entry for entry in load("sac.yml").values())


def test_stock_sac_ignores_target_update_interval_with_one_gradient_step():
    """The SB3 behaviour the entry above documents (if SB3 changes it, the file can set the interval)."""
    model = SAC(
        "MlpPolicy",
        gym.make("Pendulum-v1"),
        learning_starts=8,
        batch_size=8,
        buffer_size=100,
        target_update_interval=2,
        gradient_steps=1,
        policy_kwargs=dict(net_arch=[8]),
        seed=0,
    )
    model.learning_starts = 10_000
    model.learn(16)
    changed = []
    for _ in range(2):
        before = copy.deepcopy(model.critic_target.state_dict())
        model.train(gradient_steps=1, batch_size=8)
        changed.append(any(not th.equal(v, model.critic_target.state_dict()[k]) for k, v in before.items()))
    assert changed == [True, True]
