"""``benchmarks/aux_loss_probe.py`` at a tiny budget: the auxiliary losses alone move the encoder, the fresh
one stays as built, each gives a held-out R^2 per state dimension; unknown variants are refused."""

import numpy as np
import pytest
from envs import load_benchmark


def test_each_variant_gives_an_r2_per_state_dimension(capsys):
    out = load_benchmark("aux_loss_probe").main(
        [
            "--task",
            "cartpole-swingup",
            "--episodes",
            "2",
            "--updates",
            "3",
            "--variants",
            "fresh,inverse,both",
        ]
    )
    assert set(out) == {"fresh", "inverse", "both"}
    assert all(r2.shape == (5,) and np.isfinite(r2).all() for r2 in out.values())  # cart x, cos, sin, 2 rates
    assert not np.allclose(out["fresh"], out["inverse"])  # 3 updates of the inverse loss changed the features
    printed = capsys.readouterr().out
    assert "the auxiliary losses alone for 3 updates" in printed and "loss nan" in printed  # fresh: no loss


def test_unknown_variants_are_refused():
    with pytest.raises(SystemExit):
        load_benchmark("aux_loss_probe").main(["--variants", "fresh,contrastive"])
