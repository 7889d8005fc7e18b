"""Median task error of several finished runs in one table (paper Table 2, M-DOF reaching).

``veronica report --compare RUN [RUN ...]`` reads each run's ``config.yaml`` (which task, how
many degrees of freedom) and ``report.json`` and tabulates, per condition, the median task error
of every variant and of the TO baseline, one row per run labelled by its task (``kuka3_reach
(3 DOF)``). A multi-seed run (``seeds: [...]``, ``RUN/seed<k>/``) gives the mean ± sample std
across seeds of the per-seed medians (its report across seeds holds ``task_error.median``; the
baseline's comes from the seeds' own ``report.json``). A folder written by ``veronica evaluate
RUN evaluation.k=v`` (``RUN/evaluations/<k=v>/``) is a run too.

The comparison is written as ``compare.md`` (the tables) and ``compare.json``::

    {"statistic": "task_error.median", "conditions": [...], "variants": [...],
     "runs": [{"run": path, "task": name, "dof": M, "label": str, "seeds": [...] | None,
               "baseline": cell | None, "results": {condition: {variant: cell}}}]}

with ``cell = {"mean", "std", "values"}`` (one value and std 0 for a single-seed run).
"""

from __future__ import annotations

import json
import os
import statistics
from collections.abc import Iterable
from pathlib import Path

from .._utils import atomic_write
from .report import format_number, variant_label

__all__ = ["compare_runs", "render_compare_markdown", "run_summary", "write_compare"]

STATISTIC = "task_error.median"


def _cell(values: list[float]) -> dict:
    vals = [float(v) for v in values]
    return {
        "mean": statistics.fmean(vals),
        "std": statistics.stdev(vals) if len(vals) > 1 else 0.0,
        "values": vals,
    }


def _read_json(path: Path) -> dict:
    if not path.is_file():
        raise FileNotFoundError(
            f"{str(path)!r} is missing: the run is not finished (run `veronica report "
            f"{path.parent}` once its evaluation exists)"
        )
    return json.loads(path.read_text())


def run_summary(run_dir: str | os.PathLike) -> dict:
    """Median task error per condition × variant (and of the TO baseline) of one finished run.

    Raises:
        FileNotFoundError: ``run_dir`` has no ``config.yaml`` or no ``report.json``.
        ValueError: the report lacks the median task error of a variant.
    """
    from ..config import load_config
    from ..run import RunFolder, make_task

    run = RunFolder(run_dir)
    run_dir = run.root
    cfg = load_config(run.require_config())
    report = _read_json(run.report_json)
    task = make_task(cfg)
    dof = len(task.bullet.joint_indices)
    seeds = report.get("seeds")
    results: dict = {}
    for cond in report["conditions"]:
        results[cond] = {}
        for variant, entry in report["results"][cond].items():
            if seeds is not None:  # report across seeds: {stat: {"values": per-seed values}}
                value = entry.get(STATISTIC, {}).get("values")
            else:
                value = entry.get("task_error", {}).get("median")
                value = None if value is None else [value]
            if value is None:
                raise ValueError(
                    f"{str(run_dir / 'report.json')!r}: no median task error for condition "
                    f"{cond!r} × variant {variant!r}"
                )
            results[cond][variant] = _cell(value)
    if seeds is None:
        baseline = _cell([report["baseline"]["task_error"]["median"]])
    else:
        per_seed = [run.seed(s).report_json for s in seeds]
        baseline = None
        if all(p.is_file() for p in per_seed):
            baseline = _cell(
                [json.loads(p.read_text())["baseline"]["task_error"]["median"] for p in per_seed]
            )
    return {
        "run": str(run_dir),
        "task": cfg.task.name,
        "dof": dof,
        "label": f"{cfg.task.name} ({dof} DOF)",
        "seeds": None if seeds is None else list(seeds),
        "baseline": baseline,
        "results": results,
    }


def compare_runs(run_dirs: Iterable[str | os.PathLike]) -> dict:
    """:func:`run_summary` of every run, with the union of their conditions and variants."""
    runs = [run_summary(d) for d in run_dirs]
    if not runs:
        raise ValueError("--compare needs at least one run folder")
    conditions: list = []
    variants: list = []
    for r in runs:
        for cond, row in r["results"].items():
            conditions += [cond] if cond not in conditions else []
            variants += [v for v in row if v not in variants]
    return {"statistic": STATISTIC, "conditions": conditions, "variants": variants, "runs": runs}


def _fmt(cell: dict | None) -> str:
    if cell is None:
        return "—"
    if len(cell["values"]) == 1:
        return format_number(cell["mean"])
    return f"{format_number(cell['mean'])} ± {format_number(cell['std'])}"


def render_compare_markdown(comparison: dict) -> str:
    """One table per condition: rows the runs (by task), columns TO baseline + variants."""
    variants = comparison["variants"]
    out = [
        "# Median task error across runs (paper Table 2)",
        "",
        "Median over the evaluation rollouts of the final task error (m). A multi-seed run gives "
        "mean ± sample std across its seeds of the per-seed medians. The TO baseline is "
        "undisturbed in every table.",
        "",
        "Runs:",
        "",
    ]
    for r in comparison["runs"]:
        seeds = f"seeds {r['seeds']}" if r["seeds"] is not None else "one seed"
        out.append(f"* {r['label']}: `{r['run']}` ({seeds})")
    conds = comparison["conditions"]
    if conds:  # the paper's layout: one column per run (M = 3, 5, 7), undisturbed
        first = "undisturbed" if "undisturbed" in conds else conds[0]
        runs = comparison["runs"]
        out += [
            "",
            f"## Table 2 layout ({first})",
            "",
            "| | " + " | ".join(r["label"] for r in runs) + " |",
            "|---|" + "---|" * len(runs),
            "| TO baseline | " + " | ".join(_fmt(r["baseline"]) for r in runs) + " |",
        ]
        for v in variants:
            cells = [_fmt(r["results"].get(first, {}).get(v)) for r in runs]
            out.append(f"| {variant_label(v)} | " + " | ".join(cells) + " |")
    for cond in conds:
        out += [
            "",
            f"## {cond}",
            "",
            "| run | TO baseline | " + " | ".join(variant_label(v) for v in variants) + " |",
            "|---|---|" + "---|" * len(variants),
        ]
        for r in comparison["runs"]:
            row = r["results"].get(cond, {})
            cells = [_fmt(row.get(v)) for v in variants]
            out.append(f"| {r['label']} | {_fmt(r['baseline'])} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def write_compare(comparison: dict, out: str | os.PathLike) -> tuple[Path, Path]:
    """Write ``out`` (Markdown) and the JSON beside it (same stem, ``.json``), atomically."""
    out = Path(out)
    if out.suffix == ".json":
        raise ValueError(f"--out names the Markdown file (e.g. compare.md), got {str(out)!r}")
    js_path = out.with_suffix(".json")
    text = json.dumps(comparison, indent=2)
    md_text = render_compare_markdown(comparison)
    md = atomic_write(out, lambda p: p.write_text(md_text))
    js = atomic_write(js_path, lambda p: p.write_text(text))
    return md, js
