"""A run's policies rolled out in the teacher's own torch model (no simulator gap).

The run's report measures the policies in PyBullet; this rolls each trained variant out from
the same held-out starts (``evaluation.seed``, ``evaluation.num_initial_conditions``) in
``TorchTaskEnv``, undisturbed and batched over the starts, so the two can be told apart: what
the policy fails to learn (bad in both) from what fails to transfer (good here, bad in PyBullet).

Prints per variant the median and mean cost, the mean task error and, for tasks with an upright
test (the hopper), the shares ending upright and ending upright at the target. A multi-seed run
is read seed folder by seed folder.

    python scripts/policies_in_model.py runs/hopper_2seeds
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from torchrl_veronica import load_policy
from torchrl_veronica.collectors import model_rollout_summary
from torchrl_veronica.config import load_config
from torchrl_veronica.run import run_task


def model_rollouts(run_dir: Path) -> dict[str, dict[str, float]]:
    """``{variant: {"cost_median", "cost_mean", "task_error_mean"[, "upright_percent",
    "reached_percent"]}}`` of
    the finished run in ``run_dir`` (its ``config.yaml`` and final checkpoints)."""
    cfg = load_config(run_dir / "config.yaml")
    task = run_task(cfg)
    ev = cfg.evaluation
    starts = task.sample(
        ev.num_initial_conditions, generator=torch.Generator().manual_seed(ev.seed)
    )
    out = {}
    for variant in cfg.loss.variants:
        out[variant] = model_rollout_summary(task, load_policy(run_dir, variant), starts)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    seeds = sorted(args.run_dir.glob("seed[0-9]*"))
    for run in seeds or [args.run_dir]:
        print(f"{run}: the policies in the torch model")
        for variant, m in model_rollouts(run).items():
            upright = f", upright {m['upright_percent']:.0f} %" if "upright_percent" in m else ""
            if "reached_percent" in m:
                upright += f", upright at the target {m['reached_percent']:.0f} %"
            print(
                f"  {variant:12s} median cost {m['cost_median']:.3g}, mean {m['cost_mean']:.3g}, "
                f"task error {m['task_error_mean']:.3g}{upright}"
            )


if __name__ == "__main__":
    main()
