"""PointNet's no-autograd passes through ``torch.compile`` (``compile_passes=True``): the same pooled
features and max-pool winners as the eager passes, in fp32 and bf16, for the compiled chunk shape and for
the other shapes (which run eagerly)."""

import warnings

import numpy as np
import pytest
import torch as th
from envs import projection_loss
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


def _check_agreement(mixed_precision, batch_sizes, atol, monkeypatch):
    """The compiled passes agree with the eager ones, and they did run compiled: no fallback to the eager
    pass happened (a fallback warns with a ``RuntimeWarning``, here an error, and sets ``_compile_failure``),
    and the compiled chunk's shape was checked against the eager pass. Shown to fail when compiling falls
    back: with ``_compiled_pool`` raising, the ``RuntimeWarning`` is raised as an error."""
    from sb3_pointcloud.common import precision

    monkeypatch.setattr(precision, "_compile_failure", None)
    monkeypatch.setattr(precision, "_verified_compiled", set())
    eager, compiled = _pair(mixed_precision)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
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
    assert precision._compile_failure is None
    assert {key[3] for key in precision._verified_compiled} == {False, True}, "a pass did not run compiled"


def test_compiled_bf16_passes_agree_with_eager(monkeypatch):
    # one full chunk (compiled) and a batch with a smaller last chunk and acting on one cloud (eager)
    _check_agreement("bf16", [CHUNK, CHUNK + 1, 1], atol=0.1, monkeypatch=monkeypatch)


@pytest.mark.slow
def test_compiled_fp32_passes_agree_with_eager(monkeypatch):
    _check_agreement(None, [CHUNK, 2 * CHUNK + 3], atol=1e-4, monkeypatch=monkeypatch)


def test_compiled_passes_give_the_same_training_gradient_path():
    """With autograd, the winners are found by the compiled pass and recomputed eagerly: gradients reach
    every parameter of the point MLP and the head."""
    _, compiled = _pair("bf16")
    x = th.rand(CHUNK, N_POINTS, 6)
    projection_loss(compiled(x)).backward()
    assert all(
        p.grad is not None and th.isfinite(p.grad).all() and p.grad.abs().sum() > 0
        for p in compiled.parameters()
    )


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


@pytest.mark.parametrize("wrong", ["out of range", "in range", "not finite"])
def test_a_wrong_compiled_pass_is_caught_and_the_eager_one_runs(monkeypatch, wrong):
    """A miscompiled pass (torch 2.13's inductor returned garbage winners and NaN maxima with 2 threads and
    AVX2 code) is caught by the check against the eager pass: a warning, the eager numbers, eager from then
    on."""
    from sb3_pointcloud.common import precision

    def miscompiled(points, layers, out_weight_t, indices):
        b, n = points.shape[:2]
        c = out_weight_t.shape[1]
        if indices:
            return th.full((b, c), n + 7 if wrong == "out of range" else 0, dtype=th.long)
        fill = float("nan") if wrong == "not finite" else -5.0
        return th.full((b, c), fill, dtype=out_weight_t.dtype)

    monkeypatch.setattr(precision, "_compile_failure", None)
    monkeypatch.setattr(precision, "_verified_compiled", set())
    monkeypatch.setattr(precision, "_compiled_pool", lambda: miscompiled)
    eager, compiled = _pair("bf16")
    x = th.rand(CHUNK, N_POINTS, 6) * 2 - 1
    with pytest.warns(RuntimeWarning, match="the compiled pass is wrong here"):
        winners = compiled.argmax_points(x)
    th.testing.assert_close(winners, eager.argmax_points(x), rtol=0, atol=0)
    assert isinstance(precision._compile_failure, precision.CompiledPassMismatch)
    monkeypatch.setattr(precision, "_compile_failure", None)
    with th.no_grad(), pytest.warns(RuntimeWarning, match="the compiled pass is wrong here"):
        out = compiled(x)
    with th.no_grad():
        th.testing.assert_close(out, eager(x))


def test_a_right_compiled_pass_is_checked_once_per_shape(monkeypatch):
    """The real compiled pass agrees with the eager one: its shape is marked checked, and no warning."""
    import warnings

    from sb3_pointcloud.common import precision

    monkeypatch.setattr(precision, "_compile_failure", None)
    monkeypatch.setattr(precision, "_verified_compiled", set())
    _, compiled = _pair("bf16")
    x = th.rand(CHUNK, N_POINTS, 6) * 2 - 1
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        compiled.argmax_points(x)
        compiled.argmax_points(x)
    assert precision._compile_failure is None
    assert {key[3] for key in precision._verified_compiled} == {True}
