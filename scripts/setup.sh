#!/usr/bin/env bash
# Set up SoftGPT on a fresh Debian/Ubuntu machine: system packages, a virtual
# environment in .venv, and the package with its pinned dependencies. Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."

# open3d needs libusb-1.0 to import
if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null && SUDO="sudo"
  $SUDO apt-get install -y -q libusb-1.0-0 >/dev/null 2>&1 || {
    $SUDO apt-get update -q >/dev/null && $SUDO apt-get install -y -q libusb-1.0-0 >/dev/null; }
fi

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3
[ -x .venv/bin/python ] || "$PY" -m venv .venv
# torch==2.13.0 is pinned in setup.cfg: the CPU build (a plain "torch" would pull a multi-GB CUDA build)
if ! .venv/bin/python -c "import softgpt_cli, torch, taichi, open3d, h5py, ray, stable_baselines3, safetensors, xdist" >/dev/null 2>&1; then
  .venv/bin/pip install -q --upgrade pip 2>&1 | grep -v "^WARNING: Location" || true
  .venv/bin/pip install -q -e '.[test,ray]' 2>&1 | grep -v -e "^WARNING: Location" -e BuildBackendWarning || true
fi
.venv/bin/python -c "import softgpt_cli, torch, taichi, open3d, h5py" >/dev/null
