"""Evaluation: per-rollout metrics, aggregates, reports and plots (paper Section 4)."""

from .metrics import (
    DEFAULT_PERCENTILES,
    cumulative_cost,
    local_lipschitz,
    percentile_curve,
    summarize,
    total_variation,
    unstable_mask,
)
from .plots import (
    make_plots,
    plot_controls,
    plot_cost_percentiles,
    plot_grasp_torques,
    plot_qbc,
)
from .report import build_report, format_number, render_markdown, write_report
from .seed_aggregate import (
    COMPARED_STATS,
    SEED_STATS,
    aggregate_seed_reports,
    render_seed_markdown,
    write_seed_report,
)

__all__ = [
    "COMPARED_STATS",
    "DEFAULT_PERCENTILES",
    "SEED_STATS",
    "aggregate_seed_reports",
    "build_report",
    "cumulative_cost",
    "format_number",
    "local_lipschitz",
    "make_plots",
    "percentile_curve",
    "plot_controls",
    "plot_cost_percentiles",
    "plot_grasp_torques",
    "plot_qbc",
    "render_markdown",
    "render_seed_markdown",
    "summarize",
    "total_variation",
    "unstable_mask",
    "write_report",
    "write_seed_report",
]
