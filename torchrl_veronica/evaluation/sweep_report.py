"""The table and cost-percentile plot of a sweep (``veronica sweep``; paper Fig.
cum_cost_percentile_eps: the ε sweep of VERONICA-SAR).

Every point of a sweep is a finished run (single- or multi-seed). For every condition × variant
× swept value the sweep report holds the median task error, the median cumulative cost and the
unstable percentage (cost above ``unstable_factor`` × that run's TO baseline maximum) from the
point's ``report.json``: the value itself for a single-seed run, mean ± sample std across seeds
of the per-seed statistic for a multi-seed one. The plot shows, per variant (rows) and condition
(columns), one cost-percentile curve per value (a multi-seed point pools the rollouts of all its
seeds) against the TO baseline, capped at ``unstable_factor`` × the baseline maximum.

``sweep.json``::

    {"key": "loss.epsilon", "values": ["0", "0.005"], "conditions": [...], "variants": [...],
     "points": [{"value", "run_dir", "aliases": {variant: variant trained}, "shared":
                 {stage: value of the point that computed it}, "seeds"}],
     "results": {condition: {variant: {value: {stat: {"mean", "std", "values"},
                                               "trained_as": variant}}}}}
"""

from __future__ import annotations

import json
import os
import statistics
from pathlib import Path

import torch

from .._utils import atomic_write, load_checkpoint
from .report import format_number, variant_label

__all__ = ["STATS", "build_sweep_report", "plot_sweep_percentiles", "write_sweep_report"]

#: Per-run statistics compared across the swept values, with their table titles.
STATS = {
    "task_error.median": "Task error (median)",
    "cost.median": "Cumulative cost (median)",
    "unstable_percent": "Unstable rollouts (%)",
}


def _cell(values) -> dict:
    vals = [float(v) for v in values]
    return {
        "mean": statistics.fmean(vals),
        "std": statistics.stdev(vals) if len(vals) > 1 else 0.0,
        "values": vals,
    }


def _stat(entry: dict, stat: str, multi_seed: bool) -> dict:
    if multi_seed:
        return _cell(entry[stat]["values"])
    node = entry
    for part in stat.split("."):
        node = node[part]
    return _cell([node])


def _point_report(run_dir: Path) -> dict:
    path = run_dir / "report.json"
    if not path.is_file():
        raise FileNotFoundError(f"{str(path)!r} is missing: sweep point not finished")
    return json.loads(path.read_text())


def build_sweep_report(key: str, points: list[dict]) -> dict:
    """The sweep report from its points (``{"value", "run_dir", "aliases", "shared"}``, in the
    order of the swept values), read from each point's ``report.json``."""
    conditions: list = []
    variants: list = []
    results: dict = {}
    out_points = []
    for pt in points:
        report = _point_report(Path(pt["run_dir"]))
        multi = "seeds" in report
        out_points.append({**pt, "seeds": report.get("seeds")})
        for cond in report["conditions"]:
            conditions += [cond] if cond not in conditions else []
            row = report["results"][cond]
            for variant, trained in pt["aliases"].items():
                variants += [variant] if variant not in variants else []
                if trained not in row:
                    continue
                cell = {s: _stat(row[trained], s, multi) for s in STATS}
                cell["trained_as"] = trained
                results.setdefault(cond, {}).setdefault(variant, {})[pt["value"]] = cell
    return {
        "key": key,
        "values": [pt["value"] for pt in points],
        "conditions": conditions,
        "variants": variants,
        "points": out_points,
        "results": results,
    }


def _fmt(cell: dict | None, stat: str, variant: str) -> str:
    """``mean`` (one seed) or ``mean ± std``; ``*`` marks a cell trained as another variant."""
    if cell is None:
        return "—"
    c = cell[stat]
    num = (lambda x: f"{x:.1f}") if stat == "unstable_percent" else format_number
    text = num(c["mean"]) if len(c["values"]) == 1 else f"{num(c['mean'])} ± {num(c['std'])}"
    return text + ("*" if cell["trained_as"] != variant else "")


def render_sweep_markdown(report: dict) -> str:
    """Markdown: one table per statistic, rows condition × variant, columns the values."""
    key, values = report["key"], report["values"]
    aliased = [
        (pt["value"], v, t) for pt in report["points"] for v, t in pt["aliases"].items() if v != t
    ]
    out = [
        f"# Sweep of `{key}`",
        "",
        f"Values: {', '.join(values)}; one run per value in `{key}=<value>/`. A multi-seed point "
        "gives mean ± sample std across its seeds of the per-seed statistic.",
        "",
    ]
    firsts = {}
    for pt in report["points"]:
        for stage, source in pt["shared"].items():
            if source != pt["value"]:
                firsts.setdefault((stage, source), []).append(pt["value"])
    if firsts:
        out += ["Computed once and reused (hard links) by the later points:", ""]
        for (stage, source), users in firsts.items():
            out.append(f"* {stage}: computed at {key}={source}, reused at {', '.join(users)}")
        out.append("")
    if aliased:
        out += [
            "\\* ε = 0 gives r(x, W, 0) = 0: the ε-regularized variants are the unregularized "
            "objective (paper Appendix), so these cells are the run of "
            + ", ".join(
                f"{variant_label(t)} in place of {variant_label(v)} at {key}={val}"
                for val, v, t in aliased
            )
            + ".",
            "",
        ]
    for stat, title in STATS.items():
        out += [
            f"## {title}",
            "",
            f"| condition | variant | {' | '.join(f'{key}={v}' for v in values)} |",
            "|---|---|" + "---|" * len(values),
        ]
        for cond in report["conditions"]:
            for variant in report["variants"]:
                row = report["results"].get(cond, {}).get(variant, {})
                cells = [_fmt(row.get(v), stat, variant) for v in values]
                out.append(f"| {cond} | {variant_label(variant)} | " + " | ".join(cells) + " |")
        out.append("")
    out += ["## Cost percentiles", "", "![cost percentiles](plots/cost_percentiles.png)"]
    return "\n".join(out) + "\n"


def _pooled(run_dir: Path, seeds) -> tuple[dict, torch.Tensor, float]:
    """Per condition × variant costs pooled over seeds, baseline costs, max baseline cost."""
    dirs = [run_dir] if seeds is None else [run_dir / f"seed{s}" for s in seeds]
    evs = []
    for d in dirs:
        path = d / "evaluation.pt"
        if not path.is_file():
            raise FileNotFoundError(f"{str(path)!r} is missing: sweep point not evaluated")
        evs.append(load_checkpoint(path))
    costs: dict = {}
    for ev in evs:
        for cond, per in ev["rollouts"].items():
            for variant, m in per.items():
                costs.setdefault(cond, {}).setdefault(variant, []).append(
                    torch.as_tensor(m["cost"]).double()
                )
    costs = {c: {v: torch.cat(x) for v, x in per.items()} for c, per in costs.items()}
    base = [torch.as_tensor(ev["baseline"]["cost"]).double() for ev in evs]
    return costs, torch.cat(base), max(float(b.max()) for b in base)


def plot_sweep_percentiles(
    report: dict, path: str | os.PathLike, *, unstable_factor: float = 2.0
) -> Path:
    """Rows: variants; columns: conditions; one cost-percentile curve per swept value."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .metrics import percentile_curve
    from .plots import save_figure

    pooled = [_pooled(Path(pt["run_dir"]), pt["seeds"]) for pt in report["points"]]
    cap = unstable_factor * max(p[2] for p in pooled)
    conds, variants, key = report["conditions"], report["variants"], report["key"]
    same_base = all(torch.equal(p[1], pooled[0][1]) for p in pooled)
    colors = plt.get_cmap("viridis")(torch.linspace(0, 0.9, len(pooled)).tolist())
    fig, axes = plt.subplots(
        len(variants), len(conds), figsize=(4 * len(conds), 3.2 * len(variants)), squeeze=False
    )
    for i, variant in enumerate(variants):
        for j, cond in enumerate(conds):
            ax = axes[i][j]
            for k, (pt, (costs, base, _)) in enumerate(zip(report["points"], pooled, strict=True)):
                if k == 0 or not same_base:
                    pct, val = percentile_curve(base)
                    tag = "TO baseline" + ("" if same_base else f" ({key}={pt['value']})")
                    ax.plot(pct, val.clamp(max=cap), "k--", lw=1, label=tag)
                trained = pt["aliases"].get(variant)
                if trained is None or trained not in costs.get(cond, {}):
                    continue
                c = costs[cond][trained].nan_to_num(nan=cap, posinf=cap)
                pct, val = percentile_curve(c)
                label = f"{key}={pt['value']}" + (
                    f" (= {variant_label(trained)})" if trained != variant else ""
                )
                ax.plot(pct, val.clamp(max=cap), color=colors[k], label=label)
            ax.set_ylim(0, cap * 1.05)
            ax.set_title(f"{variant_label(variant)}: {cond}", fontsize=9)
            ax.set_xlabel("percentile (%)")
            ax.set_ylabel("cumulative cost")
            ax.legend(fontsize=6)
    fig.tight_layout()
    return save_figure(fig, path)


def write_sweep_report(report: dict, run_dir: str | os.PathLike) -> tuple[Path, Path, Path]:
    """Write ``sweep.json``, ``sweep.md`` and ``plots/cost_percentiles.png`` into ``run_dir``."""
    run_dir = Path(run_dir)
    factors = {_point_report(Path(pt["run_dir"])).get("unstable_factor") for pt in report["points"]}
    plot = plot_sweep_percentiles(
        report, run_dir / "plots" / "cost_percentiles.png", unstable_factor=max(factors)
    )
    text = json.dumps(report, indent=2)
    js = atomic_write(run_dir / "sweep.json", lambda p: p.write_text(text))
    md_text = render_sweep_markdown(report)
    md = atomic_write(run_dir / "sweep.md", lambda p: p.write_text(md_text))
    return md, js, plot
