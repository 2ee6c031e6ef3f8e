"""``benchmarks/train_step.py`` at tiny sizes: the lines an AVX2 CPU prints (no bf16, nothing compiled)."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_train_step_benchmark_without_bf16_or_compile_prints_every_line():
    """``--no-bf16 --skip-compile``: the roofline is taken over the one eager variant (this crashed with a
    TypeError before), the header says why bf16 is off, and the last line is the wall time."""
    cmd = [sys.executable, "benchmarks/train_step.py", "--threads", "1", "--batch-size", "4"]
    cmd += ["--points", "64"]
    cmd += ["--steps", "1", "--warmup", "0", "--rate-size", "256", "--image-size", "36"]
    cmd += ["--no-bf16", "--skip-compile", "--skip-sparse"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    run = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300, check=True)
    out = run.stdout
    lines = out.splitlines()
    assert lines[0].endswith(("bf16=no (--no-bf16)", "bf16=no (no bf16 units; --bf16 to force)")), lines[0]
    for line in ("DrQ-PointNet (K=M=2)", "DrQ-PointNet, unfused reference", "DrQ-PointNet step / roofline"):
        assert any(row.startswith(line) for row in lines), out
    assert not any("bf16" in row or "compiled" in row for row in lines[1:]), out
    assert any(row.startswith("SB3 SAC CnnPolicy 36x36x9") for row in lines), out
    assert lines[-1].startswith("wall time") and lines[-1].endswith("(this benchmark, set-up included)"), out
