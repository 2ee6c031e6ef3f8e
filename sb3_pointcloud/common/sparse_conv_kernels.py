"""The compiled CPU kernels of the submanifold sparse convolution (``csrc/sparse_conv_cpu.cpp``).

Each step of :class:`~sb3_pointcloud.common.sparse_conv.SparseConv3dFunction` on CPU is a gather of rows, a
GEMM with one offset's weight and a scatter-add of the products. In plain PyTorch those are three operators
with a fresh tensor between each; the kernel here runs them per block of rows in small per-thread buffers,
converts the bf16 products while adding them into the fp32 output, and gives every GEMM one shape
(``docs/sparse_conv.md`` has the profile). It is built on first use with ``torch.utils.cpp_extension``
(needs a C++ compiler and ninja, both in the install path of ``scripts/setup.sh``) and cached per machine.

Paper: https://arxiv.org/abs/2306.06799 (SparseConvNet backbone)
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
import time
import warnings
from pathlib import Path
from typing import Any

#: Where the C++ source lives (shipped as package data).
SOURCE = Path(__file__).with_name("csrc") / "sparse_conv_cpu.cpp"

#: Rows per GEMM of the fused kernel: the gathered rows and products of a block (128 channels: 64 KB in
#: bf16) stay in the core's L2 cache, and one fixed shape per layer lets oneDNN build its kernel once.
FUSED_BLOCK_ROWS = 256

#: A build takes about a minute; a lock file older than this is left by a killed build.
STALE_LOCK_SECONDS = 600

_MODULE: Any = None
_FAILURE: str | None = None


def _machine_tag() -> str:
    """A short hash of this CPU's feature flags: the kernel is compiled with ``-march=native``, so a build
    cache shared between different CPUs must not mix their builds."""
    try:
        flags = next(
            line for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("flags")
        )
    except (OSError, StopIteration):
        flags = sys.platform
    return hashlib.sha1(flags.encode()).hexdigest()[:8]


def _missing_tools() -> list[str]:
    from sb3_pointcloud.common.precision import have_cpp_compiler

    missing = []
    if not have_cpp_compiler():
        missing.append("a C++ compiler (Debian: `apt-get install g++ python3-dev`)")
    try:
        import ninja

        os.environ["PATH"] = f"{ninja.BIN_DIR}{os.pathsep}{os.environ.get('PATH', '')}"
    except ImportError:
        if shutil.which("ninja") is None:
            missing.append("ninja (`pip install ninja`)")
    return missing


def clear_stale_lock(build_dir: Path) -> bool:
    """Remove ``build_dir/lock`` if it is older than :data:`STALE_LOCK_SECONDS`: ``torch.utils.cpp_extension``
    waits forever on the lock of a build that was killed (Ctrl-C, a timeout). Returns whether it did."""
    lock = build_dir / "lock"
    try:
        age = time.time() - lock.stat().st_mtime
    except FileNotFoundError:
        return False
    if age < STALE_LOCK_SECONDS:
        return False
    warnings.warn(f"removing {lock}, left {age / 60:.0f} min ago by an interrupted build", stacklevel=2)
    lock.unlink(missing_ok=True)
    return True


def load_cpu_kernels() -> Any:
    """The compiled module (built on first call, then cached in ``TORCH_EXTENSIONS_DIR``).

    :raises RuntimeError: naming what is missing (compiler, ninja) or the compiler's error.
    """
    global _MODULE, _FAILURE
    if _MODULE is not None:
        return _MODULE
    if _FAILURE is not None:
        raise RuntimeError(_FAILURE)
    missing = _missing_tools()
    if missing:
        _FAILURE = "the fused sparse-conv CPU kernel cannot be built: missing " + " and ".join(missing)
        raise RuntimeError(_FAILURE)
    from torch.utils import cpp_extension

    name = f"sb3pc_sparse_conv_cpu_{_machine_tag()}"
    build_dir = Path(cpp_extension._get_build_directory(name, verbose=False))
    clear_stale_lock(build_dir)
    if not (build_dir / f"{name}.so").exists():
        print(
            f"sb3_pointcloud: building the fused sparse-conv CPU kernel in {build_dir} (once, ~1 min)",
            file=sys.stderr,
        )
    try:
        _MODULE = cpp_extension.load(
            name=name,
            sources=[str(SOURCE)],
            extra_cflags=["-O3", "-march=native", "-fopenmp"],
            extra_ldflags=["-fopenmp"],
            verbose=False,
        )
    except Exception as e:  # compiler errors arrive as RuntimeError / CalledProcessError / OSError
        _FAILURE = f"the fused sparse-conv CPU kernel failed to build ({type(e).__name__}: {e})"
        raise RuntimeError(_FAILURE) from e
    return _MODULE


def cpu_kernels_or_none() -> Any:
    """:func:`load_cpu_kernels`, or ``None`` with one warning (the pure-PyTorch steps are used instead)."""
    try:
        return load_cpu_kernels()
    except RuntimeError as e:
        if not getattr(cpu_kernels_or_none, "_warned", False):
            cpu_kernels_or_none._warned = True  # type: ignore[attr-defined]
            warnings.warn(f"{e}; the sparse convolution runs its slower pure-PyTorch steps", stacklevel=3)
        return None
