#!/usr/bin/env bash
# Idempotent set-up of a fresh Debian machine for sb3_pointcloud: Debian packages for headless
# rendering, a virtual environment in .venv with torch 2.13.0 (CPU) installed first, then the package.
# Usage: bash scripts/setup.sh            (core + dmc + zoo + cluster + extra + tests + docs extras)
#        SB3PC_MANISKILL=1 bash scripts/setup.sh   (also ManiSkill3 + a Vulkan driver)
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
VENV=${VENV:-.venv}
TORCH_VERSION=2.13.0
# slurmctld slurmd slurm-client munge: the one-node Slurm the cluster-launcher tests start (docs/cluster.md)
# g++ python3-dev: torch.compile's CPU backend (the compiled PointNet passes of the bf16 default) and the
# fused sparse-conv CPU kernel (torch.utils.cpp_extension)
APT_PACKAGES=(libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libgles2 libosmesa6 postgresql
  slurmctld slurmd slurm-client munge g++ python3-dev)

have_all_debs() {
  for p in "$@"; do dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || return 1; done
}

if command -v apt-get >/dev/null 2>&1 && ! have_all_debs "${APT_PACKAGES[@]}"; then
  echo "[setup] installing Debian packages: ${APT_PACKAGES[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${APT_PACKAGES[@]}" >/dev/null
fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "[setup] creating $VENV"
  "$PY" -m venv "$VENV"
fi
# shellcheck disable=SC1091
. "$VENV/bin/activate"

EXTRAS="dmc,pybullet,zoo,cluster,extra,tests,docs"
if [ "${SB3PC_MANISKILL:-0}" = "1" ]; then EXTRAS="$EXTRAS,maniskill"; fi
# One stamp per extras set, so alternating the two commands does not reinstall each time.
STAMP="$VENV/.sb3pc-installed-${EXTRAS//,/-}"
WANT="$(sha1sum < pyproject.toml | cut -d' ' -f1)"
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$WANT" ]; then
  python -m pip install -q --upgrade pip
  # torch first, pinned: a bare 'torch' requirement would pull a multi-GB CUDA build.
  python -m pip install -q "torch==$TORCH_VERSION"
  python -m pip install -q -e ".[$EXTRAS]"
  python - <<PYEOF
import torch, sys
if not torch.__version__.startswith("$TORCH_VERSION"):
    sys.exit(f"torch was replaced by {torch.__version__}; expected $TORCH_VERSION")
PYEOF
  echo "$WANT" > "$STAMP"
fi
if [ "${SB3PC_MANISKILL:-0}" = "1" ]; then bash scripts/setup_vulkan.sh; fi
echo "[setup] ready: $(python -c 'import sb3_pointcloud, torch; print("sb3_pointcloud", sb3_pointcloud.__version__, "torch", torch.__version__)')"
