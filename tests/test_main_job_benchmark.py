"""``benchmarks/main_job.py`` at a tiny budget: one seed, its table with the do-nothing reference."""

from envs import load_benchmark


def test_main_job_benchmark_writes_its_table(tmp_path):
    bench = load_benchmark("main_job")
    extra = ["--timesteps", "40", "--learning-starts", "32", "--eval-episodes", "4"]
    text = bench.main(["--seeds", "1", "--out", str(tmp_path), "--", *extra])
    assert (tmp_path / "main_job.md").read_text().strip() == text
    assert "| 0 |" in text and "doing nothing (m)" in text and "Goal" in text
