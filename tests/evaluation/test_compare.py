"""`veronica report --compare`: median task errors of hand-built finished runs, by task."""

import json
import statistics

import pytest
import torch

from torchrl_veronica.cli import main
from torchrl_veronica.config import dump_config, load_config
from torchrl_veronica.evaluation import aggregate_seed_reports, build_report, write_report

CONDS = ("undisturbed", "model_mismatch")


def _results(errors: dict, base_errors: list) -> dict:
    """Evaluation results with the given task errors (costs: 1, 2, ... so none is unstable)."""
    n = len(base_errors)
    cost = torch.arange(1.0, n + 1)
    roll = {
        c: {v: {"cost": cost, "task_error": torch.tensor(e[c])} for v, e in errors.items()}
        for c in CONDS
    }
    return {"baseline": {"cost": cost, "task_error": torch.tensor(base_errors)}, "rollouts": roll}


def _run(path, task, results, seeds=None):
    recipe = {"task": {"name": task}, "evaluation": {"conditions": list(CONDS)}}
    if seeds is None:
        dump_config(load_config(recipe), path / "config.yaml")
        write_report(build_report(results), path)
        return
    dump_config(load_config({**recipe, "seeds": list(seeds)}), path / "config.yaml")
    reports = {}
    for s, res in zip(seeds, results, strict=True):
        reports[s] = build_report(res)
        write_report(reports[s], path / f"seed{s}")
    from torchrl_veronica.evaluation import write_seed_report

    write_seed_report(aggregate_seed_reports(reports), path)


def test_compare_tabulates_medians_per_task(tmp_path, capsys):
    # kuka3, one seed: medians of 5 rollouts by hand
    e3 = {
        "none": {"undisturbed": [0.5, 0.1, 0.3, 0.2, 0.9], "model_mismatch": [1, 2, 3, 4, 5]},
        "stackelberg": {"undisturbed": [0.05, 0.01, 0.02, 0.04, 0.03], "model_mismatch": [9] * 5},
    }
    _run(tmp_path / "k3", "kuka3_reach", _results(e3, [0.004, 0.001, 0.003, 0.002, 0.005]))
    # kuka7, two seeds (stackelberg only): per-seed medians 0.2 and 0.4
    e7a = {"stackelberg": {"undisturbed": [0.1, 0.2, 0.3], "model_mismatch": [0.7, 0.8, 0.6]}}
    e7b = {"stackelberg": {"undisturbed": [0.5, 0.4, 0.3], "model_mismatch": [1.0, 1.0, 1.0]}}
    _run(
        tmp_path / "k7",
        "kuka7_reach",
        [_results(e7a, [0.01, 0.02, 0.03]), _results(e7b, [0.03, 0.05, 0.04])],
        seeds=(0, 1),
    )
    out = tmp_path / "t2" / "table2.md"
    argv = ["report", "--compare", str(tmp_path / "k3"), str(tmp_path / "k7"), "--out", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    data = json.loads(out.with_suffix(".json").read_text())
    assert [r["label"] for r in data["runs"]] == ["kuka3_reach (3 DOF)", "kuka7_reach (7 DOF)"]
    assert data["variants"] == ["none", "stackelberg"] and data["conditions"] == list(CONDS)
    k3, k7 = data["runs"]
    assert k3["results"]["undisturbed"]["none"]["mean"] == pytest.approx(0.3)
    assert k3["results"]["undisturbed"]["stackelberg"]["mean"] == pytest.approx(0.03)
    assert k3["results"]["model_mismatch"]["none"]["mean"] == pytest.approx(3.0)
    assert k3["baseline"]["mean"] == pytest.approx(0.003) and k3["seeds"] is None
    sar = k7["results"]["undisturbed"]["stackelberg"]
    assert sar["values"] == pytest.approx([0.2, 0.4]) and sar["mean"] == pytest.approx(0.3)
    assert sar["std"] == pytest.approx(statistics.stdev([0.2, 0.4]))
    assert k7["baseline"]["values"] == pytest.approx([0.02, 0.04]) and k7["seeds"] == [0, 1]
    assert "none" not in k7["results"]["undisturbed"]
    md = out.read_text()
    assert md == printed
    rows = [x for x in md.splitlines() if x.startswith("| kuka")]
    assert rows[0] == "| kuka3_reach (3 DOF) | 3.00e-03 | 3.00e-01 | 3.00e-02 |"
    assert rows[1] == "| kuka7_reach (7 DOF) | 3.00e-02 ± 1.41e-02 | — | 3.00e-01 ± 1.41e-01 |"
    assert "## model_mismatch" in md and len(rows) == 4
    table2 = md.split("## Table 2 layout (undisturbed)")[1].split("##")[0].strip().splitlines()
    assert table2[0] == "| | kuka3_reach (3 DOF) | kuka7_reach (7 DOF) |"
    assert table2[4] == "| VERONICA-SAR | 3.00e-02 | 3.00e-01 ± 1.41e-01 |"


def test_compare_errors(tmp_path, capsys):
    assert main(["report", "--compare", str(tmp_path / "nothing")]) == 2
    assert "not a run folder" in capsys.readouterr().err
    dump_config(load_config({"task": {"name": "kuka3_reach"}}), tmp_path / "config.yaml")
    assert main(["report", "--compare", str(tmp_path)]) == 2
    assert "not finished" in capsys.readouterr().err
    assert main(["report", str(tmp_path), "--compare", str(tmp_path)]) == 2
    assert "not both" in capsys.readouterr().err
    assert main(["report"]) == 2
    assert "needs RUN_DIR" in capsys.readouterr().err
