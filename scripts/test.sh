#!/usr/bin/env bash
# Set up (idempotent) and run the whole test suite with the linters. This is what CI runs.
# Extra arguments go to pytest, e.g. bash scripts/test.sh -m "not slow".
set -euo pipefail
cd "$(dirname "$0")/.."
# ManiSkill3 (and its Vulkan driver) is installed by default for the tests, so CI runs them too.
export SB3PC_MANISKILL=${SB3PC_MANISKILL:-1}
bash scripts/setup.sh
. .venv/bin/activate
export MUJOCO_GL=${MUJOCO_GL:-egl} PYOPENGL_PLATFORM=${PYOPENGL_PLATFORM:-egl}
LINTED=(sb3_pointcloud sb3_pointcloud_zoo_hook.py tests benchmarks docs)
echo "[test] ruff"
ruff check "${LINTED[@]}"
ruff format --check "${LINTED[@]}"
echo "[test] mypy"; mypy
echo "[test] building the fused sparse-conv CPU kernel (cached; tests then share the build)"
python -c "from sb3_pointcloud.common.sparse_conv_kernels import load_cpu_kernels as l; print(l().__file__)"
echo "[test] pytest"
OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} python -m pytest -n 2 --durations=15 "$@"
