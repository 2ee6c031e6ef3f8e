"""Slurm for the cluster launcher: job states without accounting, and a one-node cluster in a folder.

:class:`SqueueSlurmExecutor` is submitit's :class:`~submitit.SlurmExecutor` whose jobs read their states from
``squeue --states=all`` instead of ``sacct``: ``sacct`` needs ``slurmdbd`` (accounting storage), which many
small clusters and the test cluster below do not run. :func:`slurm_executor` picks it only when the
cluster's ``AccountingStorageType`` is ``accounting_storage/none``.

:class:`LocalSlurmCluster` starts a real one-node Slurm (``munged``, ``slurmctld``, ``slurmd`` of Debian's
``slurm-wlm``) whose every file (``slurm.conf``, munge key and socket, state, spool, logs) lives in one
folder, on free ports, so the tests (and anyone without a cluster) submit real Slurm jobs::

    python -m sb3_pointcloud.experiments.slurm start /tmp/slurm   # prints: export SLURM_CONF=...
    python -m sb3_pointcloud.experiments.slurm stop /tmp/slurm
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import typing as tp
from pathlib import Path

import submitit
from submitit.slurm.slurm import SlurmInfoWatcher, SlurmJob

#: Programs of the local cluster (Debian packages ``slurmctld slurmd slurm-client munge``).
SLURM_BINARIES = ("munged", "slurmctld", "slurmd", "sbatch", "squeue", "sinfo", "scontrol", "scancel")
#: Job states of a job that may still run (the others are final).
ACTIVE_STATES = frozenset(
    {"PENDING", "CONFIGURING", "RUNNING", "COMPLETING", "REQUEUED", "REQUEUE_HOLD", "REQUEUE_FED"}
    | {"RESIZING", "SUSPENDED", "STOPPED", "SIGNALING", "STAGE_OUT", "PREEMPTED", "RESV_DEL_HOLD"}
)


class SqueueInfoWatcher(SlurmInfoWatcher):
    """Job states from ``squeue --states=all`` (slurmctld keeps finished jobs for ``MinJobAge`` seconds)."""

    FIELDS = "JobID|State|NodeList"

    def _make_command(self) -> list[str] | None:
        to_check = sorted({x.split("_")[0] for x in self._registered - self._finished})
        if not to_check:
            return None
        return ["squeue", "--states=all", "--noheader", "--format=%i|%T|%N", f"--jobs={','.join(to_check)}"]

    def read_info(self, string: bytes | str) -> dict[str, dict[str, str]]:
        if not isinstance(string, str):
            string = string.decode()
        return super().read_info(f"{self.FIELDS}\n{string}")


class SqueueSlurmJob(SlurmJob):
    """A submitit Slurm job whose state comes from ``squeue`` (see :class:`SqueueInfoWatcher`)."""

    watcher = SqueueInfoWatcher(delay_s=60)


class SqueueSlurmExecutor(submitit.SlurmExecutor):
    """submitit's Slurm executor for clusters without accounting storage (no ``sacct``)."""

    job_class = SqueueSlurmJob


def slurm_config() -> dict[str, str]:
    """``scontrol show config`` of the cluster ``SLURM_CONF`` points to, as a dict.

    :raises RuntimeError: no reachable Slurm controller.
    """
    if shutil.which("scontrol") is None:
        raise RuntimeError(
            "scontrol not found: install Slurm's client (Debian: apt-get install slurm-client)"
        )
    proc = subprocess.run(["scontrol", "show", "config"], capture_output=True, text=True, timeout=60)
    if proc.returncode != 0:
        raise RuntimeError(f"no Slurm controller answers (scontrol show config): {proc.stderr.strip()}")
    config = {}
    for line in proc.stdout.splitlines():
        key, sep, value = line.partition("=")
        if sep:
            config[key.strip()] = value.strip()
    return config


def slurm_executor_class() -> type[submitit.SlurmExecutor]:
    """submitit's Slurm executor for the cluster: job states from ``sacct`` where the cluster has accounting
    storage, else from ``squeue`` (:class:`SqueueSlurmExecutor`)."""
    accounting = slurm_config().get("AccountingStorageType", "accounting_storage/none")
    return SqueueSlurmExecutor if accounting == "accounting_storage/none" else submitit.SlurmExecutor


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class LocalSlurmCluster:
    """A one-node Slurm cluster (munge, slurmctld, slurmd) whose files all live in ``root``.

    Started as root (``slurmd`` launches jobs as their submitting user). ``SLURM_CONF`` must point to
    :attr:`conf` for the Slurm commands (``sbatch``, ``squeue``...) to talk to it: :meth:`start` sets it in
    this process (children inherit it) unless ``export_env=False``.

    :param root: folder of every file of the cluster (created).
    :param cpus: CPUs of the node (more than the machine has is allowed: jobs then share cores).
    :param memory_mb: memory of the node in MB.
    :param node: node name.
    :param kill_wait: seconds between SIGTERM and SIGKILL when a job is cancelled or times out.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        cpus: int = 2,
        memory_mb: int = 4000,
        node: str = "sb3pc-node",
        kill_wait: int = 2,
    ):
        if cpus < 1:
            raise ValueError(f"cpus must be >= 1, got {cpus}")
        self.root = Path(root).resolve()
        self.cpus, self.memory_mb, self.node, self.kill_wait = cpus, memory_mb, node, kill_wait
        self.conf = self.root / "slurm.conf"
        # munged wants every folder above its socket searchable by all (pytest's temporary folders are not),
        # and a socket path is at most 107 bytes: the socket gets a short folder of its own
        digest = hashlib.sha1(str(self.root).encode()).hexdigest()[:12]
        self.munge_socket = Path(tempfile.gettempdir()) / f"sb3pc-munge-{digest}" / "munge.socket"

    @staticmethod
    def missing_binaries() -> list[str]:
        """Slurm / munge programs not on ``PATH`` (``scripts/setup.sh`` installs them)."""
        extra = os.pathsep.join(["/usr/sbin", "/sbin"])
        path = os.environ.get("PATH", "") + os.pathsep + extra
        return [b for b in SLURM_BINARIES if shutil.which(b, path=path) is None]

    def _write_conf(self) -> None:
        # slurmctld and slurmd compare these with the short host name (``hostname -s``)
        r, host = self.root, socket.gethostname().split(".")[0]
        lines = [
            "# one-node test cluster written by sb3_pointcloud.experiments.slurm.LocalSlurmCluster",
            "ClusterName=sb3pc",
            f"SlurmctldHost={host}(127.0.0.1)",
            f"SlurmctldPort={_free_port()}",
            f"SlurmdPort={_free_port()}",
            "AuthType=auth/munge",
            "CredType=cred/munge",
            f"AuthInfo=socket={self.munge_socket}",
            "SlurmUser=root",
            "SlurmdUser=root",
            f"StateSaveLocation={r}/state",
            f"SlurmdSpoolDir={r}/spool",
            f"SlurmctldPidFile={r}/slurmctld.pid",
            f"SlurmdPidFile={r}/slurmd.pid",
            f"SlurmctldLogFile={r}/log/slurmctld.log",
            f"SlurmdLogFile={r}/log/slurmd.log",
            # no cgroups in containers: processes tracked by parent pid, no task binding, no accounting
            "ProctrackType=proctrack/linuxproc",
            "TaskPlugin=task/none",
            "JobAcctGatherType=jobacct_gather/none",
            "AccountingStorageType=accounting_storage/none",
            "SelectType=select/cons_tres",
            "SelectTypeParameters=CR_CPU",
            "SchedulerType=sched/backfill",
            "MpiDefault=none",
            "ReturnToService=2",
            f"KillWait={self.kill_wait}",
            "MinJobAge=86400",  # finished jobs stay visible to squeue (the watcher's source of states)
            "SlurmdParameters=config_overrides",  # the node may declare more CPUs than the machine has
            f"NodeName={self.node} NodeAddr=127.0.0.1 NodeHostname={host} CPUs={self.cpus} "
            f"RealMemory={self.memory_mb} State=UNKNOWN",
            "PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP",
        ]
        self.conf.write_text("\n".join(lines) + "\n")

    def env(self) -> dict[str, str]:
        """Environment variables of the Slurm commands of this cluster."""
        return {"SLURM_CONF": str(self.conf)}

    def _run(self, *cmd: str) -> None:
        env = {**os.environ, **self.env()}
        env["PATH"] = env.get("PATH", "") + os.pathsep + "/usr/sbin:/sbin"
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()}")

    def start(self, timeout: float = 60.0, export_env: bool = True) -> LocalSlurmCluster:
        """Write the configuration, start munged, slurmctld and slurmd, wait until the node is idle.

        :raises RuntimeError: a program is missing, or the node does not come up within ``timeout`` s.
        """
        missing = self.missing_binaries()
        if missing:
            raise RuntimeError(
                f"Slurm programs not found: {missing}; install them with "
                "'apt-get install slurmctld slurmd slurm-client munge' (scripts/setup.sh does)"
            )
        if os.geteuid() != 0:
            raise RuntimeError("LocalSlurmCluster must start as root (slurmd runs jobs as their users)")
        for sub in ("munge", "state", "spool", "log"):
            (self.root / sub).mkdir(parents=True, exist_ok=True)
        self.munge_socket.parent.mkdir(mode=0o755, exist_ok=True)
        self.munge_socket.parent.chmod(0o755)
        key = self.root / "munge" / "munge.key"
        if not key.exists():
            key.write_bytes(os.urandom(1024))
            key.chmod(0o400)
        self._write_conf()
        if export_env:
            os.environ.update(self.env())
        m = self.root / "munge"
        self._run(
            "munged",
            f"--socket={self.munge_socket}",
            f"--key-file={key}",
            f"--pid-file={m}/munged.pid",
            f"--log-file={m}/munged.log",
            f"--seed-file={m}/munged.seed",
        )
        self._run("slurmctld", "-i")  # -i: ignore a stale saved state
        self._run("slurmd", "-N", self.node)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            proc = subprocess.run(
                ["sinfo", "--noheader", "--format=%T", f"--nodes={self.node}"],
                env={**os.environ, **self.env()},
                capture_output=True,
                text=True,
            )
            if proc.stdout.strip() == "idle":
                return self
            time.sleep(0.5)
        self.stop()
        logs = "\n".join(p.read_text()[-2000:] for p in (self.root / "log").glob("*.log"))
        raise RuntimeError(f"Slurm node {self.node} not idle after {timeout:.0f} s; logs:\n{logs}")

    def stop(self) -> None:
        """Cancel every job, stop slurmd, slurmctld and munged (by their pid files)."""
        if self.conf.exists():
            subprocess.run(
                ["scancel", "--full", f"--nodelist={self.node}"],
                env={**os.environ, **self.env()},
                capture_output=True,
            )
        for pid_file in ("slurmd.pid", "slurmctld.pid", "munge/munged.pid"):
            _terminate(self.root / pid_file)
        shutil.rmtree(self.munge_socket.parent, ignore_errors=True)

    def __enter__(self) -> LocalSlurmCluster:
        return self.start()

    def __exit__(self, *exc: tp.Any) -> None:
        self.stop()


def _terminate(pid_file: Path, timeout: float = 10.0) -> None:
    """SIGTERM the process of ``pid_file``, SIGKILL it if it is still there after ``timeout`` s."""
    try:
        pid = int(pid_file.read_text().split()[0])
    except (FileNotFoundError, IndexError, ValueError):
        return
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    os.kill(pid, signal.SIGKILL)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_pointcloud.experiments.slurm", description="A one-node Slurm in a folder."
    )
    parser.add_argument("action", choices=["start", "stop"])
    parser.add_argument("root", help="folder of the cluster's files")
    parser.add_argument("--cpus", type=int, default=os.cpu_count() or 1, help="CPUs of the node")
    args = parser.parse_args(argv)
    cluster = LocalSlurmCluster(args.root, cpus=args.cpus)
    if args.action == "start":
        cluster.start(export_env=False)
        print(f"export SLURM_CONF={cluster.conf}")
    else:
        cluster.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
