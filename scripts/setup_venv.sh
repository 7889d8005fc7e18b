#!/usr/bin/env bash
# Create .venv (once) with the pinned torch first, then the project with its test, dev,
# crocoddyl (reference solver), ray (teacher.backend: ray), export (veronica export --format
# onnx) and loggers (learner.logger: tensorboard | wandb) extras. Idempotent: re-running only installs what changed in pyproject.toml (delete .venv
# to switch torch builds).
#
# TORCH_INDEX_URL picks the torch build (default: pip's configured index; from PyPI on Linux that
# is the CUDA build, a few GB):
#   TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu bash scripts/setup_venv.sh    # CPU only
#   TORCH_INDEX_URL=https://download.pytorch.org/whl/cuXXX bash scripts/setup_venv.sh  # CUDA XX.X
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv" >&2
  "$PY" -m venv .venv
fi
torch_source=()
if [ -n "${TORCH_INDEX_URL:-}" ]; then
  torch_source=(--index-url "$TORCH_INDEX_URL")
fi
stamp=.venv/.torchrl_veronica_installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "[setup] installing torch==2.13.0 (from ${TORCH_INDEX_URL:-the default index}) and the" \
    "project (first run takes a few minutes)" >&2
  .venv/bin/python -m pip install -q "torch==2.13.0" ${torch_source[@]+"${torch_source[@]}"} >&2
  .venv/bin/python -m pip install -q -e ".[test,dev,crocoddyl,ray,export,loggers]" >&2
  touch "$stamp"
fi
