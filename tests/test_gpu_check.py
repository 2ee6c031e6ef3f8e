"""The prepared GPU check (``benchmarks/gpu_check.sh``) and its DMC speed run, on the CPU."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_experiment_speed_trains_for_a_wall_time():
    pytest.importorskip("mujoco")
    out = subprocess.run(
        [
            *(sys.executable, "benchmarks/experiment_speed.py", "reacher3d", "--agents", "DrQ PointNet"),
            *("--warmup", "5", "--seconds", "2", "--hp", "batch_size=4", "--env-kwargs", "image_size=32"),
        ],
        cwd=ROOT,
        env=dict(os.environ, OMP_NUM_THREADS="1"),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    rate = re.search(r"training\s+([\d.]+) steps/s", out.stdout)
    assert rate and float(rate.group(1)) > 0, out.stdout


@pytest.mark.slow
def test_gpu_check_dry_run_prints_every_figure(tmp_path):
    pytest.importorskip("mujoco")
    env = dict(
        os.environ,
        OUT=str(tmp_path),
        GPU_CHECK_DEVICE="cpu",
        # small matmuls for the roofline: a 2048^2 bf16 matmul takes a minute where bf16 is emulated (AVX2)
        GPU_CHECK_ARGS="--batch-size 8 --points 64 --steps 1 --warmup 0 --skip-sparse --rate-size 256 --bf16",
        GPU_CHECK_DMC_SECONDS="5",
        GPU_CHECK_THREADS="1",
        OMP_NUM_THREADS="1",
    )
    proc = subprocess.run(
        ["bash", "benchmarks/gpu_check.sh"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900
    )
    log = (tmp_path / "gpu_check.log").read_text()
    assert proc.returncode == 0, proc.stderr[-2000:]
    for figure in ("DrQ-PointNet, bf16", "ours ms", "training", "no ManiSkill PPO steps/s"):
        assert figure in log, log[-3000:]
    assert "FAILED" not in log, log[-3000:]
