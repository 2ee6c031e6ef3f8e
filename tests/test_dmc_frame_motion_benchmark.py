"""``benchmarks/dmc_frame_motion.py`` at a tiny budget: both stacking origins, a correlation each."""

import numpy as np
from envs import load_benchmark


def test_frame_motion_benchmark_correlates_both_origins(capsys):
    out = load_benchmark("dmc_frame_motion").main(["--task", "cheetah-run", "--steps", "6"])
    assert set(out) == {"each", "newest"} and all(np.isfinite(v) for v in out.values())
    assert "stack_origin='newest'" in capsys.readouterr().out
