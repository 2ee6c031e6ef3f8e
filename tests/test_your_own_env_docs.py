"""The examples of docs/your_own_env.md run exactly as written and print / write what the page says."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"
PAGE = DOCS / "your_own_env.md"


def examples() -> list[tuple[str, str]]:
    """``(section heading, code)`` of every python block of the page."""
    found, heading = [], ""
    for part in re.split(r"(```python\n.*?```)", PAGE.read_text(), flags=re.DOTALL):
        if part.startswith("```python"):
            found.append((heading, part[len("```python\n") : -3]))
        else:
            headings = re.findall(r"^#+ (.+)$", part, flags=re.MULTILINE)
            heading = headings[-1] if headings else heading
    return found


EXAMPLES = examples()
SLOW = {"Training, several workers"}


def test_page_has_the_examples_and_images():
    assert [h for h, _ in EXAMPLES] == [
        "Gymnasium MuJoCo envs",
        "Any dm_control task",
        "Several cameras, groups by name",
        "Training, several workers",
        "Any other simulator: depth images and camera matrices",
        "Points from the env: variable-size clouds",
    ]
    assert "HalfCheetah-v5" in EXAMPLES[0][1] and '("hopper", "hop")' in EXAMPLES[1][1]
    images = re.findall(r"\]\((images/[^)]+\.png)\)", PAGE.read_text())
    assert len(images) == 3 and all((DOCS / image).is_file() for image in images)
    assert "STATS_TABLE" not in PAGE.read_text()


@pytest.mark.parametrize(
    ("heading", "code"),
    [pytest.param(h, c, marks=[pytest.mark.slow] if h in SLOW else [], id=h) for h, c in EXAMPLES],
)
def test_example_runs_as_written(heading, code, tmp_path):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    # A printed shape is the one the comment announces.
    for shape in re.findall(r"print\(obs\.shape.*# (\(\d+, \d+\))", code):
        assert proc.stdout.startswith(shape), (shape, proc.stdout)
    for out in re.findall(r'run_viewer\(.*out="([^"]+)"', code):
        assert (tmp_path / out / "step_00010.png").is_file()
    if heading in SLOW:
        assert "SAC on 2 point-cloud workers: 400 steps" in proc.stdout, proc.stdout
