#!/usr/bin/env bash
# The test command of the README: sets up .venv if needed, then runs the suite (slow tests excluded
# unless VERONICA_SLOW=1) on VERONICA_TEST_WORKERS pytest-xdist workers (default 2; 0 runs it in
# this one process, e.g. for --pdb). Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_venv.sh
marker=(-m "not slow")
[ "${VERONICA_SLOW:-0}" = 1 ] && marker=()
workers=(-n "${VERONICA_TEST_WORKERS:-2}" --dist loadgroup)
exec .venv/bin/python -m pytest "${marker[@]}" "${workers[@]}" "$@"
