"""The ``sb3-pointcloud`` console entry point: sub-commands, their help, and a real run."""

from __future__ import annotations

import shutil
import subprocess
import sys
from importlib.metadata import entry_points

import pytest

from sb3_pointcloud.cli import COMMANDS, main


def test_console_script_is_installed():
    scripts = {ep.name: ep.value for ep in entry_points(group="console_scripts")}
    assert scripts["sb3-pointcloud"] == "sb3_pointcloud.cli:main"
    assert shutil.which("sb3-pointcloud") is not None


def test_overview_lists_every_command(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name, command in COMMANDS.items():
        assert name in out and command.example in out


@pytest.mark.parametrize("name", list(COMMANDS))
def test_each_command_help_says_what_and_gives_an_example(name, capsys):
    assert main([name, "--help"]) == 0
    out = capsys.readouterr().out
    assert COMMANDS[name].summary in out and COMMANDS[name].example in out
    if name != "zoo":  # then the command's own options (zoo's are RL Zoo's)
        assert "usage:" in out and "--" in out.split("usage:", 1)[1]


def test_unknown_command_fails_with_the_choices():
    proc = subprocess.run(
        [sys.executable, "-m", "sb3_pointcloud.cli", "bogus"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2 and "invalid choice: 'bogus'" in proc.stderr and "train" in proc.stderr


def test_a_command_runs(capsys):
    pytest.importorskip("mujoco")
    assert main(["stats", "--env", "sb3_pointcloud/Reacher3D-v0", "--episodes", "1", "--steps", "2"]) == 0
    assert "agent" in capsys.readouterr().out
    assert main(["experiments", "list"]) == 0
    assert "augmentation" in capsys.readouterr().out
