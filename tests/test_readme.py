"""The README's "Using it" snippet runs exactly as written, prints its result and beats doing nothing."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def using_it_snippet() -> str:
    section = README.read_text().split("## Using it", 1)[1]
    match = re.search(r"```python\n(.*?)```", section, re.DOTALL)
    assert match, "no python block in the README's 'Using it' section"
    return match.group(1)


def test_snippet_shows_progress_and_a_result():
    code = using_it_snippet()
    assert "progress_bar=True" in code and "print(" in code


@pytest.mark.slow
def test_snippet_runs_as_written_and_beats_doing_nothing(tmp_path):
    """The snippet (1500 steps, seed 0) ends within 60% of doing nothing's distance: it printed 3.1 m against
    10.9 m. Doing nothing, not the random policy (22.8 m), is the bar: random moves overshoot. Shown to fail
    untrained: with ``learning_starts=5000`` (no update in the 1500 steps) the same code printed DrQ 11.4 m,
    doing nothing 10.9 m (seed 1 trained: 3.1 m too)."""
    pytest.importorskip("mujoco")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, "-c", using_it_snippet()],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    found = re.search(r"DrQ ([\d.]+) m, doing nothing ([\d.]+) m, random policy ([\d.]+) m", proc.stdout)
    assert found, proc.stdout
    trained, do_nothing, random = map(float, found.groups())
    assert do_nothing < random, proc.stdout
    assert trained < 0.6 * do_nothing, proc.stdout
