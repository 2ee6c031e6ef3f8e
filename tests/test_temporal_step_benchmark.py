"""``benchmarks/temporal_step.py`` at a tiny budget: one update time and ratio per temporal encoder, the
point patches with and without the translated-copies path, one-hot and the point patches with and without
the terminal-target shortcut, and the FPS / kNN profile."""

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_temporal_step_times_each_encoder_and_the_ablation():
    cmd = [sys.executable, "benchmarks/temporal_step.py", "--frames", "1", "--steps", "1", "--warmup", "0"]
    cmd += ["--ablate-translated-copies", "--ablate-terminal-target"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    run = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300, check=True)
    rows = re.findall(r"^  (DrQ .+?)\s+([\d.]+) ms\s+([\d.]+)x one-hot\s+CPU\s+([\d.]+) ms", run.stdout, re.M)
    labels = [label for label, *_ in rows]
    assert labels == [
        "DrQ PointNet one-hot 1 frame",
        "DrQ PointNet late fusion 1 frame",
        "DrQ PointNet keypoints 1 frame",
        "DrQ PointPatch ST 1 frame",
        "DrQ PointPatch ST 1 frame, copies one by one",
        "DrQ PointNet one-hot 1 frame, next-state passes",
        "DrQ PointPatch ST 1 frame, next-state passes",
    ], run.stdout
    assert all(float(ms) > 0 and float(cpu) > 0 for _, ms, _, cpu in rows), run.stdout
    assert float(rows[0][2]) == 1.0
    for name in ("farthest_point_sampling", "knn_patches"):
        assert re.search(rf"^  {name}\s+[\d.]+ ms\s+[\d.]+%", run.stdout, re.M), run.stdout
