"""scripts/extrapolate_timings.py: stage times scaled by hand-computed work ratios."""

import importlib.util
import json
from pathlib import Path

import pytest

from torchrl_veronica.config import dump_config, load_config

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location(
        "extrapolate_timings", ROOT / "scripts" / "extrapolate_timings.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_extrapolation_scales_each_stage_with_its_work(tmp_path, capsys):
    ex = _script()
    # measured: N = 100, T = 150 (quick recipe), 10 epochs; two iterations of "none"
    measured = load_config(
        ROOT / "recipes" / "quick.yaml",
        ["task.num_initial_conditions=100", "learner.epochs=10", "loss.variants=[none]"],
    )
    # target: N = 1000, T = 300, 40 epochs, 4 ADMM iterations
    target = load_config(
        ROOT / "recipes" / "quick.yaml",
        [
            "task.num_initial_conditions=1000",
            "task.options={horizon: 300, position_weight: 100.0}",
            "learner.epochs=40",
            "loss.variants=[none, stackelberg]",
            "admm.max_iterations=4",
        ],
    )
    timings = {
        "first_solve": 10.0,
        "none": {"iterations": 2, "primal_to": 3.0, "policy": 8.0, "primal_pl": 2.0, "dual": 0.2},
        "baseline_solve": 5.0,
        "evaluation": 7.0,
    }
    out = ex.extrapolate(timings, measured, target, batch_factor=1.5)
    rows = {name: (s, f, x) for name, s, f, x in out["rows"]}
    traj = (1000 * 300) / (100 * 150)  # 20
    assert rows["first solve"] == pytest.approx((10.0, traj, 10.0 * traj))
    # primal TO measured once (iteration 2), run 3 times in 4 iterations
    assert rows["none: primal_to x 3"] == pytest.approx((3.0, traj * 3, 3.0 * traj * 3))
    assert rows["none: policy x 4"] == pytest.approx((4.0, traj * 4 * 1.5 * 4, 4.0 * 480))
    assert rows["none: primal_pl x 4"][2] == pytest.approx(1.0 * traj * 4)
    assert rows["evaluation"] == pytest.approx((7.0, 1.0, 7.0))
    want = 10 * traj + 3 * traj * 3 + 4 * 480 + 1 * traj * 4 + 0.1 * traj * 4 + 5 + 7
    assert out["total_s"] == pytest.approx(want)
    assert out["missing_variants"] == ["stackelberg"]
    # the command line reads a run folder
    dump_config(measured, tmp_path / "config.yaml")
    raw = {"first_solve": 10.0, "none": {"1": {"policy": 4.0}, "2": {"policy": 4.0}}}
    (tmp_path / "timings.json").write_text(json.dumps(raw))
    dump_config(target, tmp_path / "target.yaml")
    assert ex.main([str(tmp_path), str(tmp_path / "target.yaml")]) == 0
    text = capsys.readouterr().out
    assert "| none: policy x 4 | 4.0 |" in text and "not measured, left out: stackelberg" in text
    assert ex.main([str(tmp_path / "nope"), str(tmp_path / "target.yaml")]) == 2
    # a run of session 8 on: its last iteration had no PL and dual updates (runs), so the
    # measured PL time is one update's and the target runs 3 in 4 iterations
    skipped = {
        **timings,
        "none": {
            **timings["none"],
            "runs": {"policy": 2, "primal_to": 1, "primal_pl": 1, "dual": 1},
        },
    }
    rows = {n: (s, f, x) for n, s, f, x in ex.extrapolate(skipped, measured, target)["rows"]}
    assert rows["none: primal_pl x 3"] == pytest.approx((2.0, traj * 3, 2.0 * traj * 3))
    assert rows["none: dual x 3"][0] == pytest.approx(0.2)
    assert rows["none: primal_to x 3"][0] == pytest.approx(3.0)
    with pytest.raises(ValueError, match="batch_factor"):
        ex.extrapolate(timings, measured, target, batch_factor=0)
