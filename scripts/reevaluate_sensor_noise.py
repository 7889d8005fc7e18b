"""Re-evaluate a finished run's policies under sensor noise of another ζ (paper Fig. 3b–c).

Loads the saved policies and TO baseline of one (per-seed) run folder, rolls them out in PyBullet
on the run's own held-out starts with uniform ℓ∞ sensor noise of radius ζ, and prints one JSON
line per run: task error (mean), unstable %, median cost and control total variation (mean) of
each variant. The run folder is not modified.

    python scripts/reevaluate_sensor_noise.py runs/table1/seed0 0.05
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from torchrl_veronica.collectors import evaluate_policies
from torchrl_veronica.config import load_config
from torchrl_veronica.evaluation import build_report
from torchrl_veronica.pipeline import _make_task, load_policies


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path, help="a finished run (or RUN/seed<k>) folder")
    parser.add_argument("zeta", type=float, help="sensor noise radius ζ (> 0)")
    args = parser.parse_args(argv)
    if not args.zeta > 0:
        parser.error(f"zeta must be > 0, got {args.zeta}")
    base_path = args.run_dir / "checkpoints" / "baseline.pt"
    if not base_path.is_file():
        parser.error(f"{str(base_path)!r} is missing: is {str(args.run_dir)!r} a finished run?")
    cfg = load_config(
        args.run_dir / "config.yaml",
        [f"evaluation.sensor_noise_zeta={args.zeta}", "evaluation.conditions=[sensor_noise]"],
    )
    task = _make_task(cfg)
    policies = load_policies(args.run_dir, cfg, task)
    ev = cfg.evaluation
    initial = task.sample(
        ev.num_initial_conditions, generator=torch.Generator().manual_seed(ev.seed)
    )
    baseline = torch.load(base_path, weights_only=False)
    results = evaluate_policies(task, policies, initial, ev, baseline=baseline)
    report = build_report(results, unstable_factor=ev.unstable_factor)
    cells = report["results"]["sensor_noise"]
    out = {
        "run": str(args.run_dir),
        "zeta": args.zeta,
        "results": {
            v: {
                "task_error": cells[v]["task_error"]["mean"],
                "unstable": cells[v]["unstable_percent"],
                "cost_median": cells[v]["cost"]["median"],
                "tv": cells[v]["total_variation"]["mean"],
            }
            for v in report["variants"]
        },
    }
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
