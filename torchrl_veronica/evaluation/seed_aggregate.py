"""Report across training seeds: per-seed ``report.json`` dicts → mean ± sample std over seeds.

A recipe with ``seeds: [0, 1, 2]`` runs one full training + evaluation per seed, each writing its
own report (:func:`torchrl_veronica.evaluation.build_report`) into ``RUN/seed<k>/``. This module
aggregates those reports so the top-level ``RUN/report.{md,json}`` shows whether the differences
between variants are beyond seed noise.

For every condition × variant and every per-seed statistic in :data:`SEED_STATS` (e.g.
``"task_error.mean"``: the mean task error over that seed's rollouts) the aggregate holds
``{"mean", "std" (sample std over seeds, ddof=1; 0 for one seed), "min", "max", "values"}``.

The ``"comparisons"`` section asks, per statistic of :data:`COMPARED_STATS` and condition, for
each pair (A, B) with A ∈ {adversarial, stackelberg} and B ∈ {none, gaussian}: is A's across-seed
mean below B's by more than ``std_A + std_B`` (``"beyond_spread"``)?
"""

from __future__ import annotations

import math
import os
import statistics
from collections.abc import Mapping
from pathlib import Path

from .report import format_number, variant_label, variant_table, write_report

__all__ = [
    "COMPARED_STATS",
    "SEED_STATS",
    "aggregate_seed_reports",
    "render_seed_markdown",
    "write_seed_report",
]

#: Statistics on which the robust variants (AR, SAR) are compared with the baselines (lower is
#: better for each).
COMPARED_STATS = (
    "task_error.mean",
    "unstable_percent",
    "cost.median",
    "total_variation.mean",
    "lipschitz.median",
)

#: Per-seed statistics aggregated across seeds, as ``"metric.stat"`` (``unstable_percent`` and
#: ``upright_percent`` are scalars of the per-seed report). Those no seed's report holds (e.g.
#: ``upright_percent`` but for the hopper) are skipped.
SEED_STATS = (
    "task_error.mean",
    "task_error.std",
    "task_error.median",
    "task_error.p95",
    "cost.mean",
    "cost.median",
    "cost.p95",
    "unstable_percent",
    "total_variation.mean",
    "lipschitz.median",
    "upright_percent",
    "reached_percent",
    "hopped_percent",
    "flight_phases.mean",
    "apex_height.median",
    "forward_distance.mean",
    "wrist_torque_std_free.median",
    "wrist_torque_std_free.max",
    "wrist_torque_std_loaded.median",
    "wrist_torque_std_loaded.max",
)
#: Baseline statistics aggregated across seeds (``upright_percent``, ``reached_percent``: tasks
#: with an upright / a reached test).
BASELINE_STATS = (
    "task_error.mean",
    "cost.median",
    "max_cost",
    "unconverged",
    "upright_percent",
    "reached_percent",
    "hopped_percent",
    "plan_hopped_percent",
)
#: Pairs (A, B) compared on task error: A's error should be below B's.
_ROBUST = ("adversarial", "stackelberg")
_REFERENCE = ("none", "gaussian")

_MISSING = object()


def _across(values: list[float]) -> dict:
    """Mean, sample std (ddof=1; 0 for one value), min, max and the values themselves."""
    vals = [float(v) for v in values]
    return {
        "mean": statistics.fmean(vals),
        "std": statistics.stdev(vals) if len(vals) > 1 else 0.0,
        "min": min(vals),
        "max": max(vals),
        "values": vals,
    }


def _get(entry: dict, stat: str):
    cur = entry
    for part in stat.split("."):
        if not isinstance(cur, Mapping) or part not in cur:
            return _MISSING
        cur = cur[part]
    return cur


def _check_shared(reports: dict, seeds: list) -> tuple[list, list, float]:
    for s in seeds:
        missing = [
            k
            for k in ("unstable_factor", "conditions", "variants", "results", "baseline")
            if k not in reports[s]
        ]
        if missing:
            raise ValueError(f"seed {s}: report lacks key(s) {missing}")
    first = seeds[0]
    factors = {s: float(reports[s]["unstable_factor"]) for s in seeds}
    if len(set(factors.values())) > 1:
        raise ValueError(f"unstable_factor mismatch across seeds: {factors}")
    for key in ("conditions", "variants"):
        union: list = []
        for s in seeds:
            union += [x for x in reports[s][key] if x not in union]
        for s in seeds:
            lacking = [x for x in union if x not in reports[s][key]]
            if lacking:
                holders = [t for t in seeds if set(lacking) & set(reports[t][key])]
                raise ValueError(
                    f"{key} mismatch: seed {s} lacks {lacking} (present in seed(s) {holders})"
                )
    return list(reports[first]["conditions"]), list(reports[first]["variants"]), factors[first]


def _stat_values(seeds: list, where: str, entries: dict, stat: str):
    """Per-seed values of ``stat`` in ``entries[seed]``; None if absent in every seed."""
    vals = {s: _get(entries[s], stat) for s in seeds}
    absent = [s for s in seeds if vals[s] is _MISSING]
    if len(absent) == len(seeds):
        return None
    if absent:
        raise ValueError(f"seed(s) {absent}: {where} lacks {stat!r} (present in other seeds)")
    return [vals[s] for s in seeds]


def aggregate_seed_reports(reports: Mapping[int, dict]) -> dict:
    """Aggregate per-seed reports (``seed → build_report(...) dict``) across seeds.

    Returns a JSON-able dict with ``seeds`` (sorted), ``unstable_factor``, ``conditions``,
    ``variants`` (first seed's order), ``baseline`` (``{stat: across-seed dict}`` for
    :data:`BASELINE_STATS`, and ``mode``: how it was replayed, ``"open_loop"`` or
    ``"tracking"``), ``results[cond][variant][stat]`` (across-seed dicts for
    :data:`SEED_STATS`; a cell absent in every seed is left out) and ``comparisons``.

    Raises:
        ValueError: no reports; reports differing in ``unstable_factor``, conditions or variants;
            a condition × variant cell or statistic present in some seeds but not in others;
            baselines replayed in different modes.
    """
    if not reports:
        raise ValueError("no per-seed reports to aggregate")
    reports = dict(reports)
    seeds = sorted(reports)
    conditions, variants, factor = _check_shared(reports, seeds)

    baseline = {}
    for stat in BASELINE_STATS:
        vals = _stat_values(seeds, "baseline", {s: reports[s]["baseline"] for s in seeds}, stat)
        if vals is not None:
            baseline[stat] = _across(vals)
    modes = {s: reports[s]["baseline"].get("mode", "tracking") for s in seeds}
    if len(set(modes.values())) > 1:
        raise ValueError(f"baseline mode mismatch across seeds: {modes}")
    baseline["mode"] = modes[seeds[0]]

    results: dict = {}
    for cond in conditions:
        results[cond] = {}
        for variant in variants:
            present = [s for s in seeds if variant in reports[s]["results"].get(cond, {})]
            if not present:
                continue
            if len(present) < len(seeds):
                absent = [s for s in seeds if s not in present]
                raise ValueError(
                    f"seed(s) {absent}: no results for condition {cond!r} × variant "
                    f"{variant!r} (present in seed(s) {present})"
                )
            entries = {s: reports[s]["results"][cond][variant] for s in seeds}
            cell = {}
            for stat in SEED_STATS:
                vals = _stat_values(seeds, f"{cond!r} × {variant!r}", entries, stat)
                if vals is not None:
                    cell[stat] = _across(vals)
            results[cond][variant] = cell

    comparisons = []
    for stat, cond in ((st, c) for st in COMPARED_STATS for c in conditions):
        row = results[cond]
        for a in (v for v in _ROBUST if v in variants):
            for b in (v for v in _REFERENCE if v in variants):
                if a not in row or b not in row or stat not in row[a] or stat not in row[b]:
                    continue
                ea, eb = row[a][stat], row[b][stat]
                diff = eb["mean"] - ea["mean"]
                spread = ea["std"] + eb["std"]
                if ea["mean"] != 0:
                    ratio = eb["mean"] / ea["mean"]
                else:
                    ratio = math.inf if eb["mean"] > 0 else math.nan
                comparisons.append(
                    {
                        "stat": stat,
                        "condition": cond,
                        "a": a,
                        "b": b,
                        "a_mean": ea["mean"],
                        "a_std": ea["std"],
                        "b_mean": eb["mean"],
                        "b_std": eb["std"],
                        "difference": diff,
                        "spread": spread,
                        "ratio": ratio,
                        "beyond_spread": bool(diff > spread),
                    }
                )

    return {
        "seeds": seeds,
        "unstable_factor": factor,
        "conditions": conditions,
        "variants": variants,
        "baseline": baseline,
        "results": results,
        "comparisons": comparisons,
    }


def _pm(e: dict, fmt=format_number) -> str:
    return f"{fmt(e['mean'])} ± {fmt(e['std'])}"


def _pct(x: float) -> str:
    return f"{x:.1f}"


def _table(aggregate: dict, stat: str, fmt=format_number) -> list[str]:
    return variant_table(aggregate, lambda e: _pm(e[stat], fmt) if stat in e else "—")


def _has(aggregate: dict, stat: str) -> bool:
    return any(stat in e for row in aggregate["results"].values() for e in row.values())


def render_seed_markdown(aggregate: dict) -> str:
    """Markdown of :func:`aggregate_seed_reports`: per-metric tables and the comparisons."""
    seeds = aggregate["seeds"]
    n = len(seeds)
    noun = "seed" if n == 1 else "seeds"
    out = [
        "# VERONICA evaluation report across seeds",
        "",
        f"Seeds: {', '.join(str(s) for s in seeds)} (N = {n}). Every cell is "
        f'"mean ± sample std across {n} {noun}" of the per-seed statistic named in the '
        "table title (sample std with ddof=1; 0 for a single seed).",
    ]
    b = aggregate["baseline"]
    parts = []
    if "task_error.mean" in b:
        parts.append(f"task error (mean) {_pm(b['task_error.mean'])}")
    if "cost.median" in b:
        parts.append(f"cost (median) {_pm(b['cost.median'])}")
    if "max_cost" in b:
        parts.append(f"cost max {_pm(b['max_cost'])}")
    if "upright_percent" in b:
        parts.append(f"ending upright {_pm(b['upright_percent'], _pct)} %")
    if "reached_percent" in b:
        parts.append(f"standing at the target {_pm(b['reached_percent'], _pct)} %")
    if "hopped_percent" in b:
        parts.append(f"hopped (flight, then at the target) {_pm(b['hopped_percent'], _pct)} %")
    if "plan_hopped_percent" in b:
        parts.append(f"its plan in the torch model hopped {_pm(b['plan_hopped_percent'], _pct)} %")
    how = (
        "DDP controls replayed open loop"
        if b.get("mode") == "open_loop"
        else "DDP solution with its feedback gains"
    )
    out += [
        "",
        f"TO baseline ({how}, undisturbed): "
        + ", ".join(parts)
        + f". A rollout is unstable when its cost exceeds {aggregate['unstable_factor']:g} × "
        "its seed's baseline maximum.",
    ]
    if aggregate.get("settings"):
        out += ["", "## Settings", "", *(f"* {k}: {v}" for k, v in aggregate["settings"].items())]
    tables = [
        ("Task error (mean)", "task_error.mean", format_number),
        ("Task error (median)", "task_error.median", format_number),
        ("Unstable rollouts (%)", "unstable_percent", _pct),
        ("Rollouts ending upright (%)", "upright_percent", _pct),
        ("Rollouts ending upright at the target (%)", "reached_percent", _pct),
        ("Hopped: a flight phase, then upright at the target (%)", "hopped_percent", _pct),
        ("Gait: flight phases per rollout (mean)", "flight_phases.mean", format_number),
        ("Gait: flight apex height (median, m)", "apex_height.median", format_number),
        ("Gait: forward distance (mean, m)", "forward_distance.mean", format_number),
        ("Cumulative cost (median)", "cost.median", format_number),
        ("Cumulative cost (mean)", "cost.mean", format_number),
        ("Smoothness: control total variation (mean)", "total_variation.mean", format_number),
        (
            "Smoothness: local Lipschitz constant along the rollout (median)",
            "lipschitz.median",
            format_number,
        ),
    ]
    for title, stat, fmt in tables:
        if _has(aggregate, stat):
            out += ["", f"## {title}", "", *_table(aggregate, stat, fmt)]
    out += _verdicts(aggregate)
    out += [
        "",
        "## Task error: robust variant A vs reference B",
        "",
        "A's and B's task error (mean) across seeds; ratio = B / A. *Beyond spread*: A's mean is "
        "below B's by more than std_A + std_B.",
        "",
    ]
    task_error = [c for c in aggregate["comparisons"] if c.get("stat", _TE) == _TE]
    if task_error:
        out += [
            "| Condition | Pair | A | B | Ratio B/A | Beyond spread |",
            "|---|---|---|---|---|---|",
        ]
        for c in task_error:
            a = f"{format_number(c['a_mean'])} ± {format_number(c['a_std'])}"
            bb = f"{format_number(c['b_mean'])} ± {format_number(c['b_std'])}"
            ratio = "nan" if math.isnan(c["ratio"]) else f"{c['ratio']:.2f}"
            pair = f"{variant_label(c['a'])} vs {variant_label(c['b'])}"
            out.append(
                f"| {c['condition']} | {pair} | {a} | {bb} | "
                f"{ratio} | {'yes' if c['beyond_spread'] else 'no'} |"
            )
    else:
        out.append("No comparable pair of variants in these reports.")
    return "\n".join(out) + "\n"


_TE = "task_error.mean"


def _verdicts(aggregate: dict) -> list[str]:
    """One table: rows condition × metric, columns the pairs, cells "ratio B/A (yes|no)"."""
    comps = aggregate["comparisons"]
    pairs = list(dict.fromkeys((c["a"], c["b"]) for c in comps))
    if not pairs:
        return []
    cell = {(c.get("stat", _TE), c["condition"], c["a"], c["b"]): c for c in comps}
    out = [
        "",
        "## Robust variants against the baselines, every metric",
        "",
        "Lower is better for every metric; each cell is B / A of the across-seed means and whether "
        "A is below B by more than std_A + std_B (**yes**) or not (no).",
        "",
        "| Metric | Condition | "
        + " | ".join(f"{variant_label(a)} vs {variant_label(b)}" for a, b in pairs)
        + " |",
        "|---|---|" + "---|" * len(pairs),
    ]
    for stat in COMPARED_STATS:
        for cond in aggregate["conditions"]:
            row = [cell.get((stat, cond, a, b)) for a, b in pairs]
            if all(c is None for c in row):
                continue
            cells = [
                "—"
                if c is None
                else (
                    ("nan" if math.isnan(c["ratio"]) else f"{c['ratio']:.2f}")
                    + (" **yes**" if c["beyond_spread"] else " no")
                )
                for c in row
            ]
            out.append(f"| {stat} | {cond} | " + " | ".join(cells) + " |")
    return out


def write_seed_report(aggregate: dict, run_dir: str | os.PathLike) -> tuple[Path, Path]:
    """Write the seed aggregate's ``report.json`` and ``report.md`` into ``run_dir`` atomically."""
    return write_report(aggregate, run_dir, render=render_seed_markdown)
