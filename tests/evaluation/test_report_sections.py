"""Every section of ``report.md`` and every entry of ``report.json`` from hand-built inputs:
the markdown is compared with text written out by hand, the JSON aggregates with numpy."""

import json
import math

import numpy as np
import torch

from torchrl_veronica.evaluation import build_report, write_report


def _t(*values):
    return torch.tensor(values, dtype=torch.float64)


# baseline max cost 4, unstable factor 3: a rollout is unstable above 12 (12 itself is not)
RESULTS = {
    "baseline": {"cost": _t(1.0, 2.0, 4.0), "task_error": _t(0.01, 0.02, 0.03)},
    "rollouts": {
        "undisturbed": {
            "none": {
                "cost": _t(2.0, 4.0, 6.0, 8.0),  # median 5, none unstable
                "task_error": _t(0.1, 0.2, 0.3, 0.4),  # 0.25 ± sqrt(0.05 / 3) = 0.129
                "total_variation": _t(1.0, 1.0, 1.0, 1.0),
                "lipschitz": _t(0.5, 1.5, 2.5, 3.5),  # median 2
            },
            "stackelberg": {
                "cost": _t(10.0, 12.0, 13.0, 100.0),  # median 12.5, 13 and 100 unstable: 50 %
                "task_error": _t(0.5, 0.5, 0.5, 0.5),
                "total_variation": _t(0.0, 1.0, 2.0, 3.0),  # mean 1.5
                "lipschitz": _t(1.0, 2.0, 3.0, 5.0),  # median 2.5
            },
        },
        "model_mismatch": {  # stackelberg not evaluated here: "—"
            "none": {
                "cost": _t(float("nan"), 1.0, 2.0, 20.0),  # NaN and 20 unstable: 50 %
                "task_error": _t(0.5, 0.5, 1.0, 1.0),  # 0.75 ± sqrt(0.25 / 3) = 0.289
                "total_variation": _t(2.0, 2.0, 2.0, 2.0),
                "lipschitz": _t(4.0, 4.0, 4.0, 4.0),
            },
        },
    },
}
HISTORY = {
    "none": [{"iteration": 1, "q_bc": 0.5}, {"iteration": 2, "q_bc": 0.25}],
    "stackelberg": [{"iteration": 1, "q_bc": 0.75}],
}
SETTINGS = {"task": "kuka3_reach", "disturbances": "model mismatch -0.25 kg per link"}

EXPECTED_MD = """\
# VERONICA evaluation report

TO baseline (DDP solution with its feedback gains, undisturbed): task error 2.00e-02 ± \
1.00e-02, cost max 4.00e+00. A rollout is unstable when its cost exceeds 3 × the baseline \
maximum.

## Settings

* task: kuka3_reach
* disturbances: model mismatch -0.25 kg per link

## Task error (mean ± std)

| | No perturbation | VERONICA-SAR |
|---|---|---|
| undisturbed | 2.50e-01 ± 1.29e-01 | 5.00e-01 ± 0.00e+00 |
| model_mismatch | 7.50e-01 ± 2.89e-01 | — |

## Unstable rollouts (%)

| | No perturbation | VERONICA-SAR |
|---|---|---|
| undisturbed | 0.0 | 50.0 |
| model_mismatch | 50.0 | — |

## Cumulative cost (median)

| | No perturbation | VERONICA-SAR |
|---|---|---|
| undisturbed | 5.00e+00 | 1.25e+01 |
| model_mismatch | nan | — |

## Smoothness: control total variation (mean)

| | No perturbation | VERONICA-SAR |
|---|---|---|
| undisturbed | 1.00e+00 | 1.50e+00 |
| model_mismatch | 2.00e+00 | — |

## Smoothness: local Lipschitz constant along the rollout (median)

| | No perturbation | VERONICA-SAR |
|---|---|---|
| undisturbed | 2.00e+00 | 2.50e+00 |
| model_mismatch | 4.00e+00 | — |

## ADMM: Q_BC per iteration

* No perturbation: 5.00e-01, 2.50e-01
* VERONICA-SAR: 7.50e-01
"""


def _numpy_summary(values: torch.Tensor) -> dict:
    v = values.numpy()
    out = {
        "mean": np.mean(v),
        "std": np.std(v, ddof=1),
        "median": np.median(v),
        "min": np.min(v),
        "max": np.max(v),
    }
    out.update({f"p{p}": np.percentile(v, p) for p in (5, 25, 50, 75, 95)})
    return out


def test_report_md_every_section_hand_written(tmp_path):
    report = build_report(RESULTS, unstable_factor=3.0, admm_history=HISTORY, settings=SETTINGS)
    write_report(report, tmp_path)
    assert (tmp_path / "report.md").read_text() == EXPECTED_MD


def test_report_json_every_entry_against_numpy(tmp_path):
    report = build_report(RESULTS, unstable_factor=3.0, admm_history=HISTORY, settings=SETTINGS)
    write_report(report, tmp_path)
    js = json.loads((tmp_path / "report.json").read_text())
    assert set(js) == {
        "unstable_factor", "baseline", "conditions", "variants", "results", "admm", "settings",
    }  # fmt: skip
    assert js["unstable_factor"] == 3.0
    assert js["conditions"] == ["undisturbed", "model_mismatch"]
    assert js["variants"] == ["none", "stackelberg"]
    assert js["admm"] == HISTORY and js["settings"] == SETTINGS
    base = RESULTS["baseline"]
    assert js["baseline"]["max_cost"] == 4.0
    for key in ("cost", "task_error"):
        np.testing.assert_allclose(
            [js["baseline"][key][s] for s in _numpy_summary(base[key])],
            list(_numpy_summary(base[key]).values()),
            rtol=1e-12,
        )
    unstable = {
        ("undisturbed", "none"): 0.0,
        ("undisturbed", "stackelberg"): 50.0,
        ("model_mismatch", "none"): 50.0,
    }
    assert {(c, v) for c in js["results"] for v in js["results"][c]} == set(unstable)
    for (cond, variant), percent in unstable.items():
        entry = js["results"][cond][variant]
        assert entry["unstable_percent"] == percent and entry["num_rollouts"] == 4
        metrics = RESULTS["rollouts"][cond][variant]
        assert set(entry) == {*metrics, "unstable_percent", "num_rollouts"}
        for key, values in metrics.items():
            want = _numpy_summary(values)
            assert set(entry[key]) == set(want)
            for stat, value in want.items():
                got = entry[key][stat]
                assert (math.isnan(got) and math.isnan(value)) or math.isclose(
                    got, value, rel_tol=1e-12, abs_tol=1e-15
                ), (cond, variant, key, stat, got, value)
