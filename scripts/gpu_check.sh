#!/usr/bin/env bash
# The first time a GPU is lent (≤ 8 minutes): the CUDA tests, the quick recipe on the CPU and with
# device=cuda (their reports compared), and the teacher / policy-update benchmarks GPU against
# CPU. Needs a CUDA build of torch==2.13.0 in .venv (scripts/setup_venv.sh from PyPI on Linux);
# PYTHON overrides the interpreter. Writes logs and both run folders under OUT (default
# /tmp/gpu_check); every step has its own time limit, and a failed step does not stop the others.
#   bash scripts/gpu_check.sh
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
OUT=${OUT:-/tmp/gpu_check}
mkdir -p "$OUT"
status=0
step() {  # step NAME SECONDS CMD...: run with a time limit, log to OUT/NAME.log, say how it went
  local name=$1 limit=$2
  shift 2
  local t0=$SECONDS
  timeout "$limit" "$@" >"$OUT/$name.log" 2>&1
  local rc=$?
  echo "[gpu_check] $name: rc=$rc, $((SECONDS - t0)) s (log: $OUT/$name.log)"
  [ $rc -eq 0 ] || status=1
  tail -n 25 "$OUT/$name.log"
}
"$PY" - <<'PY' || { echo "[gpu_check] torch sees no CUDA GPU: install a CUDA build of torch==2.13.0 in .venv"; exit 2; }
import torch
assert torch.cuda.is_available(), torch.__version__
print("[gpu_check]", torch.__version__, "CUDA", torch.version.cuda, torch.cuda.get_device_name(0))
PY
step cuda_tests 120 "$PY" -m pytest -q -rs tests/test_device.py
QUICK=(train recipes/quick.yaml learner.progress=false learner.logger=none)
step quick_cpu 100 "$PY" -m torchrl_veronica.cli "${QUICK[@]}" --run-dir "$OUT/quick_cpu"
step quick_cuda 100 "$PY" -m torchrl_veronica.cli "${QUICK[@]}" device=cuda --run-dir "$OUT/quick_cuda"
step quick_compare 10 "$PY" - "$OUT/quick_cpu/report.json" "$OUT/quick_cuda/report.json" <<'PY'
import json, math, sys
a, b = (json.load(open(p))["results"] for p in sys.argv[1:3])
worst = {}
def walk(x, y, path):
    if isinstance(x, dict):
        for k in x:
            walk(x[k], y.get(k) if isinstance(y, dict) else None, (*path, k))
    elif isinstance(x, (int, float)) and isinstance(y, (int, float)):
        rel = abs(x - y) / max(abs(x), 1e-12)
        key = (path[0], path[1])  # condition, variant
        worst[key] = max(worst.get(key, 0.0), rel if math.isfinite(rel) else math.inf)
walk(a, b, ())
print("largest relative difference of any reported number, CUDA run vs CPU run:")
for (cond, variant), rel in sorted(worst.items()):
    print(f"  {cond:<18}{variant:<14}{rel:.2e}")
PY
step teacher_and_update_ratio 110 "$PY" benchmarks/device_ratio.py --device cuda
step training_throughput_cuda 40 "$PY" benchmarks/training_throughput.py --quick --device cuda --storage memory
echo "[gpu_check] done, status $status; outputs in $OUT"
exit $status
