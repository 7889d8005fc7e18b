#!/usr/bin/env bash
# Create .venv (once) with the pinned CPU torch first, then the project with its test, dev and crocoddyl (reference solver) extras.
# Idempotent: re-running only installs what changed in pyproject.toml.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv" >&2
  "$PY" -m venv .venv
fi
stamp=.venv/.torchrl_veronica_installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "[setup] installing torch==2.13.0 (CPU) and the project (first run takes a few minutes)" >&2
  .venv/bin/python -m pip install -q "torch==2.13.0" >&2
  .venv/bin/python -m pip install -q -e ".[test,dev,crocoddyl]" >&2
  touch "$stamp"
fi
