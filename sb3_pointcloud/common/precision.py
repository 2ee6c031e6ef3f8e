"""Mixed precision and compiled passes for the point-cloud encoders.

``mixed_precision=None`` (fp32), ``"bf16"`` or ``"auto"`` (bf16 where it is measured to train as well as fp32
and faster: a CPU with bf16 matrix units, docs/results.md "bf16 mixed precision"); :class:`LowPrecisionMLP`
runs PointNet's no-grad passes with every activation in one dtype, optionally through ``torch.compile``.
"""

from __future__ import annotations

import contextlib
import functools
import os
import shutil
import warnings
from typing import Any

import torch as th
from torch import nn
from torch.nn import functional as F

from sb3_pointcloud.common.checks import all_finite

#: ``mixed_precision`` names and the autocast dtype of each
MIXED_PRECISION_DTYPES: dict[str, th.dtype] = {"bf16": th.bfloat16}


#: ``mixed_precision="auto"``: bf16 where it is measured to train as well as fp32 and faster (PointNet and the
#: DrQ CNN on a CPU with bf16 matrix units, docs/results.md "bf16 mixed precision" and "PlaNet-100k"), fp32
#: elsewhere
AUTO_PRECISION = "auto"


def check_mixed_precision(mixed_precision: str | None, allow_auto: bool = False) -> str | None:
    """``None`` (fp32), a key of :data:`MIXED_PRECISION_DTYPES` or (with ``allow_auto``) ``"auto"``, else a
    ``ValueError``."""
    allowed = [*MIXED_PRECISION_DTYPES, *([AUTO_PRECISION] if allow_auto else [])]
    if mixed_precision is not None and mixed_precision not in allowed:
        raise ValueError(f"mixed_precision must be None (fp32) or one of {allowed}, got {mixed_precision!r}")
    return mixed_precision


@functools.cache
def cpu_has_bf16_units() -> bool:
    """Whether this CPU has bf16 matrix units (Intel AMX or AVX512-BF16), where bf16 matmuls run several
    times faster than fp32; elsewhere bf16 is emulated and slower."""
    try:
        return bool(th.cpu._is_amx_tile_supported() or th.cpu._is_avx512_bf16_supported())
    except AttributeError:  # private helpers of torch.cpu, absent in some builds
        return False


@functools.cache
def have_cpp_compiler() -> bool:
    """Whether ``torch.compile``'s CPU backend finds a C++ compiler (``$CXX``, ``g++`` or ``clang++``)."""
    return any(shutil.which(c) for c in (os.environ.get("CXX", ""), "g++", "clang++") if c)


def resolve_auto_precision(device: th.device) -> tuple[str | None, bool]:
    """``mixed_precision="auto"`` on ``device``: ``("bf16", compile_passes)`` on a CPU with bf16 matrix units
    (the passes compiled when a C++ compiler is there), else ``(None, False)`` (fp32)."""
    if device.type == "cpu" and cpu_has_bf16_units():
        return "bf16", have_cpp_compiler()
    return None, False


def autocast(mixed_precision: str | None, device: th.device) -> contextlib.AbstractContextManager:
    """``torch.autocast`` to the dtype of ``mixed_precision`` on ``device`` (CPU or CUDA), or a no-op: matmuls
    and convolutions run in bf16 (the CPU's AMX / AVX512-BF16 units, a GPU's tensor cores) on fp32 master
    weights, while autocast keeps reductions such as LayerNorm statistics in fp32."""
    if mixed_precision is None:
        return contextlib.nullcontext()
    return th.autocast(device_type=device.type, dtype=MIXED_PRECISION_DTYPES[mixed_precision])


def _mlp_in_one_dtype(
    points: th.Tensor, layers: list[tuple[str, tuple[Any, ...]]], out_weight_t: th.Tensor
) -> th.Tensor:
    """``(M, C_in)`` points through ``layers`` (see :class:`LowPrecisionMLP`) and the last weight."""
    h = points.to(out_weight_t.dtype)
    for kind, args in layers:
        if kind == "linear":
            h = F.linear(h, *args)
        elif kind == "norm":
            h = F.layer_norm(h, *args)
        else:
            h = h.relu_()  # h is the fresh output of a Linear or LayerNorm
    return h @ out_weight_t


def _max_over_points(
    points: th.Tensor, layers: list[tuple[str, tuple[Any, ...]]], out_weight_t: th.Tensor, indices: bool
) -> th.Tensor:
    """Max-pool over the points of ``(B, N, C_in)``: the ``(B, C_out)`` maxima (pre-bias, in the layers'
    dtype) or, with ``indices``, the winning point of each (sample, channel)."""
    b, n, c = points.shape
    h = _mlp_in_one_dtype(points.reshape(b * n, c), layers, out_weight_t).reshape(b, n, -1)
    return h.max(dim=1).indices if indices else h.amax(dim=1)


_compiled_max_over_points: Any = None
#: the first error of a compiled pass, after which every pass runs eagerly
_compile_failure: Exception | None = None
#: ``(shape, dtypes, indices)`` of the compiled passes checked against the eager pass (see
#: :func:`_checked_compiled_pool`)
_verified_compiled: set[tuple[Any, ...]] = set()
#: how far a compiled pass's maxima may lie from the eager ones, relative to ``1 + |max|``, per dtype
_AGREEMENT_TOLERANCE = {th.float32: 1e-4, th.bfloat16: 5e-2}


class CompiledPassMismatch(RuntimeError):
    """A compiled pass disagreed with the eager pass on the same points."""


def _checked_compiled_pool(
    points: th.Tensor, layers: list[tuple[str, tuple[Any, ...]]], out_weight_t: th.Tensor, indices: bool
) -> th.Tensor:
    """The compiled :func:`_max_over_points`, checked against the eager pass: every call's result must be
    plausible (winners in ``[0, N)``, maxima finite where the points are), and the first call of each shape
    and dtype must agree with the eager features (the maxima, or the eager features at the compiled winners,
    within rounding: near-ties may pick another point). Otherwise :class:`CompiledPassMismatch`, and the
    caller runs every pass eagerly. torch 2.13's CPU inductor was seen to return garbage winners and NaN
    maxima for this graph with 2 threads and AVX2 code (``ATEN_CPU_CAPABILITY=avx2`` on an AVX512 CPU), so
    a compiled pass is never trusted unchecked."""
    result = _compiled_pool()(points, layers, out_weight_t, indices)
    b, n, _ = points.shape
    if not all_finite(points):
        return result  # nothing to hold it against: the eager pass is not finite either
    if indices:
        plausible = bool(((result >= 0) & (result < n)).all())
    else:
        plausible = all_finite(result)
    key = (tuple(points.shape), points.dtype, out_weight_t.dtype, indices)
    if plausible and key in _verified_compiled:
        return result
    if plausible:
        features = _mlp_in_one_dtype(points.reshape(b * n, -1), layers, out_weight_t).reshape(b, n, -1)
        maxima = features.amax(dim=1).float()
        got = features.gather(1, result[:, None, :]).squeeze(1).float() if indices else result.float()
        tolerance = _AGREEMENT_TOLERANCE.get(out_weight_t.dtype, 5e-2) * (1 + maxima.abs())
        if bool(((got - maxima).abs() <= tolerance).all()):
            _verified_compiled.add(key)
            return result
    raise CompiledPassMismatch(
        f"the compiled pass over {tuple(points.shape)} {points.dtype} points disagrees with the eager pass "
        f"({'winners' if indices else 'maxima'}{'' if plausible else ' out of range or not finite'})"
    )


def _compiled_pool() -> Any:
    """``torch.compile`` of :func:`_max_over_points`, made on first use (one graph per chunk shape and
    dtype; the weights are inputs, so optimizer steps do not recompile)."""
    global _compiled_max_over_points
    if _compiled_max_over_points is None:
        _compiled_max_over_points = th.compile(_max_over_points, dynamic=False)
    return _compiled_max_over_points


class LowPrecisionMLP:
    """A ``mlp_ln`` stack and a last weight run with every activation in one dtype, LayerNorm included
    (autocast would run LayerNorm in fp32 and convert each activation twice; on CPU, LayerNorm's memory
    traffic is then the largest cost of a bf16 PointNet pass). Weights are converted once per pass.
    No autograd: for the argmax / inference passes of :class:`PointNetExtractor`.

    :param mlp: the ``mlp_ln`` stack (Linear, LayerNorm, ReLU modules).
    :param out_weight: the last layer's weight (its bias does not move the max).
    :param dtype: the dtype of every activation (bf16 for mixed precision).
    :param compiled: run :meth:`max_over_points` / :meth:`argmax_over_points` through ``torch.compile``
        (fused LayerNorm + ReLU + casts + max-pool) for chunks of ``compiled_samples`` samples.
    :param compiled_samples: the chunk size that is compiled (``None``: every shape); other shapes (the
        last, smaller chunk, acting on one observation) run eagerly rather than compile again.
    """

    def __init__(
        self,
        mlp: nn.Sequential,
        out_weight: th.Tensor,
        dtype: th.dtype,
        compiled: bool = False,
        compiled_samples: int | None = None,
    ):
        self.dtype = dtype
        self.compiled = compiled
        self.compiled_samples = compiled_samples
        self.layers: list[tuple[str, tuple[Any, ...]]] = []
        for module in mlp:
            if isinstance(module, nn.Linear):
                bias = None if module.bias is None else module.bias.to(dtype)
                self.layers.append(("linear", (module.weight.to(dtype), bias)))
            elif isinstance(module, nn.LayerNorm):
                weight = None if module.weight is None else module.weight.to(dtype)
                bias = None if module.bias is None else module.bias.to(dtype)
                self.layers.append(("norm", (module.normalized_shape, weight, bias, module.eps)))
            else:
                self.layers.append(("relu", ()))
        self.out_weight_t = out_weight.to(dtype).t()

    def __call__(self, points: th.Tensor) -> th.Tensor:
        """``(..., C_in)`` points -> ``(prod(...), C_out)`` pre-bias features, in ``dtype``."""
        with th.autocast(device_type=points.device.type, enabled=False):
            return _mlp_in_one_dtype(points.reshape(-1, points.shape[-1]), self.layers, self.out_weight_t)

    def _pool(self, points: th.Tensor, indices: bool) -> th.Tensor:
        global _compile_failure
        use_compiled = self.compiled and self.compiled_samples in (None, points.shape[0])
        with th.autocast(device_type=points.device.type, enabled=False):
            if use_compiled and _compile_failure is None:
                try:
                    return _checked_compiled_pool(points, self.layers, self.out_weight_t, indices)
                except Exception as error:  # no working toolchain (e.g. Python headers missing), or a
                    _compile_failure = error  # miscompiled pass: run eagerly
                    if isinstance(error, CompiledPassMismatch):
                        cause = f"the compiled pass is wrong here ({error}); a torch / inductor bug"
                    else:
                        cause = f"torch.compile failed ({type(error).__name__}: {error})"
                        cause += "; install a C++ compiler and the Python headers"
                    warnings.warn(
                        f"compile_passes: {cause}. PointNet's passes run eagerly from now on (the right "
                        "numbers, slower); features_extractor_kwargs=dict(compile_passes=False) says so "
                        "up front.",
                        RuntimeWarning,
                        stacklevel=2,
                    )
            return _max_over_points(points, self.layers, self.out_weight_t, indices)

    def max_over_points(self, points: th.Tensor) -> th.Tensor:
        """``(B, N, C_in)`` -> ``(B, C_out)`` max over the points of the pre-bias features, in ``dtype``."""
        return self._pool(points, indices=False)

    def argmax_over_points(self, points: th.Tensor) -> th.Tensor:
        """``(B, N, C_in)`` -> ``(B, C_out)`` index of the point that wins each channel's max."""
        return self._pool(points, indices=True)
