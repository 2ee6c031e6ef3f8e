"""Experiment runner: zoo hyperparameters, resume logic, outputs (sb3_pointcloud.experiments)."""

from __future__ import annotations

import json
import os

import pytest
from rl_zoo3.utils import SimpleLinearSchedule

from sb3_pointcloud.experiments import (
    EXPERIMENTS,
    AgentConfig,
    ExperimentConfig,
    get_experiment,
    run_experiment,
)
from sb3_pointcloud.experiments.__main__ import main
from sb3_pointcloud.experiments.configs import apply_overrides, parse_assignments
from sb3_pointcloud.experiments.hyperparams import (
    SETTING_KEYS,
    agent_hyperparams,
    merge_overrides,
    preprocess,
)
from sb3_pointcloud.experiments.runner import DONE, MONITOR, execute, plan_runs, run_dir, slug

ZOO_YAML = """
Pendulum-v1:
  policy: MlpPolicy
  n_timesteps: 100000
  learning_starts: 100000   # no gradient step: a run is ~200 env steps of acting
  buffer_size: 1000
  learning_rate: lin_1e-3
  train_freq: [1, "step"]
  env_kwargs:
    g: 9.0
  policy_kwargs: "dict(net_arch=[8], activation_fn=nn.Tanh)"
"""


@pytest.fixture
def zoo_dir(tmp_path):
    d = tmp_path / "zoo"
    d.mkdir()
    (d / "fast.yml").write_text(ZOO_YAML)
    return d


def fast_agent(label: str = "Fast SAC", env_id: str = "Pendulum-v1") -> AgentConfig:
    return AgentConfig(
        label=label, algo="sac", env_id=env_id, env_kwargs={"g": 9.81}, hyperparams_file="fast.yml"
    )


def fast_experiment(*agents: AgentConfig) -> ExperimentConfig:
    return ExperimentConfig(
        name="fast",
        description="trivial",
        agents=list(agents or [fast_agent()]),
        timesteps=200,
        seeds=2,
        smoothing=1,
        eval_episodes=1,
    )


def test_the_setting_keys_are_what_preprocess_takes_out_of_the_hyperparameters():
    """``SETTING_KEYS`` (what ``--reuse`` treats as the env's settings) is the set ``preprocess`` removes."""
    entry = dict(
        n_timesteps=10, env_kwargs={}, env_wrapper=None, frame_stack=2, n_envs=1, normalize=False, gamma=0.9
    )
    hp, _ = preprocess(entry)
    assert set(entry) - set(hp) == SETTING_KEYS and hp == {"gamma": 0.9}


def test_zoo_hyperparams(zoo_dir):
    agent = fast_agent()
    agent.overrides = {"policy_kwargs": {"net_arch": [4]}, "gamma": 0.9}
    hp, settings, source = agent_hyperparams(agent, zoo_dir)
    assert source.endswith("fast.yml:Pendulum-v1")
    assert hp["policy"] == "MlpPolicy" and hp["gamma"] == 0.9 and hp["train_freq"] == (1, "step")
    assert isinstance(hp["learning_rate"], SimpleLinearSchedule)
    assert hp["policy_kwargs"]["net_arch"] == [4] and hp["policy_kwargs"]["activation_fn"].__name__ == "Tanh"
    assert settings["env_kwargs"] == {"g": 9.81}  # the agent's env_kwargs override the zoo entry's
    # --hp learning_rate=3e-4: YAML 1.1 reads it as text, a number all the same; other text is refused
    agent.overrides = parse_assignments(["learning_rate=3e-4"])
    assert agent_hyperparams(agent, zoo_dir)[0]["learning_rate"] == 3e-4
    agent.overrides = {"learning_rate": "fast"}
    with pytest.raises(ValueError, match="neither a number nor RL Zoo's linear schedule"):
        agent_hyperparams(agent, zoo_dir)
    assert "n_timesteps" not in hp and settings["n_timesteps"] == 100000
    # no entry: the paper fallback is used
    missing = AgentConfig(
        "x", "sac", "Other-v0", hyperparams_file="fast.yml", fallback_hyperparams={"gamma": 0.5}
    )
    hp, _, source = agent_hyperparams(missing, zoo_dir)
    assert hp == {"gamma": 0.5} and source.startswith("paper defaults")
    with pytest.raises(ValueError, match="No hyperparameters"):
        agent_hyperparams(AgentConfig("y", "sac", "Other-v0", hyperparams_file="fast.yml"), zoo_dir)
    merged = merge_overrides(
        {"policy_kwargs": {"features_extractor_kwargs": {"a": 1}}},
        {"policy_kwargs": {"features_extractor_kwargs": {"b": 2}}},
    )
    assert merged["policy_kwargs"]["features_extractor_kwargs"] == {"a": 1, "b": 2}
    other = {"features_extractor_class": "sparseconv", "features_extractor_kwargs": {"b": 2}}
    merged = merge_overrides(
        {"policy_kwargs": {"features_extractor_kwargs": {"a": 1}}}, {"policy_kwargs": other}
    )
    assert merged["policy_kwargs"]["features_extractor_kwargs"] == {"b": 2}


def test_registered_experiments_resolve():
    for name in (
        "reacher3d",
        "robustness",
        "augmentation",
        "maxpool",
        "point-stats",
        "downsampling",
        "frame-stack",
        "dmc-cheetah-run",
    ):
        assert name in EXPERIMENTS
    for exp in EXPERIMENTS.values():
        assert exp.command.startswith(f"python -m sb3_pointcloud.experiments {exp.name} ")
        for agent in exp.agents:
            hp, _, _ = agent_hyperparams(agent)
            assert "policy" in hp, (exp.name, agent.label)
    assert get_experiment("reacher3d") is not EXPERIMENTS["reacher3d"]
    labels = [a.label for a in EXPERIMENTS["reacher3d"].agents]
    assert {"SAC PointNet", "DrQ PointNet", "SAC RGB-D", "DrQ RGB-D", "SAC RGB", "DrQ RGB"} == set(labels)


def test_resume_skips_finished_and_redoes_partial(tmp_path, zoo_dir):
    exp, out = fast_experiment(), tmp_path / "out"
    status = run_experiment(exp, out, jobs=1, zoo_dir=zoo_dir, log=lambda _: None)
    assert sorted(status["ran"]) == ["Fast SAC seed 0", "Fast SAC seed 1"] and not status["failed"]
    runs = [run_dir(out, exp.agents[0], s) for s in (0, 1)]
    for r in runs:
        assert (r / DONE).exists() and (r / MONITOR).exists() and (r / "model.zip").exists()
        done = json.loads((r / DONE).read_text())
        assert done["timesteps"] == 200 and "eval_return" in done
        assert json.loads((r / "config.json").read_text())["hyperparams_source"].endswith(
            "fast.yml:Pendulum-v1"
        )
    assert (out / "learning_curves.png").stat().st_size > 1000
    summary = (out / "summary.md").read_text()
    assert "| Fast SAC | 2 | 200 |" in summary
    marker_time = os.stat(runs[0] / DONE).st_mtime_ns

    # everything finished: nothing is redone
    status = run_experiment(exp, out, jobs=1, zoo_dir=zoo_dir, log=lambda _: None)
    assert status["ran"] == [] and len(status["skipped"]) == 2

    # seed 1 crashed half-way (no marker, stray files): redone from scratch, seed 0 untouched
    (runs[1] / DONE).unlink()
    (runs[1] / "stray.txt").write_text("partial")
    status = run_experiment(exp, out, jobs=1, zoo_dir=zoo_dir, log=lambda _: None)
    assert status["ran"] == ["Fast SAC seed 1"] and status["skipped"] == ["Fast SAC seed 0"]
    assert (runs[1] / DONE).exists() and not (runs[1] / "stray.txt").exists()
    assert os.stat(runs[0] / DONE).st_mtime_ns == marker_time

    # a job that an engine repeats after its run finished (a late requeue) returns the result, wipes nothing
    spec = plan_runs(exp, out, 1, zoo_dir=zoo_dir)[0]
    assert execute(spec) == json.loads((runs[0] / DONE).read_text())
    assert os.stat(runs[0] / DONE).st_mtime_ns == marker_time and (runs[0] / "model.zip").exists()


def test_first_seed_runs_only_the_later_seeds(tmp_path, zoo_dir):
    """``--first-seed 1 --seeds 2``: seed 1 alone (seed 0 ran elsewhere); the summary counts both once both
    folders hold a finished run."""
    exp, out = fast_experiment(), tmp_path / "out"
    assert [s.seed for s in plan_runs(exp, out, 3, zoo_dir=zoo_dir, first_seed=1)] == [1, 2]
    with pytest.raises(ValueError, match="first_seed"):
        run_experiment(exp, out, seeds=2, first_seed=2, zoo_dir=zoo_dir, log=lambda _: None)
    status = run_experiment(exp, out, seeds=2, first_seed=1, jobs=1, zoo_dir=zoo_dir, log=lambda _: None)
    assert status["ran"] == ["Fast SAC seed 1"] and not (run_dir(out, exp.agents[0], 0) / DONE).exists()
    assert "| Fast SAC | 1 | 200 |" in (out / "summary.md").read_text()
    status = run_experiment(exp, out, seeds=2, jobs=1, zoo_dir=zoo_dir, log=lambda _: None)
    assert status["ran"] == ["Fast SAC seed 0"] and status["skipped"] == ["Fast SAC seed 1"]
    assert "| Fast SAC | 2 | 200 |" in (out / "summary.md").read_text()


def test_failed_run_leaves_no_marker_and_reuse(tmp_path, zoo_dir):
    bad = fast_agent("Broken", env_id="NoSuchEnv-v0")
    bad.fallback_hyperparams = {"policy": "MlpPolicy"}
    exp = fast_experiment(fast_agent(), bad)
    exp.seeds = 1
    status = run_experiment(exp, tmp_path / "a", jobs=1, zoo_dir=zoo_dir, log=lambda _: None)
    assert status["ran"] == ["Fast SAC seed 0"] and status["failed"] == ["Broken seed 0"]
    assert not (run_dir(tmp_path / "a", bad, 0) / DONE).exists()
    assert "| Broken | 0 |" in (tmp_path / "a" / "summary.md").read_text()
    # an identical finished run of another experiment folder is copied, not retrained
    exp.agents = [fast_agent()]
    status = run_experiment(
        exp, tmp_path / "b", jobs=1, zoo_dir=zoo_dir, reuse=[tmp_path / "a"], log=lambda _: None
    )
    assert status["reused"] == ["Fast SAC seed 0"] and status["ran"] == []


def test_a_run_made_with_other_zoo_hyperparameters_is_not_reused_and_is_named(tmp_path, zoo_dir):
    """The agent config is unchanged, its zoo entry is not (a new default): the old finished run is not
    copied as if identical, and one kept in the output folder is named in the log."""
    exp = fast_experiment()
    exp.seeds = 1
    run_experiment(exp, tmp_path / "a", jobs=1, zoo_dir=zoo_dir, log=lambda _: None)
    (zoo_dir / "fast.yml").write_text(ZOO_YAML.replace("net_arch=[8]", "net_arch=[6]"))
    status = run_experiment(
        exp, tmp_path / "b", jobs=1, zoo_dir=zoo_dir, reuse=[tmp_path / "a"], log=lambda _: None
    )
    assert status["reused"] == [] and status["ran"] == ["Fast SAC seed 0"]
    lines: list[str] = []
    status = run_experiment(exp, tmp_path / "a", jobs=1, zoo_dir=zoo_dir, log=lines.append)
    assert status["skipped"] == ["Fast SAC seed 0"]
    assert any("Fast SAC seed 0 finished with other hyperparameters" in line for line in lines)


def test_a_run_of_hp_overrides_its_zoo_entry_now_holds_is_reused_and_reuse_only_trains_nothing(
    tmp_path, zoo_dir
):
    """A run made with ``--hp`` values that became the zoo entry's default resolved the same hyperparameters:
    it is reused; an override of the env (a setting, not a hyperparameter) is not. ``train=False``
    (``--reuse-only``) gathers what it finds and trains nothing, naming the runs it did not find."""
    exp = fast_experiment()
    exp.seeds = 1
    apply_overrides(exp, parse_assignments(["policy_kwargs={net_arch: [6]}"]), {})
    run_experiment(exp, tmp_path / "a", jobs=1, zoo_dir=zoo_dir, log=lambda _: None)
    (zoo_dir / "fast.yml").write_text(ZOO_YAML.replace("net_arch=[8]", "net_arch=[6]"))
    new_default = fast_experiment()
    new_default.seeds = 1
    both = fast_experiment(new_default.agents[0], fast_agent("Other"))
    lines: list[str] = []
    status = run_experiment(
        both, tmp_path / "b", zoo_dir=zoo_dir, reuse=[tmp_path / "a"], log=lines.append, train=False, seeds=1
    )
    assert status["reused"] == ["Fast SAC seed 0"] and status["ran"] == []
    assert status["missing"] == ["Other seed 0"] and not run_dir(tmp_path / "b", both.agents[1], 0).exists()
    assert any("Other seed 0" in line and "not trained" in line for line in lines)
    # the same hyperparameters on another env setting are another run
    other_env = fast_experiment()
    apply_overrides(other_env, {"env_kwargs": {"g": 9.5}}, {})
    status = run_experiment(
        other_env,
        tmp_path / "c",
        zoo_dir=zoo_dir,
        reuse=[tmp_path / "a"],
        log=lambda _: None,
        train=False,
        seeds=1,
    )
    assert status["reused"] == [] and status["missing"] == ["Fast SAC seed 0"]
    # the command line: nothing to gather, nothing trained
    out = tmp_path / "d"
    args = ["reacher3d", "--agents", "DrQ PointNet", "--seeds", "1", "--out", str(out), "--reuse-only"]
    assert main(args) == 0
    assert not (out / "drq-pointnet").exists()


def test_a_grid_run_in_parts_keeps_one_summary(tmp_path, zoo_dir):
    """``--agents A`` then ``--agents B`` into one folder: the second summary still shows A's runs, and an
    agent of the experiment with no run in the folder (C) is left out, as it was not asked for."""
    full = fast_experiment(fast_agent("A"), fast_agent("B"), fast_agent("C"))
    full.seeds, out = 1, tmp_path / "grid"
    for label in ("A", "B"):
        part = fast_experiment(*[a for a in full.agents if a.label == label])
        part.seeds = 1
        run_experiment(part, out, jobs=1, zoo_dir=zoo_dir, log=lambda _: None, summary_agents=full.agents)
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["rows"]) == ["A", "B"]
    assert "| A | 1 | 200 |" in (out / "summary.md").read_text()


def test_finished_runs_without_their_monitor_file_are_summarised(tmp_path, zoo_dir):
    """A run restored from committed results (done.json and config.json only) beside a new one: the summary
    counts both seeds, the figure draws the run that has its monitor file."""
    exp = fast_experiment()
    out = tmp_path / "restored"
    run_experiment(exp, out, jobs=1, zoo_dir=zoo_dir, log=lambda _: None)
    (run_dir(out, exp.agents[0], 0) / "train.monitor.csv").unlink()
    run_experiment(exp, out, jobs=1, zoo_dir=zoo_dir, log=lambda _: None)  # both done: only the summary
    assert "| Fast SAC | 2 | 200 |" in (out / "summary.md").read_text()
    assert (out / "learning_curves.png").stat().st_size > 0


def test_parallel_jobs(tmp_path, zoo_dir):
    exp = fast_experiment()
    status = run_experiment(exp, tmp_path / "p", jobs=2, zoo_dir=zoo_dir, log=lambda _: None)
    assert sorted(status["ran"]) == ["Fast SAC seed 0", "Fast SAC seed 1"]


def test_cli_list_and_slug(capsys):
    assert main(["list"]) == 0
    text = capsys.readouterr().out
    assert "reacher3d" in text and "python -m sb3_pointcloud.experiments downsampling" in text
    assert slug("SAC RGB-D") == "sac-rgb-d"


def test_apply_overrides():
    from sb3_pointcloud.experiments.configs import apply_overrides, parse_assignments

    exp = get_experiment("reacher3d")
    hp = parse_assignments(["batch_size=64", "policy_kwargs={net_arch: [32]}"])
    apply_overrides(exp, hp, parse_assignments(["image_size=42"]))
    for agent in exp.agents:
        params, settings, _ = agent_hyperparams(agent)
        assert params["batch_size"] == 64 and params["policy_kwargs"]["net_arch"] == [32]
        assert settings["env_kwargs"]["image_size"] == 42
    assert EXPERIMENTS["reacher3d"].agents[0].overrides["batch_size"] == 32  # the registry is unchanged
    with pytest.raises(ValueError):
        parse_assignments(["oops"])


def test_reacher3d_agents_use_their_own_zoo_entries():
    """Each agent's zoo entry matches its observation mode (not a ``default`` entry of another mode)."""
    from sb3_pointcloud.experiments.hyperparams import DEFAULT_ZOO_DIR

    if not (DEFAULT_ZOO_DIR / "drq_pc.yml").exists() or not (DEFAULT_ZOO_DIR / "drq.yml").exists():
        pytest.skip("zoo files not present")
    for agent in [*EXPERIMENTS["reacher3d"].agents, *EXPERIMENTS["robustness"].agents]:
        hp, settings, source = agent_hyperparams(agent)
        mode = agent.env_id.split("-")[-2]
        assert source.endswith(f":{agent.env_id}"), source
        assert settings["env_kwargs"].get("obs_mode", mode) == mode
        assert (hp.get("augmentations", "on") is None) == agent.label.startswith("SAC")
        extractor = hp["policy_kwargs"].get("features_extractor_class")
        assert extractor == (
            "sparseconv" if "SparseConv" in agent.label else "cnn" if "RGB" in agent.label else "pointnet"
        )
        assert hp["learning_starts"] == 300 and hp["buffer_size"] == 10_000
        # the CPU-budget deviations, shared by all agents
        assert hp["batch_size"] == 32 and hp["policy_kwargs"]["net_arch"] == [256, 256]
        assert settings["env_kwargs"]["image_size"] == 42


def test_downsampling_env_split():
    pytest.importorskip("dm_control")
    from sb3_pointcloud.registry import make_env

    agent = EXPERIMENTS["downsampling"].agents[0]
    env = make_env(agent.env_id, agent.env_kwargs)
    obs, _ = env.reset(seed=0)
    # 512 points per frame, the paper's 3 frames (one-hot ids appended)
    assert obs.shape == (3 * 512, 6 + 3) and env.observation_space.shape == (3 * 512, 6 + 3)
    assert env.get_wrapper_attr("processor").sampler.targets == {"agent": 128, "ground": 384}
    env.close()


def test_temporal_experiments_cover_the_encoders_and_frame_counts(tmp_path):
    from sb3_pointcloud.experiments.runner import random_reference
    from sb3_pointcloud.registry import make_env

    exp = EXPERIMENTS["temporal"]
    frames = {}
    for agent in exp.agents:
        hp, _, _ = agent_hyperparams(agent)
        encoder = hp["policy_kwargs"].get("features_extractor_class")
        if agent.env_id.startswith("sb3_pointcloud/MovingReacher3D"):
            frames.setdefault(encoder, set()).add(agent.env_kwargs["frame_stack"])
    assert frames == {
        "cnn": {1, 2},
        "pointnet": {1, 2, 3},
        "pointnet_late": {1, 2, 3},
        "pointnet_motion": {1, 2, 3},
        "pointpatch_st": {1, 2, 3},
        "pointnet_keypoints": {1, 2, 3},
        None: {1, 2, 3},  # DrQ on the true state
    }
    # the state references learn with the point agents' RL settings: only the policy and augmentation differ
    by_label = {a.label: a for a in exp.agents}
    for state_label, point_label in [
        ("DrQ state 2 frames", "DrQ PointNet one-hot 2 frames"),
        ("Reacher3D DrQ state", "DrQ PointNet"),
    ]:
        (state_hp, state_settings, _), (point_hp, point_settings, _) = (
            agent_hyperparams(by_label[label]) for label in (state_label, point_label)
        )
        assert state_hp["policy"] == "MlpPolicy" and state_hp["augmentations"] is None
        assert state_hp["policy_kwargs"]["net_arch"] == point_hp["policy_kwargs"]["net_arch"]
        different = {"policy", "policy_kwargs", "augmentations"}
        assert {k: v for k, v in state_hp.items() if k not in different} == {
            k: v for k, v in point_hp.items() if k not in different
        }
        assert state_settings["n_timesteps"] == point_settings["n_timesteps"]
        env = make_env(by_label[state_label].env_id, state_settings["env_kwargs"])
        frames = state_settings["env_kwargs"].get("frame_stack", 1)
        assert env.observation_space.shape == (8 * frames,)
        env.close()
    assert "sb3_pointcloud.envs.moving_reacher3d:reference_returns" == exp.extra["reference_returns"]
    # the multi-step task builds (cartpole-balance is not a registered id) and stacks 3 frames
    cartpole = {a.label: a for a in EXPERIMENTS["temporal-cartpole-balance"].agents}
    agent = cartpole["DrQ PointNet one-hot 3 frames"]
    env = make_env(agent.env_id, agent_hyperparams(agent)[1]["env_kwargs"])
    assert env.observation_space.layout.frame_stack == 3 and env.observation_space.shape == (3 * (64 + 21), 9)
    env.close()
    # ... and the CNN the same 3 frames of RGB-D along channels, with the same batch and heads
    agent = cartpole["DrQ RGB-D CNN 3 frames"]
    hp, settings, _ = agent_hyperparams(agent)
    assert hp["policy_kwargs"]["features_extractor_class"] == "cnn" and hp["batch_size"] == 32
    env = make_env(agent.env_id, settings["env_kwargs"])
    assert env.observation_space.shape == (84, 84, 3 * 4)
    env.close()
    # the chase: 10-step episodes of 2 frames, its references scaled to returns
    chase = EXPERIMENTS["temporal-chase"]
    agent = next(a for a in chase.agents if a.label == "DrQ PointNet late fusion 2 frames")
    hp, settings, _ = agent_hyperparams(agent)
    assert hp["gamma"] == 0.9 and hp["policy_kwargs"]["features_extractor_class"] == "pointnet_late"
    env = make_env(agent.env_id, settings["env_kwargs"])
    assert env.observation_space.shape == (2 * 64, 8) and env.unwrapped.episode_steps == 10
    env.close()
    cnn = next(a for a in chase.agents if a.label == "DrQ RGB-D CNN 2 frames")
    hp, settings, _ = agent_hyperparams(cnn)
    assert hp["gamma"] == 0.9 and hp["policy_kwargs"]["features_extractor_class"] == "cnn"
    env = make_env(cnn.env_id, settings["env_kwargs"])
    assert env.observation_space.shape == (42, 42, 2 * 4) and env.unwrapped.episode_steps == 10
    env.close()
    assert set(random_reference(chase, tmp_path)) == {
        "random policy (1000 episodes)",
        "do nothing (zero action) (1000 episodes)",
        "best single-frame policy (zero velocity)",
        "oracle",
    }
    for task in ("cheetah-run", "walker-walk"):
        assert EXPERIMENTS[f"temporal-{task}"].gpu_sized


def test_the_restated_velocity_goal_is_one_experiment_of_the_temporal_agents_at_its_settings():
    """``temporal-restated``: the temporal experiment's 2-frame and static agents with ``batch_size=16
    gradient_steps=4 target_entropy=-15`` merged in, exactly as ``temporal --hp ...`` merges them (so those
    runs are reused), at 10k steps."""
    from sb3_pointcloud.experiments.catalogue.temporal import RESTATED_AGENTS

    restated = EXPERIMENTS["temporal-restated"]
    assert restated.timesteps == 10_000 and [a.label for a in restated.agents] == list(RESTATED_AGENTS)
    by_hand = get_experiment("temporal")
    apply_overrides(by_hand, parse_assignments(["batch_size=16", "gradient_steps=4", "target_entropy=-15"]))
    merged = {a.label: a.to_dict() for a in by_hand.agents}
    assert all(a.to_dict() == merged[a.label] for a in restated.agents)
    hp, _, _ = agent_hyperparams(restated.agents[0])
    assert (hp["batch_size"], hp["gradient_steps"], hp["target_entropy"]) == (16, 4, -15)
