"""Checkpoints and exact resume (sb3_pointcloud.common.checkpoints): a run killed with SIGKILL and resumed
ends with the bits of the run that was never interrupted; bad checkpoints give a clear error or a fall-back.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import signal
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import sb3_pointcloud  # noqa: F401
from sb3_pointcloud.common.checkpoints import (
    CHECKPOINTS,
    MANIFEST,
    CheckpointError,
    ResumableEnv,
    RunCheckpoint,
    capture_rng_state,
    checkpoint_dirs,
    latest_checkpoint,
    restore_rng_state,
)
from sb3_pointcloud.experiments.configs import DRQ_POINTNET, EXPERIMENTS
from sb3_pointcloud.experiments.hyperparams import DEFAULT_ZOO_DIR
from sb3_pointcloud.experiments.runner import DONE, MONITOR, RunSpec, execute

TINY_POINTNET = dict(
    learning_starts=20,
    batch_size=8,
    buffer_size=1000,
    policy_kwargs=dict(net_arch=[16], features_extractor_kwargs=dict(features_dim=16, mlp_dims=[8, 16])),
)

#: kills the process with SIGKILL at the given ``env.step`` call of its training env, then runs ``execute``
KILLER = textwrap.dedent(
    """
    import os, pickle, signal, sys
    from sb3_pointcloud.common import checkpoints
    from sb3_pointcloud.experiments.runner import execute

    spec = pickle.loads(open(sys.argv[1], "rb").read())
    kill_at, calls = int(sys.argv[2]), [0]
    step = checkpoints.ResumableEnv.step

    def killing_step(self, action):
        calls[0] += 1
        if calls[0] == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        return step(self, action)

    checkpoints.ResumableEnv.step = killing_step
    execute(spec)
    """
)


def reacher_spec(path: Path, timesteps: int = 120, every: int = 30) -> RunSpec:
    agent = dataclasses.replace(DRQ_POINTNET, overrides={**DRQ_POINTNET.overrides, **TINY_POINTNET})
    return RunSpec(
        agent=agent,
        seed=3,
        timesteps=timesteps,
        path=str(path),
        zoo_dir=str(DEFAULT_ZOO_DIR),
        eval_episodes=4,
        eval_every=0.25,
        info_keywords=("distance",),
        checkpoint_every=every,
    )


def dmc_spec(path: Path) -> RunSpec:
    """cartpole-swingup from 3-frame clouds: 125-step episodes, 300 steps, checkpoints every 100 steps (taken
    at the episode ends 125 and 250)."""
    label = "cartpole-swingup DrQ PointNet one-hot 3 frames"
    (agent,) = [a for a in EXPERIMENTS["planet-100k"].agents if a.label == label]
    overrides = {**agent.overrides, **TINY_POINTNET, "learning_starts": 50}
    agent = dataclasses.replace(agent, overrides=overrides, timesteps=None)
    return RunSpec(
        agent=agent,
        seed=1,
        timesteps=300,
        path=str(path),
        zoo_dir=str(DEFAULT_ZOO_DIR),
        eval_episodes=1,
        eval_every=0.5,
        checkpoint_every=100,
    )


def run(spec: RunSpec, tmp_path: Path, kill_at: int = 0) -> subprocess.CompletedProcess:
    """``execute(spec)`` in a fresh process (one torch thread), killed at its ``kill_at``-th env step."""
    spec_file = tmp_path / f"spec_{Path(spec.path).name}.pkl"
    spec_file.write_bytes(pickle.dumps(spec))
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, "-c", KILLER, str(spec_file), str(kill_at)], env=env, capture_output=True, text=True
    )


def monitor_rows(path: Path) -> list[tuple[str, str]]:
    """The monitor's (return, length) rows; its ``t`` column is wall time."""
    lines = (path / MONITOR).read_text().splitlines()[2:]
    return [tuple(line.split(",")[:2]) for line in lines]  # type: ignore[misc]


def assert_same_run(resumed: Path, straight: Path) -> None:
    """The same final weights (every tensor of the policy, its optimizers' states included), evaluations and
    monitor rows."""
    from stable_baselines3.common.save_util import load_from_zip_file

    _, params_a, _ = load_from_zip_file(resumed / "model.zip")
    _, params_b, _ = load_from_zip_file(straight / "model.zip")
    assert params_a.keys() == params_b.keys()
    for name in params_a:
        flat_a, flat_b = _tensors(params_a[name]), _tensors(params_b[name])
        assert len(flat_a) == len(flat_b) and all(
            th.equal(x, y) for x, y in zip(flat_a, flat_b, strict=True)
        ), name
    with np.load(resumed / "evaluations.npz") as a, np.load(straight / "evaluations.npz") as b:
        assert a.files == b.files
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert monitor_rows(resumed) == monitor_rows(straight)
    done_a, done_b = json.loads((resumed / DONE).read_text()), json.loads((straight / DONE).read_text())
    for key in ("final_train_return", "eval_return", "eval_distance"):
        if key in done_b:
            assert done_a[key] == done_b[key], key


def _tensors(value) -> list[th.Tensor]:
    if isinstance(value, th.Tensor):
        return [value]
    if isinstance(value, dict):
        return [t for k in sorted(value, key=str) for t in _tensors(value[k])]
    if isinstance(value, list | tuple):
        return [t for v in value for t in _tensors(v)]
    return [th.tensor(float(value))] if isinstance(value, int | float) else []


@pytest.fixture(scope="module")
def straight_reacher(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("straight")
    proc = run(reacher_spec(tmp / "run"), tmp)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return tmp / "run"


@pytest.mark.parametrize("kill_at", [61, 77])  # right after the checkpoint at step 60; between two
def test_reacher3d_killed_and_resumed_ends_as_the_run_never_interrupted(straight_reacher, tmp_path, kill_at):
    spec = reacher_spec(tmp_path / "run")
    killed = run(spec, tmp_path, kill_at)
    assert killed.returncode == -signal.SIGKILL
    assert not (tmp_path / "run" / DONE).exists()
    assert [int(p.name.split("_")[1]) for p in checkpoint_dirs(spec.path)] == [60, 30]  # the last two kept
    resumed = run(spec, tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "resuming from the checkpoint at step 60" in resumed.stdout
    done = json.loads((tmp_path / "run" / DONE).read_text())
    assert done["resumed_from"] == [60]
    assert json.loads((tmp_path / "run" / "config.json").read_text())["resumed_from"] == [60]
    assert not (tmp_path / "run" / CHECKPOINTS).exists()  # a finished run keeps none
    assert_same_run(tmp_path / "run", straight_reacher)


@pytest.mark.slow
def test_dmc_killed_inside_an_episode_and_at_its_end_resumes_exactly(tmp_path):
    """cartpole-swingup, 125-step episodes: killed at step 200 (inside the second episode: resumed from the
    checkpoint at its start, 125) and, on the resumed run, in the step that ends the second episode (250:
    resumed from 125 again, the checkpoint at 250 not yet written), then right after the checkpoint at 250."""
    straight = run(dmc_spec(tmp_path / "straight"), tmp_path)
    assert straight.returncode == 0, straight.stderr[-3000:]
    spec = dmc_spec(tmp_path / "run")
    assert run(spec, tmp_path, kill_at=200).returncode == -signal.SIGKILL
    assert [int(p.name.split("_")[1]) for p in checkpoint_dirs(spec.path)] == [125]
    assert run(spec, tmp_path, kill_at=250 - 125).returncode == -signal.SIGKILL  # its 125th step: step 250
    assert [int(p.name.split("_")[1]) for p in checkpoint_dirs(spec.path)] == [125]
    assert run(spec, tmp_path, kill_at=251 - 125).returncode == -signal.SIGKILL  # just after the one at 250
    assert [int(p.name.split("_")[1]) for p in checkpoint_dirs(spec.path)] == [250, 125]
    resumed = run(spec, tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert json.loads((tmp_path / "run" / DONE).read_text())["resumed_from"] == [125, 125, 250]
    assert_same_run(tmp_path / "run", tmp_path / "straight")


def test_env_rng_state_round_trip_restores_the_episode_start():
    """The states of every RNG of a DMC point-cloud env (its np_random, the task's RandomState, the cloud
    sampler's generator, whether the task was seeded) make a new env start the same episode."""
    make = lambda: ResumableEnv(gym.make("sb3_pointcloud/dmc-cartpole-swingup-pointcloud-v0"))  # noqa: E731
    env = make()
    env.reset(seed=5)
    env.step(env.action_space.sample())
    first, _ = env.reset()
    saved = env.pre_reset_rng
    assert saved is not None and any(kind == "random_state" for kind, _ in saved.values())
    assert any(path[-1] == "_task_seeded" for path in saved)
    again = make()
    assert not np.array_equal(again.reset(seed=6)[0], first)
    np.testing.assert_array_equal(again.replay_reset(saved, {}), first)
    state = capture_rng_state(env)
    second = env.reset()[0]
    restore_rng_state(env, state)
    np.testing.assert_array_equal(env.reset()[0], second)


# --- bad checkpoints: a clear error or the previous one, never a crash or a silent restart ----------------


@pytest.fixture(scope="module")
def killed_reacher(tmp_path_factory):
    """A Reacher3D run killed at step 77: checkpoints at 30 and 60."""
    tmp = tmp_path_factory.mktemp("killed")
    spec = reacher_spec(tmp / "run")
    assert run(spec, tmp, kill_at=77).returncode == -signal.SIGKILL
    return spec


def copy_run(spec: RunSpec, tmp_path: Path) -> RunSpec:
    import shutil

    shutil.copytree(spec.path, tmp_path / "run")
    return dataclasses.replace(spec, path=str(tmp_path / "run"))


@pytest.mark.parametrize("damage", ["truncated", "corrupt", "no manifest", "bad json", "other version"])
def test_a_bad_last_checkpoint_falls_back_to_the_previous_one_with_a_warning(
    killed_reacher, tmp_path, damage
):
    spec = copy_run(killed_reacher, tmp_path)
    newest = checkpoint_dirs(spec.path)[0]
    if damage == "truncated":
        buffer = newest / "replay_buffer.pkl"
        buffer.write_bytes(buffer.read_bytes()[:100])
    elif damage == "corrupt":
        model = newest / "model.zip"
        data = bytearray(model.read_bytes())
        data[len(data) // 2] ^= 0xFF
        model.write_bytes(bytes(data))
    elif damage == "no manifest":
        (newest / MANIFEST).unlink()
    elif damage == "bad json":
        (newest / MANIFEST).write_text("{not json")
    else:
        manifest = json.loads((newest / MANIFEST).read_text())
        manifest["versions"]["sb3_pointcloud"] = "0.0.1"
        (newest / MANIFEST).write_text(json.dumps(manifest))
    with pytest.warns(RuntimeWarning, match="Skipping checkpoint"):
        folder, manifest = latest_checkpoint(spec.path)
    assert manifest["step"] == 30 and folder.name == "step_000000030"


def test_every_checkpoint_bad_is_a_clear_error_not_a_restart(killed_reacher, tmp_path):
    spec = copy_run(killed_reacher, tmp_path)
    for folder in checkpoint_dirs(spec.path):
        (folder / "state.pkl").write_bytes(b"")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(CheckpointError, match="No checkpoint of this run can be resumed"):
            execute(spec)
    assert (Path(spec.path) / MONITOR).exists()  # nothing was wiped


def test_a_checkpoint_of_another_config_is_refused(killed_reacher, tmp_path):
    spec = copy_run(killed_reacher, tmp_path)
    other = dataclasses.replace(spec, seed=4)
    with pytest.raises(CheckpointError, match="another run config"):
        execute(other)
    assert checkpoint_dirs(spec.path)  # kept


def test_an_unfinished_checkpoint_write_is_ignored(tmp_path):
    """A folder whose write was cut off (``.tmp``, or without its manifest) is never read as a checkpoint."""
    (tmp_path / CHECKPOINTS / "step_000000010.tmp").mkdir(parents=True)
    assert latest_checkpoint(tmp_path) is None
    (tmp_path / CHECKPOINTS / "step_000000020").mkdir()
    with pytest.warns(RuntimeWarning, match="no checkpoint.json"), pytest.raises(CheckpointError):
        latest_checkpoint(tmp_path)


def test_checkpoint_keep_and_period_are_checked(tmp_path):
    from sb3_pointcloud.common.checkpoints import CheckpointCallback

    with pytest.raises(ValueError, match="keep"):
        RunCheckpoint(tmp_path, {}, keep=0)
    with pytest.raises(ValueError, match="every"):
        CheckpointCallback(RunCheckpoint(tmp_path, {}), every=0)


# --- the main job -----------------------------------------------------------------------------------------

MAIN_KILLER = KILLER.replace(
    "from sb3_pointcloud.experiments.runner import execute", "from sb3_pointcloud.main import main"
)
MAIN_KILLER = MAIN_KILLER.replace('spec = pickle.loads(open(sys.argv[1], "rb").read())\n', "")
MAIN_KILLER = MAIN_KILLER.replace("execute(spec)", "main(sys.argv[3:])")
MAIN_ARGS = [
    "--timesteps", "120", "--learning-starts", "20", "--eval-episodes", "10", "--no-progress-bar",
    "--batch-size", "8", "--net-arch", "16", "--checkpoint-every", "30",
]  # fmt: skip


def run_main(output: Path, kill_at: int = 0, *extra: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    command = [
        sys.executable,
        "-c",
        MAIN_KILLER,
        "-",
        str(kill_at),
        *MAIN_ARGS,
        *extra,
        "--output",
        str(output),
    ]
    return subprocess.run(command, env=env, capture_output=True, text=True)


def test_the_main_job_killed_and_run_again_continues_exactly(tmp_path):
    from stable_baselines3.common.save_util import load_from_zip_file

    assert run_main(tmp_path / "straight").returncode == 0
    assert run_main(tmp_path / "run", 77).returncode == -signal.SIGKILL
    # other arguments: refused, nothing lost
    refused = run_main(tmp_path / "run", 0, "--seed", "1")
    assert refused.returncode == 1 and "another run config" in refused.stderr and "--fresh" in refused.stderr
    resumed = run_main(tmp_path / "run")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "resuming the interrupted run from its checkpoint at step 60" in resumed.stdout
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    straight = json.loads((tmp_path / "straight" / "summary.json").read_text())
    assert summary["resumed_from"] == 60 and summary["final_mean_distance"] == straight["final_mean_distance"]
    _, a, _ = load_from_zip_file(tmp_path / "run" / "drq_reacher3d.zip")
    _, b, _ = load_from_zip_file(tmp_path / "straight" / "drq_reacher3d.zip")
    assert all(th.equal(x, y) for x, y in zip(_tensors(a), _tensors(b), strict=True))
    assert monitor_rows(tmp_path / "run") == monitor_rows(tmp_path / "straight")
    assert not (tmp_path / "run" / CHECKPOINTS).exists()
