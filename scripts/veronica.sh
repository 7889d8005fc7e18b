#!/usr/bin/env bash
# Run the `veronica` console script from .venv, creating it first if needed.
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
bash "$here/scripts/setup_venv.sh"
exec "$here/.venv/bin/veronica" "$@"
