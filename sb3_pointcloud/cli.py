"""``sb3-pointcloud``: one console entry point for what the package's modules offer.

``sb3-pointcloud <command> [arguments]`` runs the module behind the command with the arguments; the
``python -m`` forms keep working. ``sb3-pointcloud <command> --help`` says what a command does, gives an
example and then lists the command's own options.

Paper: "On the Efficacy of 3D Point Cloud Reinforcement Learning", https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Command:
    """A sub-command: the module whose ``main(argv)`` runs it, what it does, an example, its ``python -m``."""

    module: str
    short: str
    summary: str
    example: str
    python_m: str


COMMANDS: dict[str, Command] = {
    "train": Command(
        "sb3_pointcloud.main",
        "train the main job (DrQ-PointNet on Reacher3D) and plot its result",
        "the main job: train DrQ with a PointNet encoder on the Reacher3D bandit from 128-point clouds, save "
        "the model, a PNG learning curve and TensorBoard logs, and print the distance to the target next to "
        "doing nothing's and a random policy's (3000 steps at the CPU sizes by default: about 2.3 m against "
        "doing nothing's 10.7 m, in 2-3 min on 2 CPU cores; --paper-sizes for the paper's)",
        "sb3-pointcloud train --timesteps 3000 --output outputs/main",
        "python -m sb3_pointcloud.main",
    ),
    "view": Command(
        "sb3_pointcloud.viz.view",
        "render an env's point clouds (or a policy's episode) to PNG / GIF",
        "render an env's camera frames and processed point cloud (or a saved policy's episode) to PNG / GIF",
        "sb3-pointcloud view sb3_pointcloud/Reacher3D-v0 --steps 4 --gif",
        "python -m sb3_pointcloud.viz",
    ),
    "experiments": Command(
        "sb3_pointcloud.experiments.__main__",
        "run one of the paper's experiments ('list' shows them)",
        "run one of the paper's experiments (agents x seeds, resumable) and write its learning curves and "
        "summary; 'list' shows them all",
        "sb3-pointcloud experiments augmentation --jobs 2",
        "python -m sb3_pointcloud.experiments",
    ),
    "stats": Command(
        "sb3_pointcloud.envs.stats",
        "per-group point counts of a point-cloud env",
        "per-group point counts (before sampling) of a point-cloud env under a random policy",
        "sb3-pointcloud stats --env sb3_pointcloud/dmc-cheetah-run-v0 --episodes 1",
        "python -m sb3_pointcloud.envs.stats",
    ),
    "zoo": Command(
        "sb3_pointcloud.zoo.__main__",
        "RL Zoo's scripts with this package registered",
        "RL Zoo's train / enjoy / record_video / record_training with this package registered (the same as "
        "python -m rl_zoo3.<script>, which works through the install hook)",
        "sb3-pointcloud zoo train --algo drq_pc --env sb3_pointcloud/Reacher3D-v0 "
        "--conf-file zoo_hyperparams/drq_pc.yml",
        "python -m sb3_pointcloud.zoo",
    ),
}


def _overview() -> str:
    width = max(map(len, COMMANDS))
    lines = [f"  {name:<{width}}  {command.short}" for name, command in COMMANDS.items()]
    examples = [f"  {command.example}" for command in COMMANDS.values()]
    return "commands:\n" + "\n".join(lines) + "\n\nexamples:\n" + "\n".join(examples)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sb3-pointcloud",
        description="3D point-cloud reinforcement learning for Stable-Baselines3 (https://arxiv.org/abs/2306.06799).",
        epilog=_overview() + "\n\n'sb3-pointcloud <command> --help' gives a command's options.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "command", choices=sorted(COMMANDS), metavar="command", help="one of: " + ", ".join(COMMANDS)
    )
    parser.add_argument("args", nargs=argparse.REMAINDER, help="the command's arguments")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        build_parser().print_help()
        return 0
    args = build_parser().parse_args(argv[:1])
    command, rest = COMMANDS[args.command], argv[1:]
    if any(flag in rest for flag in ("-h", "--help")) or (args.command == "zoo" and not rest):
        print(f"sb3-pointcloud {args.command}: {command.summary}.\n")
        print(f"example:\n  {command.example}\n")
        print(f"(also: {command.python_m} ...)\n")
        if args.command == "zoo":  # its arguments are RL Zoo's
            print(importlib.import_module(command.module).__doc__)
            return 0
    module = importlib.import_module(command.module)
    sys.argv[0] = f"sb3-pointcloud {args.command}"  # the prog name of the command's parser
    try:
        result = module.main(rest)
    except SystemExit as stop:  # argparse's --help / usage errors
        return int(stop.code or 0) if not isinstance(stop.code, str) else 1
    return result if isinstance(result, int) else 0


if __name__ == "__main__":
    sys.exit(main())
