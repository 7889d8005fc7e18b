"""Extrapolate a finished run's measured stage times to another recipe's scale (e.g. the paper's).

Reads ``RUN/timings.json`` (``torchrl_veronica.pipeline.stage_timings``) and ``RUN/config.yaml``
of a measured run and a target recipe, and scales every stage with the work it does:

* first solve, primal TO update, primal PL update, dual update: linear in ``N·T`` (every one is
  batched over the ``N`` trajectories of ``T`` steps; the DDP iteration counts are assumed to be
  those measured);
* policy update: linear in ``N·T·epochs``, times ``--batch-factor`` (the per-sample cost at the
  target's minibatch size over the one at the measured size, e.g. from
  ``benchmarks/training_throughput.py``; 1 by default, which is optimistic when the target's
  minibatch is smaller);
* per variant, the mean measured ADMM iteration times ``--admm-iterations`` (default: the
  target's ``admm.max_iterations``; the paper reports 5-15);
* TO baseline solve and evaluation: unchanged when the evaluation settings are (100 starts).

Variants the target trains but the run did not measure are left out (and listed). Run::

    python scripts/extrapolate_timings.py RUN recipes/kuka5_reach.yaml [--admm-iterations 5]

prints a Markdown table (stage, measured s, scale factor, extrapolated h) and the total.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from torchrl_veronica.config import load_config
from torchrl_veronica.pipeline import stage_timings
from torchrl_veronica.tasks import make_task

ADMM_STAGES = ("primal_to", "policy", "primal_pl", "dual")


def _work(cfg) -> tuple[int, int, int]:
    """``(N, T, epochs)`` of a recipe."""
    horizon = make_task(cfg.task.name, **cfg.task.options).horizon
    return cfg.task.num_initial_conditions, horizon, cfg.learner.epochs


def extrapolate(
    timings: dict,
    measured_cfg,
    target_cfg,
    *,
    admm_iterations: int | None = None,
    batch_factor: float = 1.0,
) -> dict:
    """Scaled stage times (s) of ``target_cfg`` from ``timings`` measured under ``measured_cfg``.

    Returns ``{"rows": [(stage, measured_s, factor, extrapolated_s)], "total_s": float,
    "missing_variants": [...]}``; ``measured_s`` of an ADMM stage is its mean per iteration.
    """
    if batch_factor <= 0:
        raise ValueError(f"batch_factor must be > 0, got {batch_factor!r}")
    n0, t0, e0 = _work(measured_cfg)
    n1, t1, e1 = _work(target_cfg)
    iters = target_cfg.admm.max_iterations if admm_iterations is None else int(admm_iterations)
    if iters < 1:
        raise ValueError(f"admm_iterations must be >= 1, got {admm_iterations!r}")
    trajectories = (n1 * t1) / (n0 * t0)
    samples_epochs = trajectories * e1 / e0 * batch_factor
    rows = []
    if "first_solve" in timings:
        rows.append(("first solve", timings["first_solve"], trajectories))
    missing = []
    for variant in target_cfg.loss.variants:
        per = timings.get(variant)
        if not isinstance(per, dict) or not per.get("iterations"):
            missing.append(variant)
            continue
        for stage in ADMM_STAGES:
            if stage not in per:
                continue
            # primal TO is measured from iteration 2 on (iteration 1 shares the first solve);
            # since session 8 the last iteration has no PL and dual updates (``runs`` says in
            # how many iterations a stage ran; older timings lack it and ran every stage
            # but the first primal TO in every iteration)
            every = per["iterations"] - 1 if stage == "primal_to" else per["iterations"]
            count = per.get("runs", {}).get(stage, every)
            if count < 1:
                continue
            mean = per[stage] / count
            scale = samples_epochs if stage == "policy" else trajectories
            runs = iters - (per["iterations"] - count)
            rows.append((f"{variant}: {stage} x {runs}", mean, scale * runs))
    for stage in ("baseline_solve", "evaluation"):
        if stage in timings:
            rows.append((stage.replace("_", " "), timings[stage], 1.0))
    table = [(name, s, f, s * f) for name, s, f in rows]
    return {
        "rows": table,
        "total_s": sum(r[3] for r in table),
        "missing_variants": missing,
        "work": {"measured": (n0, t0, e0), "target": (n1, t1, e1), "admm_iterations": iters},
    }


def render(result: dict) -> str:
    """Markdown table of :func:`extrapolate`'s result."""
    (n0, t0, e0), (n1, t1, e1) = result["work"]["measured"], result["work"]["target"]
    lines = [
        f"measured N = {n0}, T = {t0}, {e0} epochs -> target N = {n1}, T = {t1}, {e1} epochs, "
        f"{result['work']['admm_iterations']} ADMM iterations per variant",
        "",
        "| stage | measured (s) | factor | extrapolated (h) |",
        "|---|---|---|---|",
    ]
    for name, s, f, x in result["rows"]:
        lines.append(f"| {name} | {s:.1f} | {f:.3g} | {x / 3600:.2f} |")
    lines.append(f"| **total** | | | **{result['total_s'] / 3600:.1f}** |")
    if result["missing_variants"]:
        lines.append(f"\nnot measured, left out: {', '.join(result['missing_variants'])}")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("target_recipe")
    parser.add_argument("--admm-iterations", type=int, default=None)
    parser.add_argument("--batch-factor", type=float, default=1.0)
    args = parser.parse_args(argv)
    run_dir = Path(args.run_dir)
    if not (run_dir / "timings.json").is_file():
        print(f"error: {str(run_dir / 'timings.json')!r} is missing", file=sys.stderr)
        return 2
    result = extrapolate(
        stage_timings(run_dir),
        load_config(run_dir / "config.yaml"),
        load_config(args.target_recipe),
        admm_iterations=args.admm_iterations,
        batch_factor=args.batch_factor,
    )
    print(render(result))
    print(json.dumps({"total_h": result["total_s"] / 3600}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
