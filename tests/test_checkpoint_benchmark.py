"""``benchmarks/checkpoint.py`` at a tiny budget: it writes checkpoints and reports their cost."""

from envs import load_benchmark


def test_checkpoint_benchmark_reports_write_time_size_and_share(tmp_path, capsys):
    bench = load_benchmark("checkpoint")
    argv = ["--task", "cartpole-swingup", "--transitions", "60", "--real", "30", "--updates", "2"]
    figures = bench.main([*argv, "--out", str(tmp_path)])
    assert figures["save_s"] > 0 and figures["size_mb"] > 0 and 0 < figures["share"]
    assert (tmp_path / "checkpoints").is_dir()
    assert "checkpoint write" in capsys.readouterr().out
