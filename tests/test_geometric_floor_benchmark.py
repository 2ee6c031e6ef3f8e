"""``benchmarks/geometric_floor.py``: the sphere fit and the extrapolation are exact where they should be,
and the script's policy reads the velocity from 2 frames (tiny budget)."""

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from envs import load_benchmark

ROOT = Path(__file__).resolve().parents[1]
geometric_floor = load_benchmark("geometric_floor")


def test_fit_sphere_recovers_a_cap_far_from_the_origin_and_refuses_too_few_points():
    rng = np.random.default_rng(0)
    centre, radius = np.array([30.0, -12.0, 7.5]), 1.7
    directions = rng.normal(size=(12, 3)) + np.array([0.0, 0.0, -3.0])  # a cap facing -z, as a camera sees
    points = centre + radius * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    fitted_centre, fitted_radius = geometric_floor.fit_sphere(np.repeat(points.astype(np.float32), 3, axis=0))
    np.testing.assert_allclose(fitted_centre, centre, atol=2e-3)
    assert fitted_radius == pytest.approx(radius, abs=2e-3)
    assert geometric_floor.fit_sphere(np.repeat(points[:3], 5, axis=0)) is None  # 3 distinct points
    centre_of_few, used = geometric_floor.sphere_centre(points[:3], (1.0, 2.5))
    assert not used and np.allclose(centre_of_few, points[:3].mean(axis=0))


@pytest.mark.parametrize("frames", [1, 2, 3])
def test_goal_estimate_extrapolates_a_constant_velocity(frames):
    start, velocity = np.array([1.0, 2.0, 3.0]), np.array([0.5, -4.0, 2.0])
    centres = [start + j * velocity for j in range(frames)]
    expected = centres[-1] + (velocity if frames > 1 else 0.0)
    np.testing.assert_allclose(geometric_floor.goal_estimate(centres), expected)


def test_the_script_reads_the_velocity_from_two_frames_and_not_from_one():
    cmd = [sys.executable, "benchmarks/geometric_floor.py", "--episodes", "8"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    run = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300, check=True)
    rows = dict(re.findall(r"^\| ((?:Moving)?Reacher3D, \d frames?) \| ([\d.]+) \|", run.stdout, re.M))
    assert set(rows) == {label for label, *_ in geometric_floor.TASKS}, run.stdout
    # one frame: the target's speed (3-6 m per frame) is unseen; two frames: a fit of each sphere
    assert float(rows["MovingReacher3D, 1 frame"]) > 2.5, run.stdout
    assert float(rows["MovingReacher3D, 2 frames"]) < 1.0, run.stdout
    assert float(rows["Reacher3D, 1 frame"]) < 1.0, run.stdout
