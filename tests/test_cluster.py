"""The experiment runner on a real one-node Slurm (submitit), and on submitit's local executor.

The Slurm is started here (:class:`~sb3_pointcloud.experiments.slurm.LocalSlurmCluster`: munged, slurmctld
and slurmd of Debian's slurm-wlm, installed by scripts/setup.sh). The fault test cancels one job and kills
the worker process of another in the middle of their runs, then kills the launcher itself, and checks that
the grid resumed with ``--resume`` gives the summary of an uninterrupted grid.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from test_experiments import ZOO_YAML, fast_experiment
from test_zoo import OPTIMIZE, postgres_url, zoo_dir  # noqa: F401 (fixtures)

from sb3_pointcloud.common.checkpoints import checkpoint_dirs
from sb3_pointcloud.experiments.__main__ import main
from sb3_pointcloud.experiments.cluster import (
    JOBS_DIR,
    ClusterResources,
    LiveJobsError,
    SubmititLauncher,
    format_status,
    grid_status,
    launch_zoo_workers,
    read_jobs,
)
from sb3_pointcloud.experiments.cluster import main as cluster_main
from sb3_pointcloud.experiments.runner import DONE, MONITOR, run_experiment
from sb3_pointcloud.experiments.slurm import LocalSlurmCluster

needs_slurm = pytest.mark.skipif(
    bool(LocalSlurmCluster.missing_binaries()) or os.geteuid() != 0,
    reason=f"needs root and Slurm (missing: {LocalSlurmCluster.missing_binaries()}; see scripts/setup.sh)",
)

#: 4 Reacher3D runs (2 agents x 2 seeds) of 400 steps, 300 of them with gradient steps: long enough that a
#: run outlives a cancel's grace time (SIGTERM, ``KillWait``, SIGKILL) when it is cancelled mid-run.
REACHER_GRID = [
    "reacher3d",
    "--agents",
    "SAC PointNet,DrQ PointNet",
    "--seeds",
    "2",
    "--timesteps",
    "400",
    "--eval-episodes",
    "2",
    "--hp",
    "learning_starts=100",
    "--cluster",
    "slurm",
    "--poll",
    "0.5",
    "--time-limit",
    "15",
]
TIMING = ("wall_s", "steps_per_s")


@pytest.fixture(scope="module")
def slurm(tmp_path_factory):
    before = os.environ.get("SLURM_CONF")
    cluster = LocalSlurmCluster(tmp_path_factory.mktemp("slurm"), cpus=2).start()
    yield cluster
    cluster.stop()
    if before is None:
        os.environ.pop("SLURM_CONF", None)
    else:
        os.environ["SLURM_CONF"] = before


@pytest.fixture
def fast_zoo_dir(tmp_path):
    d = tmp_path / "fast_zoo"
    d.mkdir()
    (d / "fast.yml").write_text(ZOO_YAML)
    return d


def wait_for(
    condition: Callable[[], object],
    what: str,
    timeout: float = 180.0,
    launcher: subprocess.Popen | None = None,
) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if launcher is not None and launcher.poll() is not None:
            raise AssertionError(f"the launcher exited ({launcher.returncode}) before {what}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.2)


def jobs_of(out: Path, agent: str, seed: int) -> list[dict]:
    return read_jobs(out / JOBS_DIR / agent / f"seed_{seed}")


def training(run: Path) -> bool:
    """The run is in the middle of training: its monitor has episodes, its marker is not written."""
    monitor = run / MONITOR
    return monitor.exists() and len(monitor.read_text().splitlines()) >= 3 and not (run / DONE).exists()


def worker_pid(jobs_folder: Path) -> int | None:
    """Pid of the python process that runs the current job of ``jobs_folder`` (not srun's)."""
    for proc in Path("/proc").iterdir():
        try:
            argv = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"submitit.core._submit" in argv and str(jobs_folder).encode() in argv and b"python" in argv[0]:
            return int(proc.name)
    return None


def squeue_state(job_id: str) -> str:
    proc = subprocess.run(
        ["squeue", "--states=all", "--noheader", "--format=%T", f"--jobs={job_id}"],
        capture_output=True,
        text=True,
    )
    return proc.stdout.strip()


def rows_without_timing(out: Path) -> dict:
    summary = json.loads((out / "summary.json").read_text())
    rows = {label: {k: v for k, v in r.items() if k not in TIMING} for label, r in summary["rows"].items()}
    return {"rows": rows, "references": summary["references"]}


def test_bad_resources_and_names():
    with pytest.raises(ValueError, match="cpus per run"):
        ClusterResources(cpus=0)
    with pytest.raises(ValueError, match="time limit"):
        ClusterResources(time_limit_min=0)
    with pytest.raises(ValueError, match="cluster must be one of"):
        SubmititLauncher("pbs")
    with pytest.raises(ValueError, match="max_retries"):
        SubmititLauncher("local", max_retries=-1)
    with pytest.raises(ValueError, match="cpus must be"):
        LocalSlurmCluster("/tmp/unused", cpus=0)
    with pytest.raises(SystemExit):
        main(["reacher3d", "--resume"])  # --resume without --cluster


def test_local_executor_resume_after_the_launcher_is_killed(tmp_path, fast_zoo_dir):
    """submitit's local jobs outlive a killed launcher: a rerun refuses, ``--resume`` waits for them."""
    out = tmp_path / "out"
    script = (
        "import sys; sys.path.insert(0, sys.argv[3]); from test_experiments import fast_experiment\n"
        "from sb3_pointcloud.experiments import run_experiment\n"
        "from sb3_pointcloud.experiments.cluster import SubmititLauncher\n"
        "exp = fast_experiment(); exp.timesteps = 10_000\n"
        "local = SubmititLauncher('local', poll_s=0.2, max_in_flight=2, progress=False)\n"
        "run_experiment(exp, sys.argv[1], zoo_dir=sys.argv[2], launcher=local)\n"
    )
    tests = str(Path(__file__).parent)
    launcher = subprocess.Popen([sys.executable, "-c", script, str(out), str(fast_zoo_dir), tests])
    try:
        wait_for(
            lambda: all(jobs_of(out, "fast-sac", s) for s in (0, 1)), "both jobs submitted", launcher=launcher
        )
        launcher.kill()
        launcher.wait()
    finally:
        if launcher.poll() is None:
            launcher.kill()
    exp = fast_experiment()
    exp.timesteps = 10_000
    local = SubmititLauncher("local", poll_s=0.2, max_in_flight=2, progress=False)
    assert {r["state"] for r in grid_status(exp, out, 2, local)} <= {"running", "done"}
    # 10 000 steps (~5 s with start-up) are still running a moment after the kill
    assert not all((out / "fast-sac" / f"seed_{s}" / DONE).exists() for s in (0, 1))
    with pytest.raises(LiveJobsError, match="--resume"):
        run_experiment(exp, out, zoo_dir=fast_zoo_dir, launcher=local, log=lambda _: None)
    local.resume = True
    status = run_experiment(exp, out, zoo_dir=fast_zoo_dir, launcher=local, log=lambda _: None)
    assert not status["failed"] and len(status["ran"]) + len(status["skipped"]) == 2
    assert [len(jobs_of(out, "fast-sac", s)) for s in (0, 1)] == [1, 1]  # reattached, not resubmitted
    rows = grid_status(exp, out, 2, local)
    assert [r["state"] for r in rows] == ["done", "done"]
    for row in rows:  # one log per run (stdout and stderr)
        assert "Job completed successfully" in Path(row["log"]).read_text()
    assert "| Fast SAC | 2 | 10000 |" in (out / "summary.md").read_text()


@needs_slurm
def test_slurm_resources_logs_status_and_failures(slurm, tmp_path, fast_zoo_dir):
    exp, out = fast_experiment(), tmp_path / "out"
    launcher = SubmititLauncher(
        "slurm", ClusterResources(cpus=1, time_limit_min=5, partition="debug"), poll_s=0.5, progress=False
    )
    status = run_experiment(exp, out, zoo_dir=fast_zoo_dir, launcher=launcher, log=lambda _: None)
    assert sorted(status["ran"]) == ["Fast SAC seed 0", "Fast SAC seed 1"] and not status["failed"]
    for seed in (0, 1):
        (record,) = jobs_of(out, "fast-sac", seed)
        folder = out / JOBS_DIR / "fast-sac" / f"seed_{seed}"
        script = (folder / f"{record['job_id']}_submission.sh").read_text()
        for option in (
            "--cpus-per-task=1",
            "--time=5",
            "--partition=debug",
            f"--job-name=out/fast-sac/seed_{seed}",
        ):
            assert f"#SBATCH {option}" in script
        assert "Job completed successfully" in (folder / f"{record['job_id']}_0_log.out").read_text()
    rows = grid_status(exp, out, 2, launcher)
    assert [r["state"] for r in rows] == ["done", "done"]
    assert format_status(rows).endswith("2 runs: 2 done")

    # finished runs are not resubmitted; an identical finished run elsewhere is reused, not submitted
    status = run_experiment(exp, out, zoo_dir=fast_zoo_dir, launcher=launcher, log=lambda _: None)
    assert status["ran"] == [] and len(status["skipped"]) == 2 and len(jobs_of(out, "fast-sac", 0)) == 1
    status = run_experiment(exp, tmp_path / "b", zoo_dir=fast_zoo_dir, reuse=[out], launcher=launcher)
    assert len(status["reused"]) == 2 and not (tmp_path / "b" / JOBS_DIR).exists()

    # a run that raises is failed once (not resubmitted), with its traceback and log
    exp.agents[0].env_id = "NoSuchEnv-v0"
    exp.seeds = 1
    messages: list[str] = []
    status = run_experiment(
        exp, tmp_path / "bad", zoo_dir=fast_zoo_dir, launcher=launcher, log=messages.append
    )
    assert status["failed"] == ["Fast SAC seed 0"] and len(jobs_of(tmp_path / "bad", "fast-sac", 0)) == 1
    assert any("NoSuchEnv-v0" in m and "_0_log.out" in m for m in messages)
    assert [r["state"] for r in grid_status(exp, tmp_path / "bad", 1, launcher)] == ["failed"]

    # resources the cluster does not have: sbatch's refusal, not a silent wait
    gpu = SubmititLauncher("slurm", ClusterResources(gpus=1), poll_s=0.5, progress=False)
    with pytest.raises(ValueError, match=r"refused the job of Fast SAC seed 0 .*gpus=1.*gres"):
        run_experiment(
            fast_experiment(), tmp_path / "gpu", zoo_dir=fast_zoo_dir, launcher=gpu, log=lambda _: None
        )


@pytest.mark.slow
@needs_slurm
def test_slurm_fault_tolerance_reacher3d(slurm, tmp_path, capsys):
    """Cancel a job and kill a worker mid-run, kill the launcher, preempt a job once it has a checkpoint:
    after ``--resume``, the summary of the uninterrupted grid, the preempted run continued from its
    checkpoint, and no finished run redone."""
    ref, out = tmp_path / "reference", tmp_path / "faulty"
    assert main([*REACHER_GRID, "--out", str(ref)]) == 0
    for agent in ("sac-pointnet", "drq-pointnet"):
        assert [len(jobs_of(ref, agent, s)) for s in (0, 1)] == [1, 1]

    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "sb3_pointcloud.experiments", *REACHER_GRID, "--out", str(out)]
    launcher = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        # 1. cancel the job of SAC seed 0 in the middle of its run
        wait_for(
            lambda: training(out / "sac-pointnet" / "seed_0"),
            "SAC PointNet seed 0 to train",
            launcher=launcher,
        )
        first = jobs_of(out, "sac-pointnet", 0)[0]["job_id"]
        subprocess.run(["scancel", first], check=True)
        # 2. kill the worker process of SAC seed 1 in the middle of its run
        wait_for(
            lambda: training(out / "sac-pointnet" / "seed_1"),
            "SAC PointNet seed 1 to train",
            launcher=launcher,
        )
        pid = worker_pid(out / JOBS_DIR / "sac-pointnet" / "seed_1")
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        killed = time.time()
        # both are resubmitted by the launcher
        wait_for(
            lambda: len(jobs_of(out, "sac-pointnet", 0)) == 2, "SAC seed 0 resubmitted", launcher=launcher
        )
        wait_for(
            lambda: len(jobs_of(out, "sac-pointnet", 1)) == 2, "SAC seed 1 resubmitted", launcher=launcher
        )
        # 3. preempt the new job of SAC seed 1 as soon as it trains: submitit requeues it (the same job)
        run = out / "sac-pointnet" / "seed_1"
        wait_for(
            lambda: (
                (run / "config.json").exists()
                and (run / "config.json").stat().st_mtime > killed
                and training(run)
            ),
            "the second job of SAC PointNet seed 1 to train",
            launcher=launcher,
        )
        # ... once it has finished writing a checkpoint, which the requeued job continues from (a
        # step_*.tmp folder, one being written, has its checkpoint.json before its files are synced and it
        # is renamed: preempted then, the job has no checkpoint and rightly starts over)
        wait_for(
            lambda: bool(checkpoint_dirs(run)),
            "a checkpoint of SAC PointNet seed 1",
            launcher=launcher,
        )
        preempted = jobs_of(out, "sac-pointnet", 1)[-1]["job_id"]
        subprocess.run(["scancel", "--signal=USR2", preempted], check=True)
        wait_for(lambda: squeue_state(preempted) == "PENDING", "the preempted job to be requeued")
        assert not (run / DONE).exists()
        # 4. kill the launcher once DrQ seed 0 is done; its other jobs go on
        wait_for(
            lambda: (out / "drq-pointnet" / "seed_0" / DONE).exists(),
            "DrQ PointNet seed 0 done",
            launcher=launcher,
        )
        launcher.kill()
        launcher.wait()
    finally:
        if launcher.poll() is None:
            launcher.kill()
    # Slurm holds a requeued job for 2 minutes (BeginTime): release it now, the run continues
    subprocess.run(["scontrol", "update", f"JobId={preempted}", "StartTime=now"], check=True)
    done_before = (out / "drq-pointnet" / "seed_0" / DONE).stat().st_mtime_ns
    attempts = {(a, s): len(jobs_of(out, a, s)) for a in ("sac-pointnet", "drq-pointnet") for s in (0, 1)}
    states = {r["run"]: r["state"] for r in grid_status(get_grid(), out, 2)}
    assert states["DrQ PointNet seed 0"] == "done" and {"running", "pending"} & set(states.values()), states

    capsys.readouterr()
    assert main([*REACHER_GRID, "--out", str(out), "--status"]) == 0
    assert "4 runs:" in capsys.readouterr().out
    # without --resume the live jobs are not doubled: a clear refusal
    assert main([*REACHER_GRID, "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main([*REACHER_GRID, "--out", str(out), "--resume"]) == 0

    # the cancelled and killed runs were redone, nothing else was: same jobs, same finished markers
    assert attempts == {(a, s): len(jobs_of(out, a, s)) for a, s in attempts}
    assert attempts[("sac-pointnet", 0)] == attempts[("sac-pointnet", 1)] == 2
    assert attempts[("drq-pointnet", 0)] == attempts[("drq-pointnet", 1)] == 1
    assert (out / "drq-pointnet" / "seed_0" / DONE).stat().st_mtime_ns == done_before
    assert all(r["state"] == "done" for r in grid_status(get_grid(), out, 2))
    log = (out / JOBS_DIR / "sac-pointnet" / "seed_1" / f"{preempted}_0_log.out").read_text()
    assert "this job is preempted" in log and f"Requeued job {preempted}" in log
    assert log.count("Job completed successfully") == 1
    # the preempted job continued from its checkpoint, not from step 0
    resumed_from = json.loads((run / DONE).read_text())["resumed_from"]
    assert resumed_from and 0 < resumed_from[-1] < 400, resumed_from
    assert f"resuming from the checkpoint at step {resumed_from[-1]}" in log
    assert (out / "learning_curves.png").stat().st_size > 1000
    assert rows_without_timing(out) == rows_without_timing(ref)


def get_grid():
    """The experiment of :data:`REACHER_GRID` (for :func:`grid_status`)."""
    from sb3_pointcloud.experiments import get_experiment

    exp = get_experiment("reacher3d")
    exp.agents = [a for a in exp.agents if a.label in ("SAC PointNet", "DrQ PointNet")]
    return exp


def test_zoo_workers_refuse_what_cannot_be_shared(tmp_path):
    with pytest.raises(ValueError, match="-optimize"):
        launch_zoo_workers(["--algo", "sac"], 2, tmp_path)
    with pytest.raises(ValueError, match="RDB --storage"):
        launch_zoo_workers(["-optimize", "--storage", "study.log", "--study-name", "s"], 2, tmp_path)
    with pytest.raises(ValueError, match="--study-name"):
        launch_zoo_workers(["-optimize", "--storage", "sqlite:///x.db"], 2, tmp_path)
    with pytest.raises(ValueError, match="workers must be"):
        launch_zoo_workers(["-optimize"], 0, tmp_path)
    # the CLI passes what follows "--" to RL Zoo
    with pytest.raises(ValueError, match=r"RDB --storage URL .*'study\.log'"):
        cluster_main(
            ["2", "--cluster", "local", "--", "-optimize", "--storage", "study.log", "--study-name", "s"]
        )


@pytest.mark.slow
@needs_slurm
def test_zoo_workers_share_one_study_on_slurm(slurm, zoo_dir, postgres_url, tmp_path):  # noqa: F811
    """Two RL Zoo ``-optimize`` workers as Slurm jobs add their trials to one PostgreSQL study."""
    import optuna

    # one trial per worker of 60 steps (10 gradient steps after learning_starts=50)
    args = [*OPTIMIZE, "-n", "60", "--n-trials", "1", "--storage", postgres_url, "--study-name", "on-slurm"]
    launcher = SubmititLauncher("slurm", ClusterResources(cpus=1, time_limit_min=10), progress=False)
    jobs = launch_zoo_workers(args, 2, tmp_path / "workers", launcher, cwd=zoo_dir)
    assert len({job.job_id for job in jobs}) == 2
    for job in jobs:
        job.result()
    trials = optuna.load_study(study_name="on-slurm", storage=postgres_url).get_trials(deepcopy=False)
    finished = [
        t for t in trials if t.state in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    ]
    assert len(finished) == 2, [t.state for t in trials]
    # seeds 0 and 1: the two workers' random samplers drew different hyperparameters
    assert len({repr(sorted(t.params.items())) for t in finished}) == 2
    for i, job in enumerate(jobs):
        log = (tmp_path / "workers" / f"worker_{i}" / f"{job.job_id}_0_log.out").read_text()
        assert "Trial" in log, log[-2000:]
