"""``report.json`` and ``report.md`` from evaluation results (paper Table 1 layout).

Evaluation results (what :func:`torchrl_veronica.collectors.evaluate_policies` returns) are a dict::

    {"baseline": {"cost": [B], "task_error": [B], ...},
     "rollouts": {condition: {variant: {"cost": [B], "task_error": [B],
                                        "total_variation": [B], "lipschitz": [B]}}}}

The report holds, per condition × variant, aggregates of every metric plus the unstable
percentage (cost above ``unstable_factor`` × the TO baseline's maximum cost).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import torch

from .._utils import atomic_write
from .metrics import summarize, unstable_mask

__all__ = ["build_report", "format_number", "render_markdown", "write_report"]

_METRICS = ("task_error", "cost", "total_variation", "lipschitz")
#: Gait metrics of tasks that measure them (the hopper's ``gait_metrics``): summarized per cell.
_GAIT = ("flight_phases", "apex_height", "forward_distance")
#: Per-rollout 0/1 outcomes of tasks that test them (the hopper): reported as shares (%).
_FLAGS = ("upright", "reached", "hopped")


def format_number(x: float) -> str:
    """Scientific notation with 3 significant digits, as in Table 1 (``6.39e-02``)."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "nan"
    return f"{x:.2e}"


#: Column names used in reports (the paper's naming), by method (``config.VARIANT_LABELS``).
VARIANT_LABELS = {
    "none": "No perturbation",
    "gaussian": "Gaussian",
    "adversarial": "VERONICA-AR",
    "stackelberg": "VERONICA-SAR",
    "jacobian": "Jacobian",
    "ppo": "PPO",
}


def variant_label(variant: str) -> str:
    """A method's column name in the reports (:data:`VARIANT_LABELS`, else the name)."""
    return VARIANT_LABELS.get(variant, variant)


def build_report(
    results: dict,
    *,
    unstable_factor: float = 2.0,
    admm_history: dict | None = None,
    settings: dict | None = None,
    training: dict | None = None,
) -> dict:
    """Aggregate evaluation results into the JSON-able report dict.

    Args:
        results: evaluation results (see module docstring).
        unstable_factor: threshold factor on the baseline's maximum cost.
        admm_history: optional ``{variant: [{"iteration": p, "q_bc": ...}, ...]}``.
        settings: optional ``{name: value}`` of what the numbers depend on (ζ, mass offset,
            the evaluation starts' seed and count, ε, σ and their units, the Gaussian
            baseline's definition); copied to the report and listed first in ``report.md``.
        training: optional ``{method: {"wall_time_s", "model_steps", "env_steps"}}`` (and
            ``"teacher"``: the shared first TO solve), what each method's training took
            (``pipeline.training_cost``); a table of ``report.md``.
    """
    if "baseline" not in results or "rollouts" not in results:
        raise KeyError("results must hold 'baseline' and 'rollouts'")
    base = results["baseline"]
    baseline_max, unconverged = baseline_threshold_cost(base)
    report: dict = {
        "unstable_factor": float(unstable_factor),
        "baseline": {
            "max_cost": baseline_max,
            "unconverged": unconverged,
            "cost": summarize(torch.as_tensor(base["cost"])),
            "task_error": summarize(torch.as_tensor(base["task_error"])),
            "mode": results.get("baseline_mode", "tracking"),
        },
        "conditions": list(results["rollouts"]),
        "variants": [],
        "results": {},
    }
    for flag in _FLAGS:
        if flag in base:
            report["baseline"][f"{flag}_percent"] = _percent(base[flag])
    for prefix in ("", "plan_"):  # the baseline in the simulator; its plan in the torch model
        for k in _GAIT:
            if prefix + k in base:
                report["baseline"][prefix + k] = summarize(torch.as_tensor(base[prefix + k]))
        if prefix + "hopped" in base:
            report["baseline"][f"{prefix}hopped_percent"] = _percent(base[prefix + "hopped"])
    under = results.get("baseline_rollouts") or {}  # absent in evaluations before session 14
    if under:
        report["baseline"]["conditions"] = {}
    for cond, m in under.items():
        report["baseline"]["conditions"][cond] = _rollout_entry(m, baseline_max, unstable_factor)
    for cond, per_variant in results["rollouts"].items():
        report["results"][cond] = {}
        for variant, m in per_variant.items():
            if variant not in report["variants"]:
                report["variants"].append(variant)
            entry = _rollout_entry(m, baseline_max, unstable_factor)
            if "wrist_torque_std" in m and "grasp" in m:  # pick-and-place: free and loaded
                std = torch.as_tensor(m["wrist_torque_std"]).double()
                held = torch.as_tensor(m["grasp"]) >= 0.5
                for name, rows in (("free", ~held), ("loaded", held)):
                    if bool(rows.any()):
                        entry[f"wrist_torque_std_{name}"] = summarize(std[rows])
            report["results"][cond][variant] = entry
    if admm_history:
        report["admm"] = admm_history
    if settings:
        report["settings"] = dict(settings)
    if training:
        report["training"] = {k: dict(v) for k, v in training.items()}
    return report


def _rollout_entry(m: dict, baseline_max: float, unstable_factor: float) -> dict:
    """One report cell from per-rollout metrics ``m``: every metric summarized, the unstable
    percentage against ``unstable_factor × baseline_max``, the rollout count, flag percentages."""
    entry = {k: summarize(torch.as_tensor(m[k])) for k in _METRICS + _GAIT if k in m}
    unstable = unstable_mask(torch.as_tensor(m["cost"]), baseline_max, unstable_factor)
    entry["unstable_percent"] = 100.0 * unstable.double().mean().item()
    entry["num_rollouts"] = int(unstable.numel())
    for flag in _FLAGS:
        if flag in m:
            entry[f"{flag}_percent"] = _percent(m[flag])
    return entry


def baseline_threshold_cost(base: dict) -> tuple[float, int]:
    """The baseline cost that sets the instability threshold, and how many baseline solves
    did not converge: the maximum cost over the converged DDP solves only (a solve stopped at
    the iteration cap can cost anything and would loosen the threshold for every variant);
    all of them when the results carry no ``converged`` flags, or none converged."""
    cost = torch.as_tensor(base["cost"]).double()
    flags = base.get("converged")
    if flags is None:
        return float(cost.max()), 0
    ok = torch.as_tensor(flags).bool().reshape(-1)
    kept = cost[ok] if bool(ok.any()) else cost
    return float(kept.max()), int((~ok).sum())


def _wrist_cell(entry: dict) -> str:
    parts = []
    for name in ("free", "loaded"):
        s = entry.get(f"wrist_torque_std_{name}")
        parts.append(
            "—" if s is None else f"{format_number(s['median'])} / {format_number(s['max'])}"
        )
    return " \\| ".join(parts)


def _percent(flags) -> float:
    return 100.0 * torch.as_tensor(flags).double().mean().item()


def _training_table(training: dict) -> list[str]:
    """Wall time, torch-model steps and env steps per method (``—``: not recorded)."""

    def cell(entry: dict, key: str, fmt) -> str:
        value = entry.get(key)
        return "—" if value is None else fmt(value)

    walls = any("wall_time_s" in e for e in training.values())
    lines = [
        "| |" + (" wall time (s) |" if walls else "") + " torch-model steps | env steps |",
        "|---|" + ("---|" if walls else "") + "---|---|",
    ]
    for name, entry in training.items():
        label = (
            "Teacher: first box-DDP solve (shared)" if name == "teacher" else variant_label(name)
        )
        wall = f" {cell(entry, 'wall_time_s', lambda v: f'{v:.1f}')} |" if walls else ""
        lines.append(
            f"| {label} |{wall} "
            f"{cell(entry, 'model_steps', lambda v: f'{int(v):,}')} | "
            f"{cell(entry, 'env_steps', lambda v: f'{int(v):,}')} |"
        )
    return lines


def render_training_cost(training: dict) -> str:
    """``training_cost.md``: wall time, torch-model steps and env steps per method."""
    return "\n".join(["# Training cost", "", *_training_table(training)]) + "\n"


def variant_table(report: dict, cell) -> list[str]:
    """A Markdown table of ``cell(entry)`` by condition (rows) and variant (columns)."""
    variants = report["variants"]
    lines = [
        "| | " + " | ".join(variant_label(v) for v in variants) + " |",
        "|---|" + "---|" * len(variants),
    ]
    for cond in report["conditions"]:
        row = report["results"][cond]
        cells = [cell(row[v]) if v in row else "—" for v in variants]
        lines.append(f"| {cond} | " + " | ".join(cells) + " |")
    return lines


def _baseline_conditions(b: dict) -> list[str]:
    """The TO baseline's own rollouts under each condition: a reference for the variants'."""
    per = b.get("conditions")
    if not per:
        return []
    return [
        "## The TO baseline under each condition (for reference)",
        "",
        "The policy of the first line, rolled out as the variants are; unstable: the same "
        "threshold. Not under sensor noise: its feedback reads the simulator's true state.",
        "",
        "| | unstable % | task error (median) |",
        "|---|---|---|",
        *(
            f"| {cond} | {e['unstable_percent']:.1f} | {format_number(e['task_error']['median'])} |"
            for cond, e in per.items()
        ),
        "",
    ]


def _gait_cell(e: dict) -> str:
    """``hopped % · flights · apex cm · forward m`` of one report cell (or of the baseline)."""
    if "hopped_percent" not in e:
        return "—"
    return (
        f"{e['hopped_percent']:.0f} % · {e['flight_phases']['mean']:.2f} · "
        f"{100 * e['apex_height']['median']:.1f} cm · {e['forward_distance']['mean']:.3f} m"
    )


def _gait_line(b: dict) -> str:
    """The TO baseline's gait: in the simulator, and as planned in the torch model."""
    plan = {k.removeprefix("plan_"): v for k, v in b.items() if k.startswith("plan_")}
    line = f"TO baseline in the simulator: {_gait_cell(b)}"
    if plan:
        line += f"; the TO plan in the torch model: {_gait_cell(plan)}"
    return line + "."


def render_markdown(report: dict) -> str:
    """Markdown: Table 1 (task error mean ± std), unstable %, cost and smoothness tables."""
    b = report["baseline"]
    how = (
        "DDP controls replayed open loop"
        if b.get("mode") == "open_loop"
        else "DDP solution with its feedback gains"
    )
    upright = f", ending upright {b['upright_percent']:.0f} %" if "upright_percent" in b else ""
    if "reached_percent" in b:
        upright += f", standing at the target {b['reached_percent']:.0f} %"
    out = [
        "# VERONICA evaluation report",
        "",
        f"TO baseline ({how}, undisturbed){upright}: task error "
        f"{format_number(b['task_error']['mean'])} ± {format_number(b['task_error']['std'])}, "
        f"cost max {format_number(b['max_cost'])}"
        + (
            f" over its converged solves ({b['unconverged']} DDP solves did not converge and "
            "are left out of the maximum)"
            if b.get("unconverged")
            else ""
        )
        + ". A rollout is unstable when its cost exceeds "
        f"{report['unstable_factor']:g} × the baseline maximum.",
        "",
        *(
            ["## Settings", "", *(f"* {k}: {v}" for k, v in report["settings"].items()), ""]
            if report.get("settings")
            else []
        ),
        "## Task error (mean ± std)",
        "",
        *variant_table(
            report,
            lambda e: (
                f"{format_number(e['task_error']['mean'])} ± "
                f"{format_number(e['task_error']['std'])}"
            ),
        ),
        "",
        "## Unstable rollouts (%)",
        "",
        *variant_table(report, lambda e: f"{e['unstable_percent']:.1f}"),
        "",
        *_baseline_conditions(b),
        *(
            [
                "## Rollouts ending upright (%)",
                "",
                *variant_table(report, lambda e: f"{e.get('upright_percent', float('nan')):.1f}"),
                "",
            ]
            if "upright_percent" in b
            else []
        ),
        *(
            [
                "## Rollouts ending upright at the target (%)",
                "",
                *variant_table(report, lambda e: f"{e.get('reached_percent', float('nan')):.1f}"),
                "",
            ]
            if "reached_percent" in b
            else []
        ),
        *(
            [
                "## Gait: hopped (a flight phase, then upright within the target tolerance) %; "
                "flight phases (mean); apex (median, cm); forward distance (mean, m)",
                "",
                _gait_line(b),
                "",
                *variant_table(report, _gait_cell),
                "",
                *(
                    [
                        "Under transition_noise the state noise moves the base height too (up to "
                        "ζ per step), which lifts heel and toe past the flight clearance: flight "
                        "phases and apex there are inflated (biased upward), not comparable "
                        "with the other conditions'.",
                        "",
                    ]
                    if "transition_noise" in report.get("conditions", ())
                    else []
                ),
            ]
            if "hopped_percent" in b
            else []
        ),
        *(
            [
                "## Wrist torque std over the last 100 steps (N m): median / max, free | loaded",
                "",
                *variant_table(report, _wrist_cell),
                "",
            ]
            if any(
                "wrist_torque_std_free" in e or "wrist_torque_std_loaded" in e
                for row in report["results"].values()
                for e in row.values()
            )
            else []
        ),
        "## Cumulative cost (median)",
        "",
        *variant_table(report, lambda e: format_number(e["cost"]["median"])),
    ]
    first = report["results"][report["conditions"][0]] if report["conditions"] else {}
    if any("total_variation" in e for e in first.values()):
        out += [
            "",
            "## Smoothness: control total variation (mean)",
            "",
            *variant_table(report, lambda e: format_number(e["total_variation"]["mean"])),
            "",
            "## Smoothness: local Lipschitz constant along the rollout (median)",
            "",
            *variant_table(report, lambda e: format_number(e["lipschitz"]["median"])),
        ]
    if report.get("training"):
        out += [
            "",
            "## Training cost",
            "",
            "Wall times: `training_cost.md` (machine-dependent, kept out of this file so that "
            "a resumed run's report equals an uninterrupted one's). Torch-model steps: "
            "transitions of the task's torch model "
            "(DDP rollouts incl. line-search trials, DAgger rollouts; PPO: its env steps); env "
            "steps: interaction with a training environment (PPO only; the ADMM variants learn "
            "from the teacher's solutions). ADMM variants exclude the shared first solve.",
            "",
            *_training_table(report["training"]),
        ]
    if report.get("admm"):
        out += ["", "## ADMM: Q_BC per iteration", ""]
        for variant, hist in report["admm"].items():
            vals = ", ".join(format_number(h["q_bc"]) for h in hist)
            out.append(f"* {variant_label(variant)}: {vals}")
    return "\n".join(out) + "\n"


def write_report(report: dict, run_dir: str | os.PathLike, *, render=None) -> tuple[Path, Path]:
    """Write ``report.md`` (``render(report)``, default :func:`render_markdown`) and then
    ``report.json`` into ``run_dir`` (each atomically): ``report.json`` comes last, so its
    presence marks a complete report (a resumed multi-seed run skips such seeds)."""
    run_dir = Path(run_dir)
    text = json.dumps(report, indent=2)
    md_text = (render or render_markdown)(report)
    md = atomic_write(run_dir / "report.md", lambda p: p.write_text(md_text))
    js = atomic_write(run_dir / "report.json", lambda p: p.write_text(text))
    return md, js
