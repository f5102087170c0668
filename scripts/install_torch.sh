#!/bin/sh
# Install torch into the virtual environment of PYTHON, unless a torch already imports there (a CUDA
# build installed by hand is kept; `make setup` stays idempotent).
#
#   scripts/install_torch.sh PYTHON [PIP_OPTION ...]     e.g. scripts/install_torch.sh .venv/bin/python -q
#
# Without an NVIDIA driver (no nvidia-smi on PATH, no /proc/driver/nvidia) the CPU build comes from
# PyTorch's CPU wheel index: PyPI's Linux x86-64 torch is the CUDA build, gigabytes of CUDA libraries
# a CPU machine cannot use. When that index cannot be used (unreachable, or no such wheel for this
# platform) the default index is tried, as it is from the start on a machine with a driver.
#
# Environment: OMNIBENCH_TORCH_VERSION (default 2.13.0), OMNIBENCH_TORCH_CPU_INDEX (default
# https://download.pytorch.org/whl/cpu). PIP_OPTIONs go to every pip call (tests pass --dry-run).
set -u
PY=${1:?usage: scripts/install_torch.sh PYTHON [PIP_OPTION ...]}
shift
VERSION=${OMNIBENCH_TORCH_VERSION:-2.13.0}
CPU_INDEX=${OMNIBENCH_TORCH_CPU_INDEX:-https://download.pytorch.org/whl/cpu}

if have=$("$PY" -c "import torch; print(torch.__version__)" 2>/dev/null); then
  echo "torch $have is installed: kept"
  exit 0
fi

if ! command -v nvidia-smi >/dev/null 2>&1 && [ ! -e /proc/driver/nvidia ]; then
  echo "no NVIDIA driver: installing torch==$VERSION (CPU build) from $CPU_INDEX"
  # few retries and a short timeout: an unreachable index should fall back in seconds, not minutes
  if "$PY" -m pip install "$@" --retries 1 --timeout 20 --index-url "$CPU_INDEX" "torch==$VERSION"; then
    exit 0
  fi
  echo "could not install torch==$VERSION from $CPU_INDEX: trying the default index (on Linux x86-64 its torch is the CUDA build)"
fi
exec "$PY" -m pip install "$@" "torch==$VERSION"
