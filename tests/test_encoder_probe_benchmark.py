"""``benchmarks/encoder_probe.py`` at a tiny budget: a header and one RMSE curve per encoder."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("mode", ["offset", "critic", "moving"])
def test_encoder_probe_prints_a_curve_per_encoder(mode):
    critic = mode == "critic"
    cmd = [sys.executable, "benchmarks/encoder_probe.py", "--samples", "24", "--steps", "3"]
    cmd += {"offset": [], "critic": ["--critic"], "moving": ["--frames", "2"]}[mode]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    run = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300, check=True)
    lines = run.stdout.splitlines()
    task = "MovingReacher3D, 2 frames" if mode == "moving" else "Reacher3D offsets"
    assert lines[0].startswith(f"{task}, 24 clouds (distinct points per cloud: median"), run.stdout
    assert ("critic's best action" in lines[0]) == critic, lines[0]
    if mode == "moving":  # the data's bounds, then the curves
        assert "test clouds miss a sphere" in lines[1] and "from sphere fits" in lines[1], lines[1]
        lines = lines[1:]
    rows = {line.split()[0]: line.split("(")[0].split()[1:] for line in lines[1:]}
    assert set(rows) == {"pointnet", "pointpatch_st"}, run.stdout
    for row in rows.values():
        # three thirds; MovingReacher3D: "goal / velocity / observable velocity" each
        rmse = [float(v) for v in row if v != "/"]
        assert len(rmse) == (9 if mode == "moving" else 3), row
        assert all(0 < v < 60 for v in rmse), row  # metres: offsets are 5-15 m long, actions move <= 35 m
