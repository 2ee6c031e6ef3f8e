"""The main job (``python -m sb3_pointcloud.main``): a smoke run writes its outputs; a slow run learns."""

import json

import pytest

from sb3_pointcloud.main import main


def test_main_job_smoke_run_writes_outputs(tmp_path):
    """A smoke run (48 steps, 16 updates): the outputs and both references exist; nothing about learning."""
    args = ["--timesteps", "48", "--learning-starts", "32", "--eval-episodes", "4", "--no-progress-bar"]
    summary = main([*args, "--output", str(tmp_path)])
    for key in ("model", "learning_curve"):
        assert (tmp_path / summary[key].split("/")[-1]).stat().st_size > 0
    written = json.loads((tmp_path / "summary.json").read_text())
    assert written["timesteps"] == 48 and written["sizes"]["batch_size"] == 32
    # doing nothing stays at the start (5-15 m away); random moves of up to 20 m overshoot
    assert 5 <= summary["do_nothing_mean_distance"] <= 15
    assert summary["random_policy_mean_distance"] > summary["do_nothing_mean_distance"]
    assert summary["fraction_of_do_nothing"] == pytest.approx(
        summary["final_mean_distance"] / summary["do_nothing_mean_distance"]
    )
    assert any((tmp_path / "tensorboard").rglob("events.out.tfevents.*"))


@pytest.mark.slow
def test_drq_pointnet_learns_reacher3d(tmp_path):
    """The main job at its default budget and sizes (3000 steps) ends within half of doing nothing's
    distance (it reaches about 21%: 2.0-2.4 m against 10.7 m, docs/results/main_job.md). Shown to fail
    untrained: with ``--learning-starts 4000`` (no update in the 3000 steps) seed 0 ended at 11.19 m, 105%
    of doing nothing's."""
    summary = main(["--eval-episodes", "100", "--output", str(tmp_path), "--no-progress-bar"])
    assert summary["final_mean_distance"] < 0.5 * summary["do_nothing_mean_distance"], summary
