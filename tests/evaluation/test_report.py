import json
import re

import numpy as np
import pytest
import torch

from torchrl_veronica.config import VARIANT_LABELS
from torchrl_veronica.evaluation import (
    build_report,
    format_number,
    make_plots,
    render_markdown,
    write_report,
)


def _fake_results():
    g = torch.Generator().manual_seed(0)
    b = 20
    base_cost = torch.rand(b, generator=g) + 1.0  # max < 2
    rollouts = {}
    for cond in ("undisturbed", "sensor_noise"):
        rollouts[cond] = {}
        for k, variant in enumerate(("gaussian", "stackelberg")):
            cost = torch.rand(b, generator=g) * 3 + 0.5 * k
            rollouts[cond][variant] = {
                "cost": cost,
                "task_error": torch.rand(b, generator=g) * 0.1,
                "total_variation": torch.rand(b, generator=g),
                "lipschitz": torch.rand(b, generator=g),
            }
    traces = {
        name: {"action": torch.randn(30, 1, generator=g), "state": torch.randn(31, 4, generator=g)}
        for name in ("baseline", "gaussian", "stackelberg")
    }
    return {
        "baseline": {"cost": base_cost, "task_error": torch.rand(b, generator=g)},
        "rollouts": rollouts,
        "traces": traces,
    }


def test_report_files_hold_the_json_numbers(tmp_path):
    results = _fake_results()
    hist = {"gaussian": [{"iteration": 1, "q_bc": 0.3}, {"iteration": 2, "q_bc": 0.2}]}
    report = build_report(results, unstable_factor=2.0, admm_history=hist)
    write_report(report, tmp_path)
    js = json.loads((tmp_path / "report.json").read_text())
    md = (tmp_path / "report.md").read_text()
    # unstable % recomputed independently
    base_max = results["baseline"]["cost"].max().item()
    for cond, per in results["rollouts"].items():
        for variant, m in per.items():
            expected = 100.0 * (m["cost"] > 2.0 * base_max).double().mean().item()
            assert js["results"][cond][variant]["unstable_percent"] == expected
            te = m["task_error"].double()
            assert (
                abs(js["results"][cond][variant]["task_error"]["mean"] - te.mean().item()) < 1e-12
            )
    # Table 1 rows in the markdown hold exactly the JSON numbers
    section = md.split("## Task error (mean ± std)")[1].split("##")[0]
    rows = [r for r in section.splitlines() if r.startswith("| ") and "---" not in r]
    header = [c.strip() for c in rows[0].strip("|").split("|")]
    assert header[1:] == [VARIANT_LABELS["gaussian"], VARIANT_LABELS["stackelberg"]]
    for row in rows[1:]:
        cells = [c.strip() for c in row.strip("|").split("|")]
        cond = cells[0]
        for variant, cell in zip(("gaussian", "stackelberg"), cells[1:], strict=True):
            e = js["results"][cond][variant]["task_error"]
            assert cell == f"{format_number(e['mean'])} ± {format_number(e['std'])}"
            mean_txt = re.match(r"(\S+) ±", cell).group(1)
            assert abs(float(mean_txt) - e["mean"]) <= 0.006 * abs(e["mean"])
    unstable = md.split("## Unstable rollouts (%)")[1].split("##")[0]
    for cond in results["rollouts"]:
        line = next(r for r in unstable.splitlines() if r.startswith(f"| {cond} |"))
        vals = [float(c) for c in line.strip("|").split("|")[1:]]
        want = [js["results"][cond][v]["unstable_percent"] for v in ("gaussian", "stackelberg")]
        assert vals == [round(w, 1) for w in want]


def test_plots_written(tmp_path):
    results = _fake_results()
    hist = {"gaussian": [{"iteration": 1, "q_bc": 0.3}, {"iteration": 2, "q_bc": 0.2}]}
    paths = make_plots(results, tmp_path / "plots", admm_history=hist, joint_index=1)
    names = sorted(p.name for p in paths)
    assert names == ["controls.png", "cost_percentiles.png", "q_bc.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_settings_are_listed_first_in_the_report():
    from torchrl_veronica.config import load_config
    from torchrl_veronica.pipeline import report_settings

    cfg = load_config(
        {"evaluation": {"sensor_noise_zeta": 0.05, "mass_offset": -0.25, "seed": 7}},
        overrides=["loss.init_std=0.002", "policy.normalize=false"],
    )
    settings = report_settings(cfg)
    assert "ζ = 0.05" in settings["disturbances"] and "-0.25 kg" in settings["disturbances"]
    assert "seed 7" in settings["evaluation starts"]
    assert (
        "σ = 0.002" in settings["regularizers"]
        and "raw observation units" in settings["regularizers"]
    )
    results = {
        "baseline": {"cost": torch.tensor([1.0, 2.0]), "task_error": torch.tensor([0.1, 0.2])},
        "rollouts": {
            "undisturbed": {
                "none": {"cost": torch.tensor([1.0, 5.0]), "task_error": torch.tensor([0.1, 0.3])}
            }
        },
    }
    report = build_report(results, settings=settings)
    md = render_markdown(report)
    assert report["settings"] == settings
    assert md.index("## Settings") < md.index("## Task error")
    assert f"* disturbances: {settings['disturbances']}" in md


def test_unconverged_baseline_solves_are_counted_and_left_out_of_the_threshold():
    """Baseline costs [1, 2, 50] with the 50 from a solve that hit its iteration cap: the
    threshold is 2 × 2 = 4 (not 2 × 50), a policy rollout of cost 10 is unstable, and the
    report says one solve did not converge."""
    base = {
        "cost": torch.tensor([1.0, 2.0, 50.0]),
        "task_error": torch.tensor([0.1, 0.2, 0.3]),
        "converged": torch.tensor([True, True, False]),
    }
    pol = {"cost": torch.tensor([1.5, 10.0, 3.9]), "task_error": torch.tensor([0.1, 0.2, 0.3])}
    results = {"baseline": base, "rollouts": {"undisturbed": {"none": pol}}}
    report = build_report(results, unstable_factor=2.0)
    assert report["baseline"]["max_cost"] == 2.0 and report["baseline"]["unconverged"] == 1
    assert report["results"]["undisturbed"]["none"]["unstable_percent"] == pytest.approx(100 / 3)
    md = render_markdown(report)
    assert "1 DDP solves did not converge and are left out of the maximum" in md
    # without flags (older evaluations): every solve counts, as before
    del base["converged"]
    old = build_report(results, unstable_factor=2.0)
    assert old["baseline"]["max_cost"] == 50.0 and old["baseline"]["unconverged"] == 0
    assert old["results"]["undisturbed"]["none"]["unstable_percent"] == 0.0
    assert "did not converge" not in render_markdown(old)


def test_the_baseline_under_each_condition_is_tabulated_with_the_same_threshold():
    results = _fake_results()
    g = torch.Generator().manual_seed(3)
    under = {
        cond: {"cost": torch.rand(20, generator=g) * 5, "task_error": torch.rand(20, generator=g)}
        for cond in results["rollouts"]
    }
    report = build_report({**results, "baseline_rollouts": under}, unstable_factor=2.0)
    base_max = results["baseline"]["cost"].max().item()
    md = render_markdown(report)
    section = md.split("## The TO baseline under each condition (for reference)")[1].split("##")[0]
    for cond, m in under.items():
        want = 100.0 * (m["cost"] > 2.0 * base_max).double().mean().item()
        e = report["baseline"]["conditions"][cond]
        assert e["unstable_percent"] == want and e["num_rollouts"] == 20
        assert e["task_error"]["median"] == pytest.approx(float(np.median(m["task_error"].numpy())))
        line = next(r for r in section.splitlines() if r.startswith(f"| {cond} |"))
        assert line == f"| {cond} | {want:.1f} | {format_number(e['task_error']['median'])} |"
    # an evaluation written before this table existed still renders, without it
    old = build_report(results, unstable_factor=2.0)
    assert "conditions" not in old["baseline"]
    assert "under each condition" not in render_markdown(old)
