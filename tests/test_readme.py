"""The README's "Using it" snippet runs exactly as written, prints its result and learns."""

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
def test_snippet_runs_as_written_and_beats_random(tmp_path):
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
    found = re.search(r"DrQ ([\d.]+) m, random policy ([\d.]+) m", proc.stdout)
    assert found, proc.stdout
    trained, random = map(float, found.groups())
    assert trained < 0.75 * random, proc.stdout  # 1000 steps: typically 9-14 m against 23 m
