import copy
import json

import numpy as np
import pytest
import torch

from torchrl_veronica.config import VARIANT_LABELS
from torchrl_veronica.evaluation import (
    COMPARED_STATS,
    SEED_STATS,
    aggregate_seed_reports,
    build_report,
    format_number,
    render_seed_markdown,
    write_seed_report,
)

SEEDS = (0, 1, 2)
CONDITIONS = ("undisturbed", "sensor_noise")
VARIANTS = ("none", "gaussian", "adversarial", "stackelberg")
# per-seed mean task error, hand-picked: undisturbed SAR vs Gaussian is clearly beyond the seed
# spread; sensor_noise AR vs none overlaps.
TE_MEANS = {
    "undisturbed": {
        "none": [0.050, 0.045, 0.055],
        "gaussian": [0.030, 0.028, 0.033],
        "adversarial": [0.020, 0.026, 0.017],
        "stackelberg": [0.010, 0.012, 0.011],
    },
    "sensor_noise": {
        "none": [0.035, 0.025, 0.045],
        "gaussian": [0.060, 0.070, 0.050],
        "adversarial": [0.020, 0.040, 0.030],
        "stackelberg": [0.015, 0.016, 0.014],
    },
}
TE_SHAPE = torch.tensor([0.5, 1.0, 1.5, 0.8, 1.2], dtype=torch.float64)  # mean 1


def _raw(seed):
    g = torch.Generator().manual_seed(100 + seed)
    rollouts = {}
    for cond in CONDITIONS:
        rollouts[cond] = {}
        for variant in VARIANTS:
            rollouts[cond][variant] = {
                "cost": torch.rand(5, generator=g, dtype=torch.float64) * 3 + 0.5,
                "task_error": TE_MEANS[cond][variant][seed] * TE_SHAPE,
                "total_variation": torch.rand(5, generator=g, dtype=torch.float64),
                "lipschitz": torch.rand(5, generator=g, dtype=torch.float64) * 4,
            }
    baseline = {
        "cost": torch.rand(5, generator=g, dtype=torch.float64) + 0.5,  # max < 1.5
        "task_error": torch.rand(5, generator=g, dtype=torch.float64) * 0.01,
    }
    return {"baseline": baseline, "rollouts": rollouts}


@pytest.fixture(scope="module")
def raws():
    return {s: _raw(s) for s in SEEDS}


@pytest.fixture
def reports(raws):
    return {s: build_report(r, unstable_factor=1.5) for s, r in raws.items()}


def _hand_stat(m, stat, base_max):
    if stat == "unstable_percent":
        return 100.0 * np.mean(m["cost"].numpy() > 1.5 * base_max)
    metric, what = stat.split(".")
    v = m[metric].numpy()
    if what == "mean":
        return np.mean(v)
    if what == "std":
        return np.std(v, ddof=1)
    if what == "median":
        return np.median(v)
    return np.percentile(v, float(what[1:]))


def _check(entry, per_seed):
    per_seed = np.asarray(per_seed, dtype=float)
    np.testing.assert_allclose(entry["values"], per_seed, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(entry["mean"], np.mean(per_seed), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(entry["std"], np.std(per_seed, ddof=1), rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(entry["min"], per_seed.min(), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(entry["max"], per_seed.max(), rtol=1e-12, atol=1e-15)


def test_aggregate_matches_hand_computation(raws, reports, tmp_path):
    agg = aggregate_seed_reports({2: reports[2], 0: reports[0], 1: reports[1]})
    assert agg["seeds"] == [0, 1, 2]
    assert agg["unstable_factor"] == 1.5
    assert agg["conditions"] == list(CONDITIONS)
    assert agg["variants"] == list(VARIANTS)
    base_max = {s: raws[s]["baseline"]["cost"].max().item() for s in SEEDS}
    b = agg["baseline"]
    _check(b["max_cost"], [base_max[s] for s in SEEDS])
    _check(
        b["task_error.mean"], [np.mean(raws[s]["baseline"]["task_error"].numpy()) for s in SEEDS]
    )
    _check(b["cost.median"], [np.median(raws[s]["baseline"]["cost"].numpy()) for s in SEEDS])
    required = {
        "task_error.mean",
        "task_error.median",
        "cost.median",
        "cost.p95",
        "unstable_percent",
        "total_variation.mean",
        "lipschitz.median",
    }
    assert required <= set(SEED_STATS)
    some_unstable = False
    for cond in CONDITIONS:
        for variant in VARIANTS:
            cell = agg["results"][cond][variant]
            # no upright, reached or gait test and no grasp flag in these reports
            hopper = ("upright_percent", "reached_percent", "hopped_percent")
            gait = ("flight_phases", "apex_height", "forward_distance")
            stats = {
                s
                for s in SEED_STATS
                if s not in hopper and "wrist" not in s and not s.startswith(gait)
            }
            assert set(cell) == stats
            for stat in stats:
                per_seed = [
                    _hand_stat(raws[s]["rollouts"][cond][variant], stat, base_max[s]) for s in SEEDS
                ]
                _check(cell[stat], per_seed)
                some_unstable |= stat == "unstable_percent" and max(per_seed) > 0
            np.testing.assert_allclose(
                cell["task_error.mean"]["mean"], np.mean(TE_MEANS[cond][variant]), rtol=1e-12
            )
    assert some_unstable  # the unstable_percent check is not vacuous
    md_path, js_path = write_seed_report(agg, tmp_path)
    assert (md_path.name, js_path.name) == ("report.md", "report.json")
    assert json.loads(js_path.read_text()) == json.loads(json.dumps(agg))
    assert md_path.read_text() == render_seed_markdown(agg)
    assert not list(tmp_path.glob(".*.tmp"))


def test_comparisons_flag_beyond_spread(reports):
    agg = aggregate_seed_reports(reports)
    assert {c["stat"] for c in agg["comparisons"]} <= set(COMPARED_STATS)
    comps = {
        (c["condition"], c["a"], c["b"]): c
        for c in agg["comparisons"]
        if c["stat"] == "task_error.mean"
    }
    assert set(comps) == {
        (cond, a, b)
        for cond in CONDITIONS
        for a in ("adversarial", "stackelberg")
        for b in ("none", "gaussian")
    }
    for (cond, a, b), c in comps.items():
        ma, mb = np.mean(TE_MEANS[cond][a]), np.mean(TE_MEANS[cond][b])
        sa, sb = np.std(TE_MEANS[cond][a], ddof=1), np.std(TE_MEANS[cond][b], ddof=1)
        np.testing.assert_allclose([c["a_mean"], c["b_mean"]], [ma, mb], rtol=1e-12)
        np.testing.assert_allclose([c["a_std"], c["b_std"]], [sa, sb], rtol=1e-9)
        np.testing.assert_allclose(c["ratio"], mb / ma, rtol=1e-12)
        np.testing.assert_allclose(c["spread"], sa + sb, rtol=1e-9)
        assert c["beyond_spread"] == bool(mb - ma > sa + sb)
    assert comps[("undisturbed", "stackelberg", "gaussian")]["beyond_spread"] is True
    assert comps[("sensor_noise", "adversarial", "none")]["beyond_spread"] is False
    assert comps[("sensor_noise", "stackelberg", "gaussian")]["beyond_spread"] is True


def test_comparisons_only_for_present_variants(raws):
    reports = {}
    for s in SEEDS:
        r = copy.deepcopy(raws[s])
        for per in r["rollouts"].values():
            del per["none"], per["adversarial"]
        reports[s] = build_report(r, unstable_factor=1.5)
    agg = aggregate_seed_reports(reports)
    assert [
        (c["condition"], c["a"], c["b"])
        for c in agg["comparisons"]
        if c["stat"] == "task_error.mean"
    ] == [(cond, "stackelberg", "gaussian") for cond in CONDITIONS]


def test_every_compared_metric_against_a_hand_computation(reports):
    agg = aggregate_seed_reports(reports)
    md = render_seed_markdown(agg)
    for c in agg["comparisons"]:
        va = np.array(agg["results"][c["condition"]][c["a"]][c["stat"]]["values"])
        vb = np.array(agg["results"][c["condition"]][c["b"]][c["stat"]]["values"])
        spread = va.std(ddof=1) + vb.std(ddof=1)
        assert c["beyond_spread"] == bool(vb.mean() - va.mean() > spread)
        if va.mean() != 0:
            np.testing.assert_allclose(c["ratio"], vb.mean() / va.mean(), rtol=1e-12)
    section = md.split("## Robust variants against the baselines, every metric\n")[1]
    rows = [r for r in section.split("\n## ")[0].splitlines() if r.startswith("| unstable")]
    assert len(rows) == len(CONDITIONS)


def _row(md, title, cond):
    section = md.split(f"## {title}\n")[1].split("\n## ")[0]
    line = next(r for r in section.splitlines() if r.startswith(f"| {cond} |"))
    return [c.strip() for c in line.strip().strip("|").split("|")]


def test_markdown_cells(reports):
    agg = aggregate_seed_reports(reports)
    md = render_seed_markdown(agg)
    assert "Seeds: 0, 1, 2 (N = 3)" in md
    assert "mean ± sample std across 3 seeds" in md
    header = next(r for r in md.split("## Task error (mean)\n")[1].splitlines() if r.strip())
    assert [c.strip() for c in header.strip("|").split("|")][1:] == [
        VARIANT_LABELS[v] for v in VARIANTS
    ]
    tables = {
        "Task error (mean)": "task_error.mean",
        "Task error (median)": "task_error.median",
        "Cumulative cost (median)": "cost.median",
        "Smoothness: control total variation (mean)": "total_variation.mean",
        "Smoothness: local Lipschitz constant along the rollout (median)": "lipschitz.median",
    }
    for cond in CONDITIONS:
        for title, stat in tables.items():
            cells = _row(md, title, cond)
            for variant, cell in zip(VARIANTS, cells[1:], strict=True):
                e = agg["results"][cond][variant][stat]
                assert cell == f"{format_number(e['mean'])} ± {format_number(e['std'])}"
        cells = _row(md, "Unstable rollouts (%)", cond)
        for variant, cell in zip(VARIANTS, cells[1:], strict=True):
            e = agg["results"][cond][variant]["unstable_percent"]
            assert cell == f"{e['mean']:.1f} ± {e['std']:.1f}"
    comp = md.split("## Task error: robust variant A vs reference B\n")[1]
    c = next(
        c
        for c in agg["comparisons"]
        if (c["condition"], c["a"], c["b"]) == ("undisturbed", "stackelberg", "gaussian")
    )
    pair = f"{VARIANT_LABELS['stackelberg']} vs {VARIANT_LABELS['gaussian']}"
    line = next(r for r in comp.splitlines() if r.startswith(f"| undisturbed | {pair} |"))
    cells = [x.strip() for x in line.strip("|").split("|")]
    assert cells[2] == f"{format_number(c['a_mean'])} ± {format_number(c['a_std'])}"
    assert cells[3] == f"{format_number(c['b_mean'])} ± {format_number(c['b_std'])}"
    assert cells[4] == f"{c['ratio']:.2f}"
    assert cells[5] == "yes"
    pair = f"{VARIANT_LABELS['adversarial']} vs {VARIANT_LABELS['none']}"
    line = next(r for r in comp.splitlines() if r.startswith(f"| sensor_noise | {pair} |"))
    assert line.rstrip().endswith("| no |")


def test_single_seed_has_zero_std(reports):
    agg = aggregate_seed_reports({7: reports[1]})
    e = agg["results"]["undisturbed"]["gaussian"]["task_error.mean"]
    assert e["std"] == 0.0 and e["values"] == [e["mean"]]
    assert "across 1 seed" in render_seed_markdown(agg)


def test_missing_variant_names_the_seed(reports):
    r2 = reports[2]
    for per in r2["results"].values():
        del per["adversarial"]
    r2["variants"].remove("adversarial")
    with pytest.raises(ValueError, match=r"seed 2 lacks \['adversarial'\]"):
        aggregate_seed_reports(reports)


def test_missing_condition_names_the_seed(reports):
    del reports[1]["results"]["sensor_noise"]
    reports[1]["conditions"].remove("sensor_noise")
    with pytest.raises(ValueError, match=r"conditions mismatch: seed 1 lacks \['sensor_noise'\]"):
        aggregate_seed_reports(reports)


def test_missing_cell_names_the_seed(reports):
    del reports[0]["results"]["sensor_noise"]["gaussian"]
    with pytest.raises(ValueError, match=r"seed\(s\) \[0\].*'sensor_noise'.*'gaussian'"):
        aggregate_seed_reports(reports)


def test_missing_metric_names_the_seed(reports):
    del reports[2]["results"]["undisturbed"]["none"]["lipschitz"]
    with pytest.raises(ValueError, match=r"seed\(s\) \[2\].*'lipschitz.median'"):
        aggregate_seed_reports(reports)


def test_unstable_factor_mismatch(reports):
    reports[1]["unstable_factor"] = 2.0
    with pytest.raises(ValueError, match="unstable_factor mismatch"):
        aggregate_seed_reports(reports)


def test_no_reports():
    with pytest.raises(ValueError, match="no per-seed reports"):
        aggregate_seed_reports({})


def test_upright_share_and_open_loop_baseline_across_seeds(raws):
    """A hopper-like run (``upright`` and ``reached`` flags per rollout, the baseline replayed
    open loop): the shares ending upright and at the target are aggregated per cell and for the
    baseline, by hand; the header names the open-loop replay; seeds replayed in different modes
    are refused."""
    reports, up, at = {}, {}, {}
    for s in SEEDS:
        r = copy.deepcopy(raws[s])
        r["baseline_mode"] = "open_loop"
        r["baseline"]["upright"] = torch.tensor([1.0, 0, 0, 0, 0], dtype=torch.float64)
        r["baseline"]["reached"] = torch.zeros(5, dtype=torch.float64)
        for cond, per in r["rollouts"].items():
            for k, (variant, m) in enumerate(per.items()):
                m["upright"] = (torch.arange(5) < (s + k) % 6).double()  # 0..5 of 5 upright
                m["reached"] = (torch.arange(5) < ((s + k) % 6) // 2).double()  # half of those
                up[s, cond, variant] = 100.0 * ((s + k) % 6) / 5
                at[s, cond, variant] = 100.0 * (((s + k) % 6) // 2) / 5
        reports[s] = build_report(r, unstable_factor=1.5)
    agg = aggregate_seed_reports(reports)
    assert agg["baseline"]["mode"] == "open_loop"
    _check(agg["baseline"]["upright_percent"], [20.0] * len(SEEDS))
    _check(agg["baseline"]["reached_percent"], [0.0] * len(SEEDS))
    for cond in CONDITIONS:
        for variant in VARIANTS:
            _check(
                agg["results"][cond][variant]["upright_percent"],
                [up[s, cond, variant] for s in SEEDS],
            )
            _check(
                agg["results"][cond][variant]["reached_percent"],
                [at[s, cond, variant] for s in SEEDS],
            )
    md = render_seed_markdown(agg)
    assert "TO baseline (DDP controls replayed open loop, undisturbed)" in md
    assert "ending upright 20.0 ± 0.0 %" in md
    row = _row(md, "Rollouts ending upright (%)", "undisturbed")
    cells = [f"{np.mean([up[s, 'undisturbed', v] for s in SEEDS]):.1f}" for v in VARIANTS]
    assert [c.split(" ± ")[0] for c in row[1:]] == cells
    assert "standing at the target 0.0 ± 0.0 %" in md
    row = _row(md, "Rollouts ending upright at the target (%)", "sensor_noise")
    cells = [f"{np.mean([at[s, 'sensor_noise', v] for s in SEEDS]):.1f}" for v in VARIANTS]
    assert [c.split(" ± ")[0] for c in row[1:]] == cells
    other = copy.deepcopy(reports[1])
    other["baseline"]["mode"] = "tracking"
    with pytest.raises(ValueError, match="baseline mode mismatch across seeds"):
        aggregate_seed_reports({0: reports[0], 1: other})
