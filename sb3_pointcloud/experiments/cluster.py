"""The experiment runner on a cluster engine: every run a submitit job, on Slurm or in local processes.

:class:`SubmititLauncher` is a :class:`~sb3_pointcloud.experiments.runner.Launcher`: the runner keeps its plan
(seed-major order, finished runs skipped, ``--reuse``, partial runs continued from their last checkpoint or
else redone, ``done.json`` written
last and atomically by :func:`~sb3_pointcloud.experiments.runner.execute`, summary after the last run) and
the launcher submits each remaining run as one job, in that order, and watches them:

- a job that ends without a result (cancelled, its process killed, its node lost) is resubmitted, up to
  ``max_retries`` times; the new job continues the run from its last checkpoint;
- a preempted Slurm job is requeued by submitit (:class:`RunJob` is ``Checkpointable``), and continues from
  its last checkpoint;
- a run that raised is a failed run (resubmitting would only raise again);
- the launcher records its jobs in ``<out>/_jobs/<agent>/seed_<s>/jobs.json``, beside submitit's files and
  the run's log (``<job id>_0_log.out``). If the launcher itself is killed, its jobs go on; ``resume=True``
  (``--resume``) waits for them instead of submitting them again. Without it, a run whose job is still
  alive is an error rather than a second job writing the same folder.

:func:`grid_status` (``--status``) reads those records: runs done, running, pending, failed or lost.
:func:`launch_zoo_workers` puts RL Zoo tuning workers of one Optuna RDB study on the same engine::

    python -m sb3_pointcloud.experiments.cluster 4 --cluster slurm --cpus-per-run 2 -- \
        --algo drq_pc --env sb3_pointcloud/Reacher3D-pointcloud-v0 -optimize --n-trials 20 \
        --storage postgresql://user@db-host/optuna --study-name reacher3d-drq
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import submitit
from submitit.helpers import Checkpointable
from tqdm.auto import tqdm

from sb3_pointcloud.experiments.runner import (
    Finished,
    Launcher,
    RunSpec,
    execute,
    is_done,
    plan_runs,
    read_done,
    run_name,
    slug,
)
from sb3_pointcloud.experiments.schema import ExperimentConfig
from sb3_pointcloud.experiments.slurm import ACTIVE_STATES, slurm_executor_class

CLUSTERS = ("slurm", "local")
JOBS_DIR = "_jobs"  # "_" cannot start an agent slug, so no agent folder collides with it
JOBS_FILE = "jobs.json"


class LiveJobsError(RuntimeError):
    """Runs to launch still have live jobs of an earlier launcher (pass ``resume=True`` to wait for them)."""


class RunJob(Checkpointable):
    """One run as a submitit job. Checkpointable: on preemption submitit requeues it, and the run continues
    from its last checkpoint (:func:`~sb3_pointcloud.experiments.runner.execute`; from scratch if it had
    none yet)."""

    def __call__(self, spec: RunSpec) -> dict[str, Any]:
        return execute(spec)


@dataclass
class ClusterResources:
    """Resources of one run.

    :param cpus: CPUs per run (also its torch threads).
    :param gpus: GPUs per run (Slurm ``--gpus-per-node``; pass ``device="cuda"`` to the runner too).
    :param time_limit_min: wall-clock limit of one run in minutes (Slurm ``--time``; local: timeout).
    :param partition: Slurm partition (default: the cluster's default partition).
    :param mem_gb: memory per run in GB (default: the partition's default).
    :param sbatch: further ``sbatch`` options without ``--``, e.g. ``{"account": "rl", "qos": "low"}``.
    """

    cpus: int = 1
    gpus: int = 0
    time_limit_min: int = 24 * 60
    partition: str | None = None
    mem_gb: float | None = None
    sbatch: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.cpus < 1:
            raise ValueError(f"cpus per run must be >= 1, got {self.cpus}")
        if self.gpus < 0:
            raise ValueError(f"gpus per run must be >= 0, got {self.gpus}")
        if self.time_limit_min < 1:
            raise ValueError(f"time limit must be >= 1 minute, got {self.time_limit_min}")
        if self.mem_gb is not None and self.mem_gb <= 0:
            raise ValueError(f"mem_gb must be > 0, got {self.mem_gb}")


def jobs_dir(out: str | os.PathLike, spec: RunSpec) -> Path:
    """Folder of a run's jobs: submitit's pickles, the log of each attempt, ``jobs.json``."""
    return Path(out) / JOBS_DIR / slug(spec.agent.label) / f"seed_{spec.seed}"


def read_jobs(folder: Path) -> list[dict[str, Any]]:
    path = folder / JOBS_FILE
    return json.loads(path.read_text()) if path.exists() else []


def _append_job(folder: Path, record: dict[str, Any]) -> None:
    records = [*read_jobs(folder), record]
    tmp = folder / (JOBS_FILE + ".tmp")
    tmp.write_text(json.dumps(records, indent=2))
    os.replace(tmp, folder / JOBS_FILE)


def _local_job_alive(pid: int, folder: Path) -> bool:
    """Whether process ``pid`` is alive (not a zombie) and is submitit's worker of ``folder`` (not a later
    process that got the same pid)."""
    proc = Path(f"/proc/{pid}")
    try:
        stat = (proc / "stat").read_text()
        argv = (proc / "cmdline").read_bytes().split(b"\0")
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return False
    alive = stat.rsplit(")", 1)[-1].split()[0] != "Z"
    return alive and b"submitit.local._local" in argv and str(folder).encode() in argv


class SubmititLauncher(Launcher):
    """Submit each run as a submitit job to Slurm (``cluster="slurm"``) or to local processes (``"local"``).

    :param cluster: ``"slurm"`` (``sbatch`` through submitit's Slurm executor; ``SLURM_CONF`` or the
        default configuration names the cluster) or ``"local"`` (submitit's local executor: processes of
        this machine).
    :param resources: resources of each run.
    :param max_retries: resubmissions of a run whose job ended without a result (cancelled, killed).
    :param resume: wait for the still-alive jobs of an earlier launcher instead of refusing to start.
    :param poll_s: seconds between two looks at the jobs.
    :param max_in_flight: jobs submitted at once (default: all for Slurm, whose scheduler queues them;
        ``cpu count // cpus`` for ``"local"``, which starts every submitted job at once).
    :param log: messages (resubmissions, reattached jobs).
    :param progress: show a tqdm bar of finished runs.
    """

    def __init__(
        self,
        cluster: str = "slurm",
        resources: ClusterResources | None = None,
        max_retries: int = 2,
        resume: bool = False,
        poll_s: float = 30.0,
        max_in_flight: int | None = None,
        log: Callable[[str], None] = print,
        progress: bool = True,
    ):
        if cluster not in CLUSTERS:
            raise ValueError(f"cluster must be one of {CLUSTERS}, got {cluster!r}")
        if max_retries < 0:
            raise ValueError(f"max_retries must be >= 0, got {max_retries}")
        if poll_s <= 0:
            raise ValueError(f"poll_s must be > 0, got {poll_s}")
        self.cluster = cluster
        self.resources = resources or ClusterResources()
        if max_in_flight is None and cluster == "local":
            max_in_flight = max(1, (os.cpu_count() or 1) // self.resources.cpus)
        if max_in_flight is not None and max_in_flight < 1:
            raise ValueError(f"max_in_flight must be >= 1, got {max_in_flight}")
        self.max_in_flight = max_in_flight
        self.max_retries, self.resume, self.poll_s = max_retries, resume, poll_s
        self.log, self.progress = log, progress
        self._slurm_executor_class: type[submitit.SlurmExecutor] | None = None

    def threads_per_run(self) -> int:
        return self.resources.cpus

    # -- engine ------------------------------------------------------------------------------------------
    def slurm_executor_class(self) -> type[submitit.SlurmExecutor]:
        if self._slurm_executor_class is None:  # sacct or squeue states: ask the cluster once
            self._slurm_executor_class = slurm_executor_class()
        return self._slurm_executor_class

    def executor(self, folder: Path, name: str) -> submitit.Executor:
        """The submitit executor of one run's jobs folder, with this launcher's resources."""
        res = self.resources
        # max_num_timeout=0: a run that reaches its time limit fails (it would time out again from scratch);
        # a preempted one is still requeued
        if self.cluster == "local":
            local = submitit.LocalExecutor(folder=folder, max_num_timeout=0)
            local.update_parameters(
                timeout_min=res.time_limit_min, gpus_per_node=res.gpus, stderr_to_stdout=True
            )
            return local
        slurm = self.slurm_executor_class()(folder=folder, max_num_timeout=0)
        params: dict[str, Any] = dict(
            job_name=name,
            cpus_per_task=res.cpus,
            time=res.time_limit_min,
            stderr_to_stdout=True,  # one log per run attempt
            additional_parameters=dict(res.sbatch),
        )
        if res.gpus:
            params["gpus_per_node"] = res.gpus
        if res.partition:
            params["partition"] = res.partition
        if res.mem_gb is not None:
            params["mem"] = f"{int(res.mem_gb * 1024)}M"
        slurm.update_parameters(**params)
        return slurm

    def job(self, folder: Path, record: dict[str, Any]) -> submitit.Job:
        """The submitit job of a ``jobs.json`` record (to watch a job of an earlier launcher)."""
        if record["cluster"] == "local":
            return submitit.LocalJob(folder, record["job_id"])
        return self.slurm_executor_class().job_class(folder, record["job_id"])

    def refresh(self, jobs: Sequence[submitit.Job]) -> None:
        """One query of the engine for the states of all ``jobs`` (not one per job)."""
        slurm_jobs = [j for j in jobs if not isinstance(j, submitit.LocalJob)]
        for watcher in {id(j.watcher): j.watcher for j in slurm_jobs}.values():
            for j in slurm_jobs:
                watcher.register_job(j.job_id)
            watcher.update()

    @staticmethod
    def state(job: submitit.Job) -> str:
        """The engine's state of ``job`` as of the last :meth:`refresh` (``RUNNING``, ``PENDING``...)."""
        if isinstance(job, submitit.LocalJob):
            if job._process is None:  # a job of an earlier launcher: all we have is its pid
                alive = _local_job_alive(int(job.job_id), job.paths.folder)
                return "RUNNING" if alive else "FINISHED"
            return job.state
        return job.watcher.get_state(job.job_id, mode="cache")

    def is_over(self, job: submitit.Job, unknown_is_over: bool = False) -> bool:
        """Whether ``job`` ended (as of the last :meth:`refresh`).

        :param unknown_is_over: whether a Slurm job the engine does not know ended. Right after ``sbatch``
            the job may not be listed yet (not over); a job of an earlier launcher that the controller no
            longer lists was purged after it ended (over).
        """
        state = self.state(job)
        if isinstance(job, submitit.LocalJob):
            return state != "RUNNING"
        state = state.split()[0] if state else "UNKNOWN"
        if state in ACTIVE_STATES:
            # a requeued job (preemption) keeps its id: a result file may be an earlier attempt's
            return False
        if job.paths.result_pickle.exists():
            return True
        if state == "UNKNOWN":
            return unknown_is_over
        return True

    # -- the runs ----------------------------------------------------------------------------------------
    def submit(self, spec: RunSpec, out: Path) -> submitit.Job:
        """Submit one run, record its job in ``jobs.json``.

        :raises ValueError: the engine refused the job (e.g. GPUs or a partition the cluster does not have).
        """
        folder = jobs_dir(out, spec)
        folder.mkdir(parents=True, exist_ok=True)
        name = f"{out.name}/{slug(spec.agent.label)}/seed_{spec.seed}"
        try:
            job = self.executor(folder, name).submit(RunJob(), spec)
        except (submitit.core.utils.FailedJobError, submitit.core.utils.FailedSubmissionError) as error:
            raise ValueError(
                f"{self.cluster} refused the job of {run_name(spec)} with {self.resources}: {error}"
            ) from error
        stamp = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        _append_job(folder, {"job_id": str(job.job_id), "cluster": self.cluster, "submitted": stamp})
        return job

    def live_jobs(self, specs: Sequence[RunSpec], out: Path) -> dict[str, submitit.Job]:
        """The still-alive jobs of earlier launchers, by run name."""
        last = {}
        for spec in specs:
            records = read_jobs(jobs_dir(out, spec))
            if records:
                last[run_name(spec)] = self.job(jobs_dir(out, spec), records[-1])
        self.refresh(list(last.values()))
        return {name: job for name, job in last.items() if not self.is_over(job, unknown_is_over=True)}

    def launch(self, specs: Sequence[RunSpec], out: Path, finished: Finished) -> None:
        if not specs:
            return
        live = self.live_jobs(specs, out)
        if live and not self.resume:
            jobs = ", ".join(f"{name}: job {job.job_id}" for name, job in live.items())
            raise LiveJobsError(
                f"runs of {out} still have live jobs of an earlier launcher ({jobs}); pass --resume "
                "(resume=True) to wait for them, or cancel them (scancel) first"
            )
        active: dict[str, tuple[RunSpec, submitit.Job]] = {}
        queue: deque[RunSpec] = deque()
        for spec in specs:
            if run_name(spec) in live:
                self.log(f"  reattached {run_name(spec)} to job {live[run_name(spec)].job_id}")
                active[run_name(spec)] = (spec, live[run_name(spec)])
            else:
                queue.append(spec)
        lost = {run_name(s): 0 for s in specs}
        bar = tqdm(total=len(specs), desc=f"{out.name} on {self.cluster}", disable=not self.progress)
        try:
            while active or queue:
                while queue and (self.max_in_flight is None or len(active) < self.max_in_flight):
                    spec = queue.popleft()
                    active[run_name(spec)] = (spec, self.submit(spec, out))
                self.refresh([job for _, job in active.values()])
                for name, (spec, job) in list(active.items()):
                    if not self.is_over(job):
                        continue
                    del active[name]
                    outcome = self.outcome(spec, job)
                    if outcome is None:  # lost: ended without a result
                        lost[name] += 1
                        message = f"job {job.job_id} of {name} ended without a result ({self.state(job)})"
                        if lost[name] <= self.max_retries:
                            self.log(f"  {message}: resubmitting ({lost[name]}/{self.max_retries})")
                            queue.appendleft(spec)  # keeps its place before later seeds
                            continue
                        finished(spec, None, f"{message}, {lost[name]} times; log: {job.paths.stdout}")
                    else:
                        finished(spec, *outcome)
                    bar.update()
                states = [self.state(job).split()[0] for _, job in active.values()]
                bar.set_postfix(running=states.count("RUNNING"), queued=len(states) - states.count("RUNNING"))
                if active or queue:
                    time.sleep(self.poll_s)
        finally:
            bar.close()

    @staticmethod
    def outcome(spec: RunSpec, job: submitit.Job) -> tuple[dict[str, Any] | None, str | None] | None:
        """``(result, None)`` for a finished run, ``(None, error)`` for a run that raised, ``None`` for a
        job that ended without a result (the run is to be redone)."""
        if is_done(spec.path):
            return read_done(spec.path), None
        if job.paths.result_pickle.exists():
            error = job.exception()
            message = str(error) if error is not None else "the job returned but wrote no done.json"
            return None, f"{message}\nlog: {job.paths.stdout}"
        return None


def grid_status(
    exp: ExperimentConfig, out: str | os.PathLike, seeds: int, launcher: SubmititLauncher | None = None
) -> list[dict[str, Any]]:
    """State of every run of ``exp`` in ``out``: ``done``, ``running``, ``pending``, ``failed`` (raised),
    ``lost`` (its job ended without a result: redone at the next launch) or ``not submitted``.

    :return: one dict per run (seed-major): ``run``, ``state``, ``job_id``, ``attempts``, ``log``.
    """
    out = Path(out)
    launcher = launcher or SubmititLauncher(progress=False)
    rows, jobs = [], {}
    for spec in plan_runs(exp, out, seeds):
        records = read_jobs(jobs_dir(out, spec))
        row: dict[str, Any] = dict(
            run=run_name(spec), state="not submitted", job_id=None, attempts=len(records)
        )
        if is_done(spec.path):
            row["state"] = "done"
        if records:
            job = launcher.job(jobs_dir(out, spec), records[-1])
            row.update(job_id=str(job.job_id), log=str(job.paths.stdout))
            jobs[row["run"]] = (spec, job)
        rows.append(row)
    launcher.refresh([job for _, job in jobs.values()])
    for row in rows:
        if row["state"] == "done" or row["run"] not in jobs:
            continue
        spec, job = jobs[row["run"]]
        if not launcher.is_over(job, unknown_is_over=True):
            row["state"] = "running" if launcher.state(job).startswith("RUNNING") else "pending"
        else:
            row["state"] = "lost" if launcher.outcome(spec, job) is None else "failed"
    return rows


def format_status(rows: Sequence[dict[str, Any]]) -> str:
    """A table of :func:`grid_status` rows and the counts per state."""
    counts = {s: sum(r["state"] == s for r in rows) for s in dict.fromkeys(r["state"] for r in rows)}
    width = max(len(r["run"]) for r in rows) if rows else 3
    lines = [f"{'run':<{width}}  {'state':<13} {'job':>8} {'tries':>5}  log"]
    for r in rows:
        lines.append(
            f"{r['run']:<{width}}  {r['state']:<13} {r['job_id'] or '-':>8} {r['attempts']:>5}  "
            + r.get("log", "-")
        )
    lines.append(f"{len(rows)} runs: " + ", ".join(f"{n} {s}" for s, n in counts.items()))
    return "\n".join(lines)


def _option(args: Sequence[str], *names: str) -> str | None:
    """Value of the last ``--name VALUE`` of ``args`` (any of ``names``), or ``None``."""
    value = None
    for i, arg in enumerate(args[:-1]):
        if arg in names:
            value = args[i + 1]
    return value


def launch_zoo_workers(
    zoo_args: Sequence[str],
    workers: int,
    folder: str | os.PathLike,
    launcher: SubmititLauncher | None = None,
    cwd: str | os.PathLike | None = None,
) -> list[submitit.Job]:
    """Submit ``workers`` RL Zoo tuning workers of one Optuna RDB study, one job each.

    Every worker runs ``python -m sb3_pointcloud.zoo train <zoo_args> --seed <seed + i>`` (RL Zoo's
    ``-optimize``; a distinct sampler seed per worker), all on the study ``--study-name`` in the RDB
    ``--storage``, which is created first so that the workers load it rather than race to create it. Our
    RDB storage gives the trials heartbeats: the trial of a worker that dies is failed and re-queued by
    the others (:mod:`sb3_pointcloud.zoo.storage`).

    :param zoo_args: RL Zoo ``train`` arguments, with ``-optimize``, ``--storage URL`` and ``--study-name``.
    :param workers: number of workers (jobs).
    :param folder: folder of the workers' jobs and logs (``worker_<i>/<job id>_0_log.out``).
    :param launcher: engine and resources of each worker (default: Slurm, 1 CPU).
    :param cwd: working folder of the workers (RL Zoo's relative paths: ``-f``, ``--conf-file``).
    :return: the submitit jobs; ``job.result()`` waits for a worker (and raises with its log if it failed).
    :raises ValueError: no ``-optimize``, no RDB ``--storage`` URL, no ``--study-name`` or ``workers < 1``.
    """
    import optuna

    from sb3_pointcloud.zoo.storage import is_rdb_url

    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if "-optimize" not in zoo_args and "--optimize-hyperparameters" not in zoo_args:
        raise ValueError("zoo_args must contain -optimize: the workers tune hyperparameters")
    storage = _option(zoo_args, "--storage")
    if not is_rdb_url(storage):
        raise ValueError(
            f"workers on several machines need an RDB --storage URL (postgresql://...), got {storage!r}"
        )
    study = _option(zoo_args, "--study-name")
    if not study:
        raise ValueError("zoo_args must name the shared study: --study-name NAME")
    optuna.create_study(study_name=study, storage=storage, direction="maximize", load_if_exists=True)
    launcher = launcher or SubmititLauncher("slurm", progress=False)
    seed = int(_option(zoo_args, "--seed") or 0)
    env = {**os.environ, "OMP_NUM_THREADS": str(launcher.resources.cpus)}
    jobs = []
    for i in range(workers):
        command = [sys.executable, "-m", "sb3_pointcloud.zoo", "train", *zoo_args, "--seed", str(seed + i)]
        executor = launcher.executor(Path(folder) / f"worker_{i}", f"{study}/worker_{i}")
        function = submitit.helpers.CommandFunction(command, cwd=Path(cwd) if cwd else None, env=env)
        jobs.append(executor.submit(function))
    return jobs


def main(argv: list[str] | None = None) -> int:
    """``python -m sb3_pointcloud.experiments.cluster WORKERS [engine options] -- <RL Zoo train args>``."""
    parser = argparse.ArgumentParser(
        prog="python -m sb3_pointcloud.experiments.cluster",
        description="RL Zoo tuning workers of one Optuna RDB study as cluster jobs; waits for them.",
    )
    parser.add_argument("workers", type=int, help="number of workers (one job each)")
    parser.add_argument("--cluster", choices=CLUSTERS, default="slurm")
    parser.add_argument("--cpus-per-run", type=int, default=1, help="CPUs of each worker")
    parser.add_argument("--gpus-per-run", type=int, default=0, help="GPUs of each worker")
    parser.add_argument("--time-limit", type=int, default=24 * 60, help="minutes per worker")
    parser.add_argument("--partition", default=None)
    parser.add_argument("--folder", default="runs/zoo-workers", help="folder of the workers' jobs and logs")
    parser.add_argument("zoo_args", nargs=argparse.REMAINDER, help="-- then RL Zoo train arguments")
    args = parser.parse_args(argv)
    zoo_args = args.zoo_args[1:] if args.zoo_args[:1] == ["--"] else args.zoo_args
    resources = ClusterResources(
        cpus=args.cpus_per_run,
        gpus=args.gpus_per_run,
        time_limit_min=args.time_limit,
        partition=args.partition,
    )
    jobs = launch_zoo_workers(zoo_args, args.workers, args.folder, SubmititLauncher(args.cluster, resources))
    print(
        f"submitted {len(jobs)} workers: jobs {', '.join(str(j.job_id) for j in jobs)}; logs in {args.folder}"
    )
    failed = 0
    for i, job in enumerate(jobs):
        try:
            job.result()
            print(f"worker {i} (job {job.job_id}) done")
        except submitit.core.utils.UncompletedJobError as error:
            failed += 1
            print(f"worker {i} (job {job.job_id}) failed: {error}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
