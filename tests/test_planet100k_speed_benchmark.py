"""``benchmarks/planet100k_speed.py`` at a tiny budget: one row per agent, every part and the CPU column."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_planet100k_speed_prints_steps_per_second_and_the_split():
    cmd = [sys.executable, "benchmarks/planet100k_speed.py", "--task", "cartpole-swingup"]
    cmd += ["--agents", "DrQ PointNet one-hot 3 frames", "--hp", "batch_size=4"]
    cmd += ["--warmup", "6", "--warm-updates", "2", "--steps", "4"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    run = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600, check=True)
    lines = run.stdout.splitlines()
    assert lines[0].startswith("cartpole-swingup, 4 steps after 6 + 2, 1 thread(s)"), run.stdout
    assert lines[1].split() == ["agent", "steps/s", "render", "points", "policy", "update", "other", "cpu"]
    row = lines[2]
    assert row.startswith("cartpole-swingup DrQ PointNet one-hot 3 frames"), run.stdout
    numbers = [float(v) for v in row.split()[-7:]]
    assert all(v >= 0 for v in numbers[:-2]) and numbers[0] > 0, row  # "other" may round below zero
    assert numbers[1] > 0 and numbers[4] > 0, row  # a render and an update were timed
