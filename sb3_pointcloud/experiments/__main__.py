"""CLI: ``python -m sb3_pointcloud.experiments <name> [--seeds 3] [--timesteps N] [--jobs 2] [--out DIR]``.

Trains the experiment's agents x seeds from the zoo hyperparameter files in parallel processes (resumable:
finished runs are skipped, partial ones redone), then writes ``learning_curves.png`` and ``summary.md``
(and, for analysis experiments, their table and figure) into ``--out``. ``list`` shows all experiments.

``--cluster slurm`` submits every run as a Slurm job instead (submitit), with ``--cpus-per-run``,
``--gpus-per-run``, ``--time-limit``, ``--partition``; ``--status`` shows the runs done / running / failed;
``--resume`` waits for the jobs of a launcher that was killed. See docs/cluster.md.

Paper: https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from sb3_pointcloud.experiments.configs import (
    EXPERIMENTS,
    apply_overrides,
    get_experiment,
    parse_assignments,
    split_task_label,
)
from sb3_pointcloud.experiments.hyperparams import DEFAULT_ZOO_DIR
from sb3_pointcloud.experiments.schema import AgentConfig, ExperimentConfig


def list_experiments() -> str:
    lines = []
    for exp in EXPERIMENTS.values():
        size = " [GPU-sized]" if exp.gpu_sized else ""
        lines.append(f"{exp.name}{size}: {exp.description}")
        if exp.agents:
            lines.append(f"    agents: {', '.join(a.label for a in exp.agents)}")
        lines.append(f"    {exp.command}")
    return "\n".join(lines)


def select_agents(exp: ExperimentConfig, tasks: str | None, agents: str | None) -> list[AgentConfig]:
    """The agents of ``exp`` on the comma-separated ``tasks`` (multi-task experiments, whose labels begin with
    the task) and with the comma-separated ``agents`` labels (with or without the task); ``None``: all."""
    known_tasks = exp.extra.get("tasks", [])
    selected = list(exp.agents)
    if tasks:
        wanted_tasks = [t.strip() for t in tasks.split(",")]
        unknown = sorted(set(wanted_tasks) - set(known_tasks))
        if unknown:
            raise ValueError(f"{exp.name} has no task {unknown}; its tasks: {known_tasks}")
        selected = [a for a in selected if split_task_label(a.label)[0] in wanted_tasks]
    if agents:
        wanted = [a.strip() for a in agents.split(",")]

        def name(label: str) -> str | None:  # "DrQ CNN RGB 3 frames" of "cheetah-run DrQ CNN RGB 3 frames"
            task, rest = split_task_label(label)
            return rest if task in known_tasks else None

        selected = [a for a in selected if a.label in wanted or name(a.label) in wanted]
        if not selected:
            raise ValueError(f"no agent of {exp.name} among {wanted}")
    return selected


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_pointcloud.experiments",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("name", help="experiment name, or 'list'")
    parser.add_argument("--seeds", type=int, default=None, help="number of seeds (default: the experiment's)")
    parser.add_argument(
        "--first-seed",
        type=int,
        default=0,
        help="run only seeds FIRST_SEED .. SEEDS - 1 (e.g. --seeds 2 --first-seed 1: seed 1 alone, seed 0 "
        "ran elsewhere); the summary covers every finished seed below --seeds",
    )
    parser.add_argument(
        "--timesteps", type=int, default=None, help="steps per run (default: the experiment's)"
    )
    parser.add_argument("--jobs", type=int, default=None, help="parallel runs (default: min(2, cpu count))")
    parser.add_argument("--out", default=None, help="output folder (default: runs/<name>)")
    parser.add_argument(
        "--agents",
        default=None,
        help="comma-separated agent labels to run (default: all); the summary also shows the other agents "
        "with finished runs in --out",
    )
    parser.add_argument(
        "--tasks",
        default=None,
        help="multi-task experiments (planet-100k): comma-separated tasks to run, e.g. "
        "cheetah-run,reacher-easy (default: all); --agents then also takes the labels without the task",
    )
    parser.add_argument(
        "--reuse", action="append", default=[], help="copy identical finished runs from this folder"
    )
    parser.add_argument(
        "--reuse-only",
        action="store_true",
        help="train nothing: gather the identical finished runs of the --reuse folders into --out (a results "
        "folder assembled from other experiments') and list the runs none of them has",
    )
    parser.add_argument(
        "--zoo-dir", default=str(DEFAULT_ZOO_DIR), help="folder of the zoo hyperparameter files"
    )
    parser.add_argument(
        "--eval-episodes", type=int, default=None, help="deterministic evaluation episodes per run"
    )
    parser.add_argument(
        "--hp", nargs="*", default=[], help="KEY=VALUE hyperparameter overrides for every agent"
    )
    parser.add_argument("--env-kwargs", nargs="*", default=[], help="KEY=VALUE env kwargs for every agent")
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--checkpoint-every",
        type=int,
        default=None,
        help="agent steps between the checkpoints of each run (default: a tenth of its budget; 0: none); an "
        "interrupted run continues from its last one",
    )
    parser.add_argument(
        "--diagnostics-every",
        type=int,
        default=0,
        help="gradient updates between the encoder diagnostics of each run (to <run>/diagnostics.jsonl; "
        "0: none)",
    )
    parser.add_argument("--summary-only", action="store_true", help="only rewrite the plots and tables")
    engine = parser.add_argument_group("cluster engine (docs/cluster.md)")
    engine.add_argument(
        "--cluster",
        choices=["slurm", "local"],
        default=None,
        help="submit each run as a submitit job: to Slurm, or to local processes (default: --jobs processes)",
    )
    engine.add_argument("--cpus-per-run", type=int, default=1, help="CPUs of each run (its torch threads)")
    engine.add_argument("--gpus-per-run", type=int, default=0, help="GPUs of each run (with --device cuda)")
    engine.add_argument("--time-limit", type=int, default=24 * 60, help="minutes per run (Slurm --time)")
    engine.add_argument("--partition", default=None, help="Slurm partition (default: the cluster's default)")
    engine.add_argument("--mem-gb", type=float, default=None, help="memory per run in GB")
    engine.add_argument("--sbatch", nargs="*", default=[], help="KEY=VALUE further sbatch options")
    engine.add_argument(
        "--max-retries", type=int, default=2, help="resubmissions of a run whose job was cancelled or killed"
    )
    engine.add_argument("--poll", type=float, default=30.0, help="seconds between looks at the jobs")
    engine.add_argument(
        "--resume", action="store_true", help="wait for the live jobs of an earlier (killed) launcher"
    )
    engine.add_argument("--status", action="store_true", help="show the runs done / running / failed; exit")
    args = parser.parse_args(argv)

    if args.name == "list":
        print(list_experiments())
        return 0
    exp = get_experiment(args.name)
    all_agents = list(exp.agents)
    try:
        exp.agents = select_agents(exp, args.tasks, args.agents)
    except ValueError as error:
        parser.error(str(error))
    apply_overrides(exp, parse_assignments(args.hp), parse_assignments(args.env_kwargs))
    if args.eval_episodes is not None:
        exp.eval_episodes = args.eval_episodes
    out = args.out or os.path.join("runs", exp.name)
    seeds = exp.seeds if args.seeds is None else args.seeds
    start = time.perf_counter()

    if exp.kind == "point-stats":
        from sb3_pointcloud.experiments.analyses import run_point_stats

        run_point_stats(exp, out)
        print(f"wrote {out}/point_stats.md ({time.perf_counter() - start:.0f} s)")
        return 0

    from sb3_pointcloud.experiments.runner import run_experiment, summarize, with_finished_agents

    launcher = None
    refusals: tuple[type[Exception], ...] = ()  # a launcher's refusal to start: a message, not a traceback
    if args.cluster is not None or args.status:
        from sb3_pointcloud.experiments.cluster import (
            ClusterResources,
            LiveJobsError,
            SubmititLauncher,
            format_status,
            grid_status,
        )

        refusals = (LiveJobsError,)
        resources = ClusterResources(
            cpus=args.cpus_per_run,
            gpus=args.gpus_per_run,
            time_limit_min=args.time_limit,
            partition=args.partition,
            mem_gb=args.mem_gb,
            sbatch=parse_assignments(args.sbatch),
        )
        launcher = SubmititLauncher(
            args.cluster or "slurm",
            resources,
            max_retries=args.max_retries,
            resume=args.resume,
            poll_s=args.poll,
            max_in_flight=args.jobs if args.cluster == "local" else None,
        )
        if args.status:
            rows = grid_status(exp, out, seeds, launcher)
            print(format_status(rows))
            return 0
    elif args.resume:
        parser.error("--resume waits for cluster jobs: give --cluster")

    failed: list[str] = []
    if args.summary_only:
        summarize(with_finished_agents(exp, all_agents, out, seeds), out, seeds)
    else:
        if (
            exp.gpu_sized
            and args.timesteps is not None
            and exp.paper_timesteps
            and args.timesteps < exp.paper_timesteps
        ):
            print(f"note: {args.timesteps} < paper budget {exp.paper_timesteps}: a shortened run")
        try:
            status = run_experiment(
                exp,
                out,
                seeds=seeds,
                timesteps=args.timesteps,
                jobs=args.jobs,
                zoo_dir=args.zoo_dir,
                reuse=args.reuse,
                device=args.device,
                launcher=launcher,
                summary_agents=all_agents,
                first_seed=args.first_seed,
                checkpoint_every=args.checkpoint_every,
                diagnostics_every=args.diagnostics_every,
                train=not args.reuse_only,
            )
        except refusals as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        failed = status["failed"]
    if exp.kind == "robustness":
        from sb3_pointcloud.experiments.analyses import run_robustness

        run_robustness(exp, out, seeds, args.zoo_dir)
        print(f"wrote {out}/robustness.md, robustness.png")
    elif exp.kind == "maxpool":
        from sb3_pointcloud.experiments.analyses import run_maxpool

        run_maxpool(exp, out, args.zoo_dir)
        print(f"wrote {out}/maxpool.md, maxpool_*.png")
    print(f"wrote {out}/summary.md, learning_curves.png ({time.perf_counter() - start:.0f} s)")
    if failed:
        print(f"{len(failed)} runs failed: {failed}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
