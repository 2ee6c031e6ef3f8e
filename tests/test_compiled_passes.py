"""PointNet's no-autograd passes through ``torch.compile`` (``compile_passes=True``): the same pooled
features and max-pool winners as the eager passes, in fp32 and bf16, for the compiled chunk shape and for
the other shapes (which run eagerly)."""

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_pointcloud.common.torch_layers import CPU_CHUNK_POINTS, PointNetExtractor

N_POINTS = 256
CLOUD = spaces.Box(-1.0, 1.0, (N_POINTS, 6), np.float32)
CHUNK = 2 * CPU_CHUNK_POINTS // N_POINTS  # samples per compiled bf16 chunk on CPU (fp32: half of it)


def _pair(mixed_precision):
    th.manual_seed(0)
    eager = PointNetExtractor(CLOUD, features_dim=16, mlp_dims=(16, 32, 64), mixed_precision=mixed_precision)
    compiled = PointNetExtractor(
        CLOUD, features_dim=16, mlp_dims=(16, 32, 64), mixed_precision=mixed_precision, compile_passes=True
    )
    compiled.load_state_dict(eager.state_dict())
    return eager, compiled


def _check_agreement(mixed_precision, batch_sizes, atol):
    eager, compiled = _pair(mixed_precision)
    for batch in batch_sizes:
        x = th.rand(batch, N_POINTS, 6) * 2 - 1
        with th.no_grad():
            np.testing.assert_allclose(compiled(x).numpy(), eager(x).numpy(), atol=atol, rtol=0)
        # The winners may differ only where two points tie within rounding: the features there must agree.
        winners = compiled.argmax_points(x)
        assert winners.shape == (batch, 64)
        with th.no_grad():
            features = eager.point_features(x)  # fp32 reference features, (B, N, 64)
        at_winner = features.gather(1, winners[:, None, :]).squeeze(1)
        np.testing.assert_allclose(at_winner.numpy(), features.amax(dim=1).numpy(), atol=atol, rtol=0)


def test_compiled_bf16_passes_agree_with_eager():
    # one full chunk (compiled) and a batch with a smaller last chunk and acting on one cloud (eager)
    _check_agreement("bf16", [CHUNK, CHUNK + 1, 1], atol=0.1)


@pytest.mark.slow
def test_compiled_fp32_passes_agree_with_eager():
    _check_agreement(None, [CHUNK, 2 * CHUNK + 3], atol=1e-4)


def test_compiled_passes_give_the_same_training_gradient_path():
    """With autograd, the winners are found by the compiled pass and recomputed eagerly: gradients reach
    every parameter of the point MLP and the head."""
    _, compiled = _pair("bf16")
    x = th.rand(CHUNK, N_POINTS, 6)
    compiled(x).sum().backward()
    assert all(p.grad is not None and th.isfinite(p.grad).all() for p in compiled.parameters())


def test_compile_passes_needs_the_fused_pool():
    with pytest.raises(ValueError, match="fused_pool"):
        PointNetExtractor(CLOUD, fused_pool=False, compile_passes=True)


def test_a_failing_compile_warns_once_and_runs_eagerly(monkeypatch):
    """No working toolchain (no C++ compiler or Python headers): the same numbers, eagerly, with a warning."""
    from sb3_pointcloud.common import precision

    def broken(*args):
        raise RuntimeError("no compiler")

    monkeypatch.setattr(precision, "_compile_failure", None)
    monkeypatch.setattr(precision, "_compiled_pool", lambda: broken)
    eager, compiled = _pair("bf16")
    x = th.rand(CHUNK, N_POINTS, 6)
    with th.no_grad(), pytest.warns(RuntimeWarning, match="compile_passes: torch.compile failed"):
        out = compiled(x)
    with th.no_grad():
        th.testing.assert_close(out, eager(x))
        compiled(x)  # eager from now on, without the failing compile
    assert isinstance(precision._compile_failure, RuntimeError)
