"""The PlaNet-100k experiment: its agents, envs and shared CPU sizes, task selection, periodic evaluation,
and its table and figure from a tiny-budget run of each agent kind."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sb3_pointcloud.common.precision import cpu_has_bf16_units
from sb3_pointcloud.envs.ids import ARENA_CROPS, PLANET_TASKS
from sb3_pointcloud.experiments.__main__ import main, select_agents
from sb3_pointcloud.experiments.configs import (
    DMC_FEATURES_DIM,
    EXPERIMENTS,
    PLANET100K_AGENTS,
    PLANET100K_EXTRA_AGENTS,
    PLANET100K_REFERENCE_AGENTS,
    TEMPORAL_ENCODER_KWARGS,
    planet100k_budget,
    task_label,
)
from sb3_pointcloud.experiments.hyperparams import agent_hyperparams
from sb3_pointcloud.experiments.planet_figure import AGENT_COLORS, DRQ_PIXEL_100K, collect, goals, plot, table
from sb3_pointcloud.experiments.runner import periodic_evaluations, run_dir
from sb3_pointcloud.registry import make_env

EXP = EXPERIMENTS["planet-100k"]


def test_three_agents_per_task_with_the_planet_budgets_and_shared_sizes():
    budgets = {"cartpole-swingup": 12_500, "reacher-easy": 25_000, "cheetah-run": 25_000}
    budgets |= {"ball_in_cup-catch": 25_000, "finger-spin": 50_000, "walker-walk": 50_000}
    assert {task_label(d, t): planet100k_budget(d, t) for d, t in PLANET_TASKS} == budgets
    assert sorted(EXP.extra["tasks"]) == sorted(budgets) == sorted(DRQ_PIXEL_100K)
    # four agents per task, the paper-code preset, bf16 late fusion and one-hot at batch 128 on
    # cartpole-swingup, SAC (no augmentation) on ball_in_cup-catch, PointPatch ST
    # and the bf16 CNN on cheetah-run, one-hot with the walls cropped on reacher-easy; DrQ on the state on
    # every task
    assert len(EXP.agents) == 5 * 6 + 7 and EXP.eval_every == 0.1 and EXP.eval_episodes == 10
    for agent in EXP.agents:
        task = agent.label.split(" ")[0]
        hp, settings, source = agent_hyperparams(agent)
        assert agent.timesteps == budgets[task] and hp["buffer_size"] == budgets[task]
        assert settings["env_kwargs"]["frame_stack"] == 3 and agent.label.endswith("3 frames")
        cropped = "walls cropped" in agent.label
        crop = [list(c) for c in ARENA_CROPS["reacher"]] if cropped else None
        assert settings["env_kwargs"].get("crop") == crop
        assert not cropped or task == "reacher-easy"
        # the same CPU sizes for heads, batch and K / M; the encoder by agent
        batch = 128 if "batch 128" in agent.label else 32
        assert batch == 32 or task == "cartpole-swingup"
        sizes = (hp["batch_size"], hp["K"], hp["M"], hp["policy_kwargs"]["net_arch"])
        assert sizes == (batch, 1, 1, [256, 256])
        if "DrQ state" in agent.label:  # the reference: an MLP on the state, no encoder, no augmentation
            assert (hp["policy"], hp["augmentations"], settings["env_kwargs"]["obs_mode"]) == (
                "MlpPolicy",
                None,
                "state",
            )
            assert source.endswith("drq.yml:default")
            assert "features_extractor_class" not in hp["policy_kwargs"]
            continue
        encoder = hp["policy_kwargs"]["features_extractor_class"]
        if "CNN" in agent.label:
            assert encoder == "cnn" and "drq.yml" in source and settings["env_kwargs"]["obs_mode"] == "rgb"
            bf16 = "bf16" in agent.label
            assert hp["policy_kwargs"].get("mixed_precision") == ("bf16" if bf16 else None)
            assert not bf16 or task == "cheetah-run"
            orthogonal = "DrQ init" in agent.label
            assert hp["policy_kwargs"].get("weight_init") == ("orthogonal" if orthogonal else None)
        elif "PointPatch ST" in agent.label:
            assert task == "cheetah-run" and encoder == "pointpatch_st"
            kwargs = hp["policy_kwargs"]["features_extractor_kwargs"]
            assert kwargs == {**TEMPORAL_ENCODER_KWARGS["pointpatch_st"], "features_dim": DMC_FEATURES_DIM}
        else:
            assert encoder == ("pointnet_late" if "late fusion" in agent.label else "pointnet")
            unaugmented = agent.label.split(" ")[1] == "SAC"
            assert (hp["augmentations"] is None) == unaugmented
            assert not unaugmented or task == "ball_in_cup-catch"
            bf16 = "bf16" in agent.label
            assert hp["policy_kwargs"].get("mixed_precision") == ("bf16" if bf16 else None)
            assert not bf16 or (task, encoder) == ("cartpole-swingup", "pointnet_late")
            assert hp["policy_kwargs"]["features_extractor_kwargs"]["mlp_dims"] == [32, 64, 128]


def test_the_paper_code_preset_differs_from_the_text_where_the_released_configs_do():
    agents = {a.label: a for a in EXP.agents}
    text = agent_hyperparams(agents["cartpole-swingup DrQ PointNet one-hot 3 frames"])[0]
    code, _, source = agent_hyperparams(agents["cartpole-swingup DrQ PointNet one-hot paper code 3 frames"])
    assert source.endswith("drq_pc.yml:dmc-paper-code")
    assert (text["gamma"], code["gamma"]) == (0.99, 0.95)
    assert code["augmentations"] == {"shift": {"c": [0.04, 0.0, 0.04]}} and text["augmentations"] == "shift"
    assert code["policy_kwargs"]["features_extractor_kwargs"]["ignore_first_ln"] is True
    assert "ignore_first_ln" not in text["policy_kwargs"]["features_extractor_kwargs"]
    same = ("batch_size", "K", "M", "learning_starts", "buffer_size", "tau", "encoder_tau", "ent_coef")
    assert all(text[k] == code[k] for k in same)


def test_every_agent_env_builds():
    seen = set()
    for agent in EXP.agents:
        _, settings, _ = agent_hyperparams(agent)
        key = (agent.env_id, settings["env_kwargs"]["obs_mode"])
        if key in seen:
            continue
        seen.add(key)
        env = make_env(agent.env_id, settings["env_kwargs"])
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        if settings["env_kwargs"]["obs_mode"] == "pointcloud":
            assert env.observation_space.layout.frame_stack == 3
        elif settings["env_kwargs"]["obs_mode"] == "state":  # 3 stacked state vectors
            one_frame = make_env(agent.env_id, {"obs_mode": "state", "frame_stack": 1})
            assert env.observation_space.shape == (3 * one_frame.observation_space.shape[0],)
            one_frame.close()
        else:
            assert env.observation_space.shape == (84, 84, 9)
        env.close()
    assert len(seen) == 18


def test_tasks_and_agents_are_selected_by_name():
    picked = select_agents(EXP, "cheetah-run,reacher-easy", "DrQ CNN RGB 3 frames")
    assert [a.label for a in picked] == [
        "cheetah-run DrQ CNN RGB 3 frames",
        "reacher-easy DrQ CNN RGB 3 frames",
    ]
    assert len(select_agents(EXP, "reacher-easy", None)) == 6  # + one-hot with the walls cropped, state
    assert len(select_agents(EXP, "cartpole-swingup", None)) == 8  # + paper code, bf16 late fusion, batch 128
    with pytest.raises(ValueError, match="no task"):
        select_agents(EXP, "cheetah-walk", None)


@pytest.mark.slow
def test_a_tiny_run_of_each_agent_kind_writes_its_evaluations_table_and_figure(tmp_path, capsys):
    out = tmp_path / "planet"
    names = [*PLANET100K_AGENTS, *PLANET100K_REFERENCE_AGENTS]
    kinds = ",".join(f"{a} 3 frames" for a in names)
    args = [
        "planet-100k",
        "--tasks",
        "cartpole-swingup",
        "--agents",
        kinds,
        "--seeds",
        "1",
        "--timesteps",
        "130",
    ]
    args += ["--jobs", "1", "--hp", "learning_starts=64", "--eval-episodes", "1", "--out", str(out)]
    assert main(args) == 0
    results = collect(out)
    assert sorted(results["cartpole-swingup"]) == sorted(f"{a} 3 frames" for a in names)
    for agent in select_agents(EXP, "cartpole-swingup", kinds):
        evaluations = periodic_evaluations(run_dir(out, agent, 0))
        assert evaluations is not None
        assert list(evaluations["timesteps"]) == [13 * i for i in range(1, 11)]  # every 10% of 130 steps
        done = json.loads((run_dir(out, agent, 0) / "done.json").read_text())
        assert done["eval_return"] == pytest.approx(evaluations["mean"][-1])  # the last one, not a rerun
        # what "auto" picked on this CPU, recorded per run (bf16 for PointNet, late fusion and the CNN; the
        # state reference has no encoder)
        bf16 = cpu_has_bf16_units() and "state" not in agent.label
        assert done["encoder_precision"] == ("bf16" if bf16 else "fp32")
    random = {"cartpole-swingup": 20.0}
    text = table(results, random)
    assert (
        "| cartpole-swingup |" in text
        and "759 ± 92" in text
        and f"(1: 1 {'bf16' if cpu_has_bf16_units() else 'fp32'})" in text
        and "DrQ state 3 frames" in text.splitlines()[0]
    )
    assert any("random" in line for line in goals(results, random))
    figure = plot(results, random, tmp_path / "curves.png")
    assert figure.stat().st_size > 10_000
    assert (out / "summary.md").exists()
    assert np.isfinite([r["eval_return"] for r in results["cartpole-swingup"]["DrQ CNN RGB 3 frames"]]).all()


def test_the_table_and_goals_take_the_best_temporal_encoder_against_the_cnn(tmp_path):
    """PointPatch ST (cheetah-run only) gets a column where it ran, and the cheetah-run goal holds the best
    temporal encoder, late fusion or PointPatch ST, against the CNN."""
    steps = [2500 * i for i in range(1, 11)]

    def run(value: float) -> dict:
        return {"eval_return": value, "curve": (steps, [value] * 10)}

    results = {
        "cheetah-run": {
            "DrQ PointNet one-hot 3 frames": [run(129)],
            "DrQ PointNet late fusion 3 frames": [run(50)],
            "DrQ CNN RGB 3 frames": [run(200), run(220)],
            "DrQ PointPatch ST 3 frames": [run(240)],
        },
        "cartpole-swingup": {"DrQ PointNet one-hot 3 frames": [run(215)]},
    }
    random = {"cheetah-run": 11.0, "cartpole-swingup": 113.0}
    text = table(results, random)
    assert text.splitlines()[0].split(" | ")[-3] == "DrQ PointPatch ST 3 frames"
    assert "| cheetah-run | 129 ± 0 (1) | 50 ± 0 (1) | 210 ± 10 (2) | 240 ± 0 (1) |" in text
    assert "| cartpole-swingup | 215 ± 0 (1) | - | - | - |" in text
    lines = goals(results, random)
    assert "cheetah-run: best temporal PointNet (DrQ PointPatch ST) 240 >= CNN 210: met" in lines
    assert "cheetah-run DrQ PointPatch ST 3 frames: 240 vs random 11: above the random level" in lines
    assert not any(line.startswith("cheetah-run DrQ CNN RGB") for line in lines)
    results["cheetah-run"]["DrQ state 3 frames"] = [run(5)]  # a reference, not held to the random level
    lines = goals(results, random)
    assert not any(line.startswith("cheetah-run DrQ state") for line in lines)
    assert "| 5 ± 0 (1) |" in table(results, random)
    del results["cheetah-run"]["DrQ state 3 frames"]
    results["cheetah-run"]["DrQ PointPatch ST 3 frames"] = [run(40)]
    assert "cheetah-run: best temporal PointNet (DrQ PointNet late fusion) 50 >= CNN 210: not met" in goals(
        results, random
    )
    assert plot(results, random, tmp_path / "curves.png").stat().st_size > 10_000
    del results["cheetah-run"]["DrQ PointPatch ST 3 frames"]
    assert "PointPatch" not in table(results, random)


def test_the_table_counts_the_precisions_the_seeds_recorded():
    steps = [2500 * i for i in range(1, 11)]

    def run(value: float, **precision: str) -> dict:
        return {"eval_return": value, "curve": (steps, [value] * 10), **precision}

    results = {
        "cheetah-run": {
            "DrQ CNN RGB 3 frames": [
                run(40),
                run(60, encoder_precision="bf16"),
                run(80, encoder_precision="bf16"),
            ],
            "DrQ PointNet one-hot 3 frames": [run(100), run(120)],  # runs from before the field
        }
    }
    text = table(results, {"cheetah-run": 11.0})
    assert "| cheetah-run | 110 ± 10 (2) | - | 60 ± 16 (3: 2 bf16, 1 unrecorded) |" in text


def test_the_reacher_goal_is_checked_for_the_cropped_clouds_too(tmp_path):
    steps = [2500 * i for i in range(1, 11)]
    results = {
        "reacher-easy": {
            "DrQ PointNet one-hot 3 frames": [{"eval_return": 154.0, "curve": (steps, [154.0] * 10)}],
            "DrQ PointNet one-hot walls cropped 3 frames": [
                {"eval_return": 420.0, "curve": (steps, [420.0] * 10)}
            ],
        }
    }
    lines = goals(results, {"reacher-easy": 42.0})
    assert "reacher-easy: one-hot PointNet 154 >= DrQ pixels 601 - 213: not met" in lines
    assert "reacher-easy: one-hot PointNet walls cropped 420 >= DrQ pixels 601 - 213: met" in lines
    assert "walls cropped" in table(results, {"reacher-easy": 42.0}).splitlines()[0]
    assert plot(results, {"reacher-easy": 42.0}, tmp_path / "curves.png").stat().st_size > 10_000


def test_every_plotted_agent_has_a_colour():
    extra = {name for agents in PLANET100K_EXTRA_AGENTS.values() for name in agents}
    assert {*PLANET100K_AGENTS, *extra, *PLANET100K_REFERENCE_AGENTS} <= set(AGENT_COLORS)


def test_the_paper_finding_holds_one_hot_pointnet_against_each_cnn_on_reacher_and_ball_in_cup():
    def run(value: float) -> dict:
        return {"eval_return": value}

    results = {
        "ball_in_cup-catch": {
            "DrQ PointNet one-hot 3 frames": [run(900), run(880)],
            "DrQ CNN RGB 3 frames": [run(389)],
            "DrQ CNN RGB DrQ init 3 frames": [run(950)],
        },
        "cheetah-run": {"DrQ PointNet one-hot 3 frames": [run(200)], "DrQ CNN RGB 3 frames": [run(300)]},
    }
    lines = goals(results, {"ball_in_cup-catch": 21.0, "cheetah-run": 11.0})
    assert "ball_in_cup-catch: one-hot PointNet 890 >= CNN 389: met" in lines
    assert "ball_in_cup-catch: one-hot PointNet 890 >= CNN DrQ init 950: not met" in lines
    assert "DrQ CNN RGB DrQ init 3 frames" in table(results, {"ball_in_cup-catch": 21.0, "cheetah-run": 11.0})
    # cheetah-run is not a task of the finding
    assert not any(line.startswith("cheetah-run: one-hot PointNet") for line in lines)
