"""RL Zoo + Optuna integration (issue 6): install hook, zoo commands, samplers, distributed studies.

The zoo commands run in fresh subprocesses, as users run them, on a tiny point-cloud env written to a
temporary module (``--gym-packages``) and with tiny budgets. The PostgreSQL tests start a real server from
Debian's ``postgresql`` binaries in a temporary cluster (skipped, with the reason, when they are missing).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import sysconfig
import tempfile
import textwrap
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path

import pytest

optuna = pytest.importorskip("optuna")
pytest.importorskip("rl_zoo3")

ROOT = Path(__file__).resolve().parents[1]
PG_BIN = Path(os.environ.get("SB3PC_PG_BIN", "/usr/lib/postgresql/15/bin"))

ENV_MODULE = '''
"""A tiny point-cloud env for the zoo tests: reward -|a - mean xyz[:2]|, episodes of 5 steps."""
import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_pointcloud.pointcloud.layout import PointCloudBox, PointCloudLayout


class TinyCloudEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, num_points: int = 32, render_mode=None):
        layout = PointCloudLayout(("x", "y", "z", "r", "g", "b"), num_points, 1)
        self.observation_space = PointCloudBox(layout)
        self.action_space = spaces.Box(-1, 1, (2,), np.float32)
        self.num_points, self.render_mode, self._t = num_points, render_mode, 0

    def _obs(self):
        cloud = self.np_random.uniform(0, 1, (self.num_points, 6)).astype(np.float32)
        cloud[:, :3] = cloud[:, :3] * 2 - 1
        self._cloud = cloud
        return cloud

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action):
        reward = -float(np.abs(np.asarray(action) - self._cloud[:, :2].mean(axis=0)).sum())
        self._t += 1
        return self._obs(), reward, False, self._t >= 5, {}

    def render(self):
        return np.zeros((16, 16, 3), np.uint8)


gym.register("sb3_pointcloud/ZooTinyCloud-v0", entry_point=TinyCloudEnv)
'''

# Tiny DrQ: the YAML num_points (16) differs from the env default (32), so an eval env built without the
# YAML env_kwargs (RL Zoo 2.9 does that) would have the wrong observation shape.
CONF = """
sb3_pointcloud/ZooTinyCloud-v0:
  env_kwargs:
    num_points: 16
  n_timesteps: 200
  policy: PointCloudPolicy
  learning_starts: 50
  batch_size: 16
  buffer_size: 1000
  augmentations: shift+rotate
  policy_kwargs: "dict(features_extractor_class='pointnet',
    features_extractor_kwargs=dict(features_dim=8, mlp_dims=[8, 8]), net_arch=[16, 16])"
"""


@pytest.fixture
def zoo_dir(tmp_path: Path) -> Path:
    (tmp_path / "zoo_tiny_env.py").write_text(ENV_MODULE)
    (tmp_path / "tiny.yml").write_text(CONF)
    return tmp_path


def _env(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    env.pop("SB3PC_ZOO_HOOK", None)
    env.update(extra or {})
    return env


def _run(args: list[str], cwd: Path, timeout: float = 120, env: dict[str, str] | None = None) -> str:
    """Run ``python <args>`` in ``cwd`` (a fresh interpreter); return its output, fail with it on error."""
    proc = subprocess.run(
        [sys.executable, *args],
        cwd=cwd,
        env=_env({"PYTHONPATH": str(cwd), **(env or {})}),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"python {' '.join(args)} failed ({proc.returncode}):\n{out[-4000:]}"
    return out


TRAIN = [
    "--algo",
    "drq_pc",
    "--env",
    "sb3_pointcloud/ZooTinyCloud-v0",
    "--gym-packages",
    "zoo_tiny_env",
    "--conf-file",
    "tiny.yml",
]
TRAIN += ["-f", "logs", "--seed", "0", "--num-threads", "1"]
OPTIMIZE = [*TRAIN, "-optimize", "--n-evaluations", "2", "--eval-episodes", "2", "--no-optim-plots"]
OPTIMIZE += ["--sampler", "random", "--pruner", "median", "--n-startup-trials", "1", "-n", "100"]


# ---------------------------------------------------------------------------------------------- hook
def test_hook_is_installed_and_dormant() -> None:
    """The .pth is in site-packages; an interpreter start imports neither torch nor RL Zoo."""
    site_packages = Path(sysconfig.get_paths()["purelib"])
    assert (
        site_packages / "sb3_pointcloud_zoo_hook.pth"
    ).read_text().strip() == "import sb3_pointcloud_zoo_hook"
    code = "import sys; print(*(m in sys.modules for m in ('sb3_pointcloud_zoo_hook', 'torch', 'rl_zoo3')))"
    assert _run(["-c", code], ROOT).split() == ["True", "False", "False"]


def test_hook_registers_on_rl_zoo3_import() -> None:
    code = textwrap.dedent(
        """
        import gymnasium as gym
        import rl_zoo3
        from rl_zoo3.exp_manager import ExperimentManager
        from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
        from sb3_pointcloud.drq import DrQ
        assert rl_zoo3.ALGOS["drq_pc"] is DrQ and rl_zoo3.ALGOS["drq"] is DrQ
        assert "drq_pc" in HYPERPARAMS_SAMPLER and "drq_pc" in HYPERPARAMS_CONVERTER
        assert getattr(ExperimentManager.objective, "_sb3_pointcloud_patched", False)
        assert "sb3_pointcloud/Reacher3D-v0" in gym.registry
        print("ok")
        """
    )
    assert _run(["-c", code], ROOT).strip().endswith("ok")
    # Opt-out: the hook stays out of the way
    code = "import rl_zoo3; print('drq_pc' in rl_zoo3.ALGOS)"
    assert _run(["-c", code], ROOT, env={"SB3PC_ZOO_HOOK": "0"}).strip().endswith("False")


# ------------------------------------------------------------------------------------------ samplers
def test_structure_sampler_merges_policy_kwargs_and_env_kwargs() -> None:
    from sb3_pointcloud.pointcloud.layout import PointCloudBox, PointCloudLayout
    from sb3_pointcloud.zoo.hyperparams_opt import (
        POINTNET_ARCHS,
        convert_drq_pc_params,
        sample_drq_pc_params,
        sample_drq_pc_structure,
    )

    space = PointCloudBox(PointCloudLayout(("x", "y", "z", "r", "g", "b"), 128, 1))
    base = {
        "policy_kwargs": {
            "features_extractor_class": "pointnet",
            "features_extractor_kwargs": {"features_dim": 128},
        },
        "learning_rate": 1e-3,
    }
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(5):
        trial = study.ask()
        flat = sample_drq_pc_params(trial, 3, 1, {})
        hyperparams, env_kwargs = sample_drq_pc_structure(
            trial, space, base, "sb3_pointcloud/Reacher3D-v0", {"num_points": 128}
        )
        extractor_kwargs = hyperparams["policy_kwargs"]["features_extractor_kwargs"]
        assert extractor_kwargs["features_dim"] == 128  # YAML value kept
        assert extractor_kwargs["mlp_dims"] == POINTNET_ARCHS[trial.params["pointnet_arch"]]
        assert env_kwargs["num_points"] == int(128 * trial.params["num_points_factor"])
        assert set(flat) == {"learning_rate", "batch_size", "tau", "encoder_tau"}
        assert convert_drq_pc_params(trial.params) == flat
        assert base["policy_kwargs"]["features_extractor_kwargs"] == {"features_dim": 128}  # not modified
        study.tell(trial, 0.0)


# ------------------------------------------------------------------------------------ zoo commands
def test_train_enjoy_record_video(zoo_dir: Path) -> None:
    """The RL Zoo scripts, unchanged, through the hook; evaluation uses the YAML env_kwargs."""
    out = _run(["-m", "rl_zoo3.train", *TRAIN, "--eval-freq", "100", "--eval-episodes", "2"], zoo_dir)
    assert "Saving to logs/drq_pc/sb3_pointcloud-ZooTinyCloud-v0_1" in out
    assert (zoo_dir / "logs/drq_pc/sb3_pointcloud-ZooTinyCloud-v0_1/evaluations.npz").is_file()
    args = ["--algo", "drq_pc", "--env", "sb3_pointcloud/ZooTinyCloud-v0", "-f", "logs"]
    _run(["-m", "rl_zoo3.enjoy", *args, "--gym-packages", "zoo_tiny_env", "-n", "10", "--no-render"], zoo_dir)
    # record_video has no --gym-packages: import the env module, then run the script unchanged
    (zoo_dir / "record.py").write_text(
        "import runpy, sys, zoo_tiny_env\n"
        "sys.argv = ['record_video', *sys.argv[1:]]\n"
        "runpy.run_module('rl_zoo3.record_video', run_name='__main__')\n"
    )
    _run(["record.py", *args, "-n", "10", "-o", "videos"], zoo_dir)
    assert list((zoo_dir / "videos").glob("*.mp4"))


@pytest.mark.parametrize(
    "algo,params",
    [
        ("ppo", ["n_envs:2", "n_steps:32", "batch_size:32", "n_epochs:1"]),
        ("tqc", ["learning_starts:32", "batch_size:16"]),
    ],
)
def test_shipped_ppo_and_tqc_files_train_reacher3d(tmp_path: Path, algo: str, params: list[str]) -> None:
    """The literal ``python -m rl_zoo3.train --algo ppo|tqc --env sb3_pointcloud/Reacher3D-v0 --conf-file
    zoo_hyperparams/<algo>.yml`` (stock RL Zoo algorithms, our alias and env), at a tiny budget."""
    conf = Path(__file__).resolve().parents[1] / "zoo_hyperparams" / f"{algo}.yml"
    args = [
        "-m",
        "rl_zoo3.train",
        "--algo",
        algo,
        "--env",
        "sb3_pointcloud/Reacher3D-v0",
        "--conf-file",
        str(conf),
    ]
    out = _run(
        [*args, "-n", "64", "--eval-freq", "-1", "-f", "logs", "-params", *params], tmp_path, timeout=300
    )
    assert f"Saving to logs/{algo}/sb3_pointcloud-Reacher3D-v0_1" in out
    model = tmp_path / f"logs/{algo}/sb3_pointcloud-Reacher3D-v0_1/sb3_pointcloud-Reacher3D-v0.zip"
    assert model.is_file()


def train_shipped_entry(tmp_path: Path, conf_file: str, env_id: str, *params: str):
    """``python -m rl_zoo3.train --algo drq_pc --env ENV_ID --conf-file zoo_hyperparams/CONF_FILE`` with a
    tiny budget (and ``-params``); the saved agent, loaded back."""
    from sb3_pointcloud import DrQ

    conf = ROOT / "zoo_hyperparams" / conf_file
    args = ["-m", "rl_zoo3.train", "--algo", "drq_pc", "--env", env_id, "--conf-file", str(conf)]
    params = ("-params", "learning_starts:16", "batch_size:8", *params)
    out = _run([*args, "-n", "24", "--eval-freq", "-1", "-f", "logs", *params], tmp_path, timeout=300)
    name = env_id.replace("/", "-")
    assert f"Saving to logs/drq_pc/{name}_1" in out
    return DrQ.load(tmp_path / f"logs/drq_pc/{name}_1/{name}.zip")


def test_shipped_drq_pc_file_trains_the_velocity_task_with_late_fusion(tmp_path: Path) -> None:
    """drq_pc.yml picks the temporal encoder by name: the saved agent encodes 2 frames with late fusion."""
    from sb3_pointcloud.common.temporal import LateFusionPointNetExtractor

    model = train_shipped_entry(tmp_path, "drq_pc.yml", "sb3_pointcloud/MovingReacher3D-v0")
    extractor = model.policy.actor.features_extractor
    assert isinstance(extractor, LateFusionPointNetExtractor)
    assert extractor.layout.frame_stack == 2


def test_shipped_sparseconv_file_trains_reacher3d_with_the_paper_code_network(tmp_path: Path) -> None:
    """drq_pc_sparseconv.yml: the saved agent encodes with the released strided SparseCNN."""
    from sb3_pointcloud.common.sparse_conv import StridedConv3d
    from sb3_pointcloud.common.torch_layers import SparseConvExtractor

    policy = "policy_kwargs:" + TINY_SPARSE_POLICY
    model = train_shipped_entry(tmp_path, "drq_pc_sparseconv.yml", "sb3_pointcloud/Reacher3D-v0", policy)
    extractor = model.policy.actor.features_extractor
    assert isinstance(extractor, SparseConvExtractor) and extractor.arch == "paper_code"
    assert all(isinstance(conv, StridedConv3d) for conv in extractor.convs)


#: the zoo entry's network with small heads (the test times the command, not the paper's 1024 x 1024 MLPs)
TINY_SPARSE_POLICY = (
    "dict(features_extractor_class='sparseconv', features_extractor_kwargs=dict(arch='paper_code', "
    "features_dim=128, voxel_size=0.75), net_arch=[32, 32])"
)


def test_shipped_pointpatch_file_trains_the_velocity_task_with_pointpatch_st(tmp_path: Path) -> None:
    """drq_pc_pointpatch.yml: the saved agent attends over the patches of its 2 frames."""
    from sb3_pointcloud.common.pointpatch import SpatioTemporalPointPatchExtractor

    model = train_shipped_entry(tmp_path, "drq_pc_pointpatch.yml", "sb3_pointcloud/MovingReacher3D-v0")
    extractor = model.policy.actor.features_extractor
    assert isinstance(extractor, SpatioTemporalPointPatchExtractor) and extractor.layout.frame_stack == 2


def test_save_freq_and_i_continue_a_run_with_its_checkpoints_replay_buffer(zoo_dir: Path) -> None:
    """``--save-freq 40 --save-replay-buffer``: every checkpoint gets its replay buffer; ``-i`` on the first
    one continues from that model and that buffer, not the end-of-run buffer (80 transitions). SB3's
    ``CheckpointCallback`` saves in ``on_step``, before the step's own transition is stored: 39 of them."""
    import pickle

    _run(["-m", "rl_zoo3.train", *TRAIN, "-n", "80", "--save-freq", "40", "--save-replay-buffer"], zoo_dir)
    run = zoo_dir / "logs" / "drq_pc" / "sb3_pointcloud-ZooTinyCloud-v0_1"
    assert (run / "rl_model_40_steps.zip").exists() and (run / "rl_model_replay_buffer_40_steps.pkl").exists()
    out = _run(
        [
            "-m",
            "rl_zoo3.train",
            *TRAIN,
            "-n",
            "40",
            "--save-replay-buffer",
            "-i",
            str(run / "rl_model_40_steps.zip"),
        ],
        zoo_dir,
    )
    assert (
        "Loading the replay buffer of this checkpoint" in out and "rl_model_replay_buffer_40_steps.pkl" in out
    )
    continued = zoo_dir / "logs" / "drq_pc" / "sb3_pointcloud-ZooTinyCloud-v0_2" / "replay_buffer.pkl"
    with open(continued, "rb") as f:
        assert pickle.load(f).size() == 39 + 40  # the checkpoint's transitions, then the new ones


def test_explicit_entry_without_hook(zoo_dir: Path) -> None:
    """``python -m sb3_pointcloud.zoo train`` registers by itself (hook disabled)."""
    out = _run(
        ["-m", "sb3_pointcloud.zoo", "train", *TRAIN, "--eval-freq", "-1"],
        zoo_dir,
        env={"SB3PC_ZOO_HOOK": "0"},
    )
    assert "Saving to logs/drq_pc/sb3_pointcloud-ZooTinyCloud-v0_1" in out


def test_optimize_journal_storage(zoo_dir: Path) -> None:
    """``-optimize`` with our sampler, median pruner and RL Zoo's single-machine JournalStorage file."""
    storage = str(zoo_dir / "study.log")
    _run(
        ["-m", "rl_zoo3.train", *OPTIMIZE, "--n-trials", "2", "--storage", storage, "--study-name", "s"],
        zoo_dir,
    )
    backend = optuna.storages.journal.JournalFileBackend(storage)
    study = optuna.load_study(study_name="s", storage=optuna.storages.JournalStorage(backend))
    trials = study.get_trials(states=[optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED])
    assert len(trials) == 2
    for trial in trials:
        assert {"learning_rate", "batch_size", "tau", "encoder_tau", "augmentation", "pointnet_arch"} <= set(
            trial.params
        )
        assert "num_points_factor" in trial.params  # the env takes num_points: searched as an env kwarg
    assert list(
        (zoo_dir / "logs/drq_pc").glob(
            "report_sb3_pointcloud-ZooTinyCloud-v0_2-trials-100-random-median_*.csv"
        )
    )
    # Train with the parameters of a trial (RL Zoo skips --trial-id 0), structure parameters included
    from_trial = [
        "-n",
        "60",
        "--eval-freq",
        "-1",
        "--storage",
        storage,
        "--study-name",
        "s",
        "--trial-id",
        "1",
    ]
    out = _run(["-m", "rl_zoo3.train", *TRAIN, *from_trial], zoo_dir)
    assert f"Structure parameters of trial 1: {study.trials[1].params}" in out


# --------------------------------------------------------------------------------------- PostgreSQL
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def postgres_url() -> Iterator[str]:
    """A throw-away PostgreSQL 15 cluster on a free loopback port (as user ``postgres`` when run as root)."""
    if not all((PG_BIN / name).is_file() for name in ("initdb", "pg_ctl", "postgres")):
        pytest.skip(f"PostgreSQL server binaries not found in {PG_BIN} (Debian package 'postgresql')")
    pytest.importorskip("psycopg2")
    as_user: list[str] = []
    data = Path(tempfile.mkdtemp(prefix="sb3pc-pg-"))
    if os.geteuid() == 0:  # postgres refuses to run as root
        as_user = ["runuser", "-u", "postgres", "--"]
        shutil.chown(data, "postgres")
    port = _free_port()
    db, log = str(data / "db"), str(data / "server.log")
    subprocess.run(
        [*as_user, str(PG_BIN / "initdb"), "-D", db, "-A", "trust", "-U", "postgres"],
        check=True,
        capture_output=True,
    )
    options = f"-p {port} -k {data} -c listen_addresses=127.0.0.1 -c fsync=off"
    # pg_ctl -w: returns once the server accepts connections; stop -m fast below
    subprocess.run(
        [*as_user, str(PG_BIN / "pg_ctl"), "-D", db, "-o", options, "-l", log, "-w", "-t", "60", "start"],
        check=True,
        capture_output=True,
    )
    try:
        yield f"postgresql+psycopg2://postgres@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run(
            [*as_user, str(PG_BIN / "pg_ctl"), "-D", db, "-m", "fast", "-w", "stop"], capture_output=True
        )
        shutil.rmtree(data, ignore_errors=True)


def _study_trials(url: str, name: str) -> list:
    return optuna.load_study(study_name=name, storage=url).get_trials(deepcopy=False)


def _popen(args: list[str], cwd: Path, env: dict[str, str] | None = None) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, *args],
        cwd=cwd,
        env=_env({"PYTHONPATH": str(cwd), **(env or {})}),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


@pytest.mark.slow
def test_postgres_two_workers_share_a_study(zoo_dir: Path, postgres_url: str) -> None:
    """Two concurrent ``-optimize`` workers contribute trials to one PostgreSQL study."""
    args = [
        "-m",
        "rl_zoo3.train",
        *OPTIMIZE,
        "--n-trials",
        "2",
        "--storage",
        postgres_url,
        "--study-name",
        "two",
    ]
    # Create the study first, so both workers load it (as on a cluster)
    optuna.create_study(study_name="two", storage=postgres_url, direction="maximize")
    workers = [_popen([*args, "--seed", str(seed)], zoo_dir) for seed in (1, 2)]
    try:
        outputs = [w.communicate(timeout=300)[0] for w in workers]
    finally:
        for worker in workers:
            if worker.poll() is None:
                worker.kill()
    for worker, out in zip(workers, outputs, strict=True):
        assert worker.returncode == 0, out[-4000:]
    trials = _study_trials(postgres_url, "two")
    done = [
        t for t in trials if t.state in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    ]
    assert len(done) == 4, [t.state for t in trials]
    # Both workers' trials have heartbeats (our RDB storage) and our search space
    assert all("augmentation" in t.params for t in done)


@pytest.mark.slow
def test_postgres_killed_worker_trial_fails_and_is_retried(zoo_dir: Path, postgres_url: str) -> None:
    """A worker killed mid-trial: its trial becomes FAIL through the heartbeat and is re-queued; the study
    goes on with another worker."""
    name = "killed"
    heartbeat = {"SB3PC_OPTUNA_HEARTBEAT": "1", "SB3PC_OPTUNA_GRACE_PERIOD": "3"}
    long_trial = [
        "-m",
        "rl_zoo3.train",
        *OPTIMIZE,
        "--n-trials",
        "1",
        "--storage",
        postgres_url,
        "--study-name",
        name,
    ]
    victim = _popen([*long_trial, "-n", "1000000"], zoo_dir, env=heartbeat)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            try:
                if any(t.state == optuna.trial.TrialState.RUNNING for t in _study_trials(postgres_url, name)):
                    break
            except KeyError:  # study not created yet
                pass
            assert victim.poll() is None, victim.communicate()[0][-4000:]
            time.sleep(0.5)
        else:
            pytest.fail("the worker never started a trial")
        time.sleep(2)  # a few heartbeats
    finally:
        victim.kill()  # SIGKILL: no cleanup, as with a lost machine
        victim.wait()
    time.sleep(4)  # > grace period
    # Another worker, through the explicit entry and its options, continues the study
    survivor = [*long_trial[2:], "-n", "100", "--heartbeat-interval", "1", "--grace-period", "3"]
    _run(["-m", "sb3_pointcloud.zoo", "train", *survivor], zoo_dir, timeout=180)
    trials = sorted(_study_trials(postgres_url, name), key=lambda t: t.number)
    assert trials[0].state == optuna.trial.TrialState.FAIL
    assert trials[1].system_attrs.get("failed_trial") == 0  # the retry of trial 0, same parameters
    assert trials[1].params == trials[0].params
    assert trials[1].state in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)


# ---------------------------------------------------------------------------------------- packaging
def _source_copy(dst: Path) -> Path:
    """The project sources in ``dst`` (builds write build/ and *.egg-info next to pyproject.toml)."""
    ignore = shutil.ignore_patterns(
        ".git", ".venv", "build", "dist", "logs", "*.egg-info", ".*cache", "__pycache__"
    )
    shutil.copytree(ROOT, dst, ignore=ignore)
    return dst


@pytest.mark.slow
def test_editable_wheel_ships_the_hook(tmp_path: Path) -> None:
    """``pip install -e .`` (PEP 660 editable wheel) also installs the .pth."""
    src = _source_copy(tmp_path / "src")
    code = f"from setuptools import build_meta; print(build_meta.build_editable({str(tmp_path)!r}))"
    _run(["-c", code], src)
    (wheel,) = tmp_path.glob("sb3_pointcloud-*.editable-*.whl")
    assert "sb3_pointcloud_zoo_hook.pth" in zipfile.ZipFile(wheel).namelist()


@pytest.mark.slow
def test_wheel_ships_the_hook(tmp_path: Path) -> None:
    """A regular wheel has the .pth and the hook module at its root, and the .pth works from site-packages."""
    src = _source_copy(tmp_path / "src")
    pip_wheel = ["pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path), str(src)]
    subprocess.run(
        [sys.executable, "-m", *pip_wheel],
        check=True,
        capture_output=True,
        timeout=300,
    )
    (wheel,) = tmp_path.glob("sb3_pointcloud-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "sb3_pointcloud_zoo_hook.pth" in names and "sb3_pointcloud_zoo_hook.py" in names
    site = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site), str(wheel)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    # No site processing except the wheel's directory: only its .pth can install the hook
    venv_site = sysconfig.get_paths()["purelib"]
    code = (
        f"import sys, site; sys.path.append({venv_site!r}); site.addsitedir({str(site)!r}); "
        "import sb3_pointcloud_zoo_hook as h, rl_zoo3, sb3_pointcloud; "
        "print(h.__file__, sb3_pointcloud.__file__, 'drq_pc' in rl_zoo3.ALGOS)"
    )
    hook_file, package_file, registered = _run(["-S", "-c", code], tmp_path).split()[-3:]
    assert hook_file.startswith(str(site)) and package_file.startswith(str(site)) and registered == "True"
