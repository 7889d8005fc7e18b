"""`veronica sweep`: parsing of the swept key, a two-value ε sweep of a tiny recipe, resume."""

import json
from pathlib import Path

import pytest
import torch
from tiny_recipe import tiny_overrides

from torchrl_veronica.cli import main
from torchrl_veronica.run.sweep import parse_sweep, point_overrides, split_values

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "quick.yaml"
TINY = tiny_overrides(
    {
        "learner.epochs": "2",
        "admm.max_iterations": "1",
        "admm.patience": None,
        "evaluation.conditions": "[undisturbed, model_mismatch]",
    },
    extra=["learner.logger=none"],
)


def test_parse_sweep_finds_the_one_swept_key():
    key, values, fixed = parse_sweep(["policy.hidden=[64, 64]", "loss.epsilon=0, 0.005,1e-2"])
    assert (key, values, fixed) == (
        "loss.epsilon",
        ["0", "0.005", "1e-2"],
        ["policy.hidden=[64, 64]"],
    )
    assert parse_sweep(["policy.hidden=[32, 32],[64, 64]"])[1] == ["[32, 32]", "[64, 64]"]
    assert split_values("{a: 1, b: [2, 3]},'x,y'") == ["{a: 1, b: [2, 3]}", "'x,y'"]
    with pytest.raises(ValueError, match="comma-separated"):
        parse_sweep(["loss.epsilon=0.01", "policy.hidden=[64, 64]"])
    with pytest.raises(ValueError, match=r"only one key.*loss.epsilon.*loss.alpha"):
        parse_sweep(["loss.epsilon=0,1", "loss.alpha=1,2"])
    with pytest.raises(ValueError, match=r"repeated.*1e-2"):
        parse_sweep(["loss.epsilon=0.01,1e-2"])
    with pytest.raises(ValueError, match="empty value"):
        parse_sweep(["loss.epsilon=0.01,"])


def test_epsilon_zero_trains_none_in_place_of_the_epsilon_variants():
    over, aliases = point_overrides(
        RECIPE, ["loss.variants=[gaussian, adversarial, stackelberg]"], "loss.epsilon", "0"
    )
    assert over[-1] == "loss.variants=[gaussian, none]"
    assert aliases == {"gaussian": "gaussian", "adversarial": "none", "stackelberg": "none"}
    over, aliases = point_overrides(RECIPE, [], "loss.epsilon", "0.01")
    assert over == ["loss.epsilon=0.01"] and all(k == v for k, v in aliases.items())


def _load(path):
    return torch.load(path, weights_only=False)


def test_epsilon_sweep_shares_the_teacher_solve_and_tabulates_each_value(tmp_path, capsys):
    from torchrl_veronica.config import load_config
    from torchrl_veronica.run import first_solve, make_task

    run = tmp_path / "sweep"
    argv = ["sweep", str(RECIPE), *TINY, "loss.epsilon=0,0.01", "--run-dir", str(run)]
    assert main([*argv, "--no-progress"]) == 0, capsys.readouterr().err[-3000:]
    zero, pos = run / "loss.epsilon=0", run / "loss.epsilon=0.01"
    assert load_config(zero / "config.yaml").loss.variants == ("none",)
    assert load_config(pos / "config.yaml").loss.variants == ("none", "stackelberg")
    # computed once, hard-linked into the second point
    for f in ("checkpoints/initial.pt", "checkpoints/baseline.pt", "checkpoints/none/final.pt"):
        assert (zero / f).stat().st_ino == (pos / f).stat().st_ino, f
    assert not (zero / "checkpoints" / "stackelberg").exists()
    # the shared first solve is what the second point would have computed by itself
    cfg = load_config(pos / "config.yaml")
    alone = first_solve(cfg, make_task(cfg), tmp_path / "alone")
    shared = _load(pos / "checkpoints" / "initial.pt")
    assert torch.equal(alone["solution"]["action"], shared["solution"]["action"])
    assert torch.equal(alone["initial"]["state"], shared["initial"]["state"])

    sweep = json.loads((run / "sweep.json").read_text())
    assert sweep["key"] == "loss.epsilon" and sweep["values"] == ["0", "0.01"]
    assert sweep["variants"] == ["none", "stackelberg"]
    assert sweep["points"][1]["shared"] == {
        "first_solve": "0",
        "baseline": "0",
        "variant/none": "0",
        "variant/stackelberg": "0.01",
    }
    for cond in ("undisturbed", "model_mismatch"):
        for value, point, trained in ((("0", zero, "none")), ("0.01", pos, "stackelberg")):
            ev = _load(point / "evaluation.pt")
            m = ev["rollouts"][cond][trained]
            cell = sweep["results"][cond]["stackelberg"][value]
            assert cell["trained_as"] == trained
            assert cell["task_error.median"]["mean"] == pytest.approx(
                float(m["task_error"].median())
                if len(m["task_error"]) % 2
                else float(m["task_error"].sort().values[1:3].mean())
            )
            unstable = (m["cost"] > 2.0 * ev["baseline"]["cost"].max()).double().mean() * 100
            assert cell["unstable_percent"]["mean"] == pytest.approx(float(unstable))
        # ε does not enter the unregularized loss: its column is one run, the same numbers
        none = sweep["results"][cond]["none"]
        assert none["0"]["cost.median"] == none["0.01"]["cost.median"]
    md = (run / "sweep.md").read_text()
    assert "| undisturbed | VERONICA-SAR |" in md and "*" in md and "ε = 0" in md
    assert (run / "plots" / "cost_percentiles.png").stat().st_size > 10_000

    # resume: nothing is redone; a second sweep into the same folder is refused
    stamp = (pos / "report.json").stat().st_mtime_ns
    assert main([*argv, "--no-progress", "--resume"]) == 0
    assert (pos / "report.json").stat().st_mtime_ns == stamp
    assert json.loads((run / "sweep.json").read_text()) == sweep
    (run / "sweep.md").unlink()
    assert main(["report", str(run)]) == 0  # a sweep folder: its table and plot rebuilt
    assert json.loads((run / "sweep.json").read_text()) == sweep
    assert (run / "sweep.md").read_text() == md
    capsys.readouterr()
    assert main([*argv, "--no-progress"]) == 2
    assert "already holds a sweep" in capsys.readouterr().err
    assert main([*argv[:-3], "loss.epsilon=0,0.02", *argv[-2:], "--resume"]) == 2
    assert "differs from it in ['values']" in capsys.readouterr().err


def test_stage_settings_name_what_each_shared_stage_depends_on():
    from torchrl_veronica.config import load_config
    from torchrl_veronica.pipeline import stage_settings

    base = stage_settings(load_config(RECIPE))

    def changed(*over):
        new = stage_settings(load_config(RECIPE, over))
        return sorted(k for k in base if new[k] != base[k])

    assert changed("loss.epsilon=0.05") == ["variant/adversarial", "variant/stackelberg"]
    assert changed("loss.init_std=0.01") == [
        "variant/adversarial",
        "variant/gaussian",
        "variant/stackelberg",
    ]
    every_variant = [f"variant/{v}" for v in ("adversarial", "gaussian", "none", "stackelberg")]
    assert changed("teacher.max_iterations=7") == ["baseline", "first_solve", *every_variant]
    assert changed("task.num_initial_conditions=7") == ["first_solve", *every_variant]
    assert changed("evaluation.seed=3", "evaluation.mass_offset=-0.1") == ["baseline"]
    assert changed("learner.epochs=3") == every_variant
    assert changed("learner.progress=false", "learner.logger=none") == []
    assert changed("seed=5") == ["first_solve", *every_variant]
    assert changed("teacher.chunk_size=7") == ["first_solve", *every_variant]
    assert changed("teacher.neighbour_seeds=7") == ["baseline", "first_solve", *every_variant]


@pytest.mark.slow
def test_multi_seed_sweep_shares_per_seed_and_reports_across_seeds(tmp_path):
    import statistics

    from torchrl_veronica.run.sweep import run_sweep

    over = [o for o in TINY if not o.startswith(("loss.variants", "evaluation.conditions"))]
    over += ["loss.variants=[gaussian]", "evaluation.conditions=[undisturbed]", "seeds=[0, 1]"]
    run = tmp_path / "sweep"
    report = run_sweep(RECIPE, [*over, "loss.init_std=0.001,0.1"], run_dir=run, progress=False)
    a, b = run / "loss.init_std=0.001", run / "loss.init_std=0.1"
    for s in (0, 1):
        for f in ("checkpoints/initial.pt", "checkpoints/baseline.pt"):
            assert (a / f"seed{s}" / f).stat().st_ino == (b / f"seed{s}" / f).stat().st_ino
        assert (a / f"seed{s}/checkpoints/gaussian/final.pt").stat().st_ino != (
            b / f"seed{s}/checkpoints/gaussian/final.pt"
        ).stat().st_ino
    seed_inits = [_load(b / f"seed{s}/checkpoints/initial.pt")["initial"]["state"] for s in (0, 1)]
    assert not torch.equal(*seed_inits)  # each seed its own training starts
    for value, point in (("0.001", a), ("0.1", b)):
        per_seed = [
            json.loads((point / f"seed{s}/report.json").read_text())["results"]["undisturbed"][
                "gaussian"
            ]["task_error"]["median"]
            for s in (0, 1)
        ]
        cell = report["results"]["undisturbed"]["gaussian"][value]["task_error.median"]
        assert cell["values"] == pytest.approx(per_seed)
        assert cell["std"] == pytest.approx(statistics.stdev(per_seed))
    assert report["points"][1]["seeds"] == [0, 1]
    assert " ± " in (run / "sweep.md").read_text()
