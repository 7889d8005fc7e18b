"""The ADMM loop's stopping rule and best-policy choice, Q_BC by hand, and
``evaluation.unstable_factor`` through to ``report.md``/``report.json`` and the plot cap."""

import copy
import json
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

import torchrl_veronica.evaluation.plots as plots
import torchrl_veronica.pipeline as pipeline
import torchrl_veronica.run.chain as chain
import torchrl_veronica.run.recipe as recipe
from torchrl_veronica.config import load_config
from torchrl_veronica.run import derive_shorter_chain
from torchrl_veronica.training import PolicyLearner

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "quick.yaml"
# Scripted Q_BC per ADMM iteration. none: best at 2, the tie at 3 is no decrease, the 4th
# iteration exhausts patience 2 (the lower values after it are never reached). gaussian:
# decreasing every time, stopped by admm.max_iterations = 5 with the last policy best.
SCRIPT = {"none": [5.0, 3.0, 3.0, 4.0, 1.0, 0.5], "gaussian": [5.0, 4.0, 3.0, 2.0, 1.0, 0.5]}
OVERRIDES = [
    "task.options={horizon: 10}",
    "task.num_initial_conditions=3",
    "teacher.max_iterations=2",
    "teacher.drop_unconverged=false",
    "loss.variants=[none, gaussian]",
    "learner.epochs=2",
    "learner.batch_size=16",
    "learner.progress=false",
    "learner.logger=none",
    "admm.max_iterations=5",
    "admm.patience=2",
    "evaluation.num_initial_conditions=3",
    "evaluation.conditions=[undisturbed, model_mismatch]",
    "evaluation.unstable_factor=3.0",
]


def _scripted(run_dir: Path, script: dict, overrides: list[str]) -> dict:
    """Run the recipe with Q_BC scripted per variant; returns the policy each value was given
    for."""
    seen = {v: [] for v in script}
    current = []  # the variant whose ADMM chain runs
    real_run_variant = recipe.run_variant
    mp = pytest.MonkeyPatch()

    def run_variant(cfg, task, run_dir, variant, *args):
        current.append(variant)
        return real_run_variant(cfg, task, run_dir, variant, *args)

    def scripted_q_bc(policy, demos, **kw):
        variant = current[-1]
        seen[variant].append(copy.deepcopy(policy.state_dict()))
        return script[variant][len(seen[variant]) - 1]

    mp.setattr(chain, "q_bc", scripted_q_bc)
    mp.setattr(recipe, "run_variant", run_variant)
    try:
        pipeline.run_recipe(RECIPE, run_dir=run_dir, overrides=overrides, progress=False)
    finally:
        mp.undo()
    return seen


@pytest.fixture(scope="module")
def scripted_run(tmp_path_factory):
    """A run whose Q_BC values are scripted; records the policy each value was given for."""
    run_dir = tmp_path_factory.mktemp("stop") / "run"
    return run_dir, _scripted(run_dir, SCRIPT, OVERRIDES)


def test_select_last_runs_every_iteration_and_keeps_the_last_policy(tmp_path):
    """``admm.select: last``: Q_BC rising after iteration 1 neither stops the chain (patience 2
    would after iteration 3) nor picks iteration 1's policy."""
    over = [o for o in OVERRIDES if not o.startswith(("loss.variants", "admm.max_iterations"))]
    over += ["loss.variants=[none]", "admm.max_iterations=4", "admm.select=last"]
    seen = _scripted(tmp_path / "run", {"none": [1.0, 2.0, 3.0, 4.0, 5.0]}, over)
    final = torch.load(tmp_path / "run" / "checkpoints" / "none" / "final.pt", weights_only=False)
    assert [h["q_bc"] for h in final["history"]] == [1.0, 2.0, 3.0, 4.0]
    assert final["best_iteration"] == 4 and len(seen["none"]) == 4
    for k, t in final["policy"].items():
        assert torch.equal(t, seen["none"][3][k]), k
    assert any(not torch.equal(t, seen["none"][0][k]) for k, t in final["policy"].items())


def _validation_overrides(iterations: int, starts: int) -> list[str]:
    """The scripted run's overrides for one ``none`` chain under ``admm.select=validation``."""
    over = [o for o in OVERRIDES if not o.startswith(("loss.variants", "admm.max_iterations"))]
    return [
        *over,
        "loss.variants=[none]",
        f"admm.max_iterations={iterations}",
        "admm.select=validation",
        f"admm.validation_starts={starts}",
    ]


def test_select_validation_keeps_the_lowest_validation_mean_cost(tmp_path, monkeypatch):
    """Scripted validation mean costs 3, 1, inf, 2 (Q_BC falling all along): the chain runs
    all 4 iterations, keeps iteration 2's policy and stores every iteration's policy."""
    scripted = iter([3.0, 1.0, float("inf"), 2.0])
    seen_validation = []

    def summary(task, policy, starts, where="model"):
        assert where == "model"
        seen_validation.append((copy.deepcopy(policy.state_dict()), starts.batch_size[0]))
        return {"cost_mean": next(scripted), "cost_median": 0.0, "task_error_mean": 0.0}

    monkeypatch.setattr(chain, "rollout_summary", summary)
    over = _validation_overrides(iterations=4, starts=7)
    seen = _scripted(tmp_path / "run", {"none": [4.0, 3.0, 2.0, 1.0]}, over)
    final = torch.load(tmp_path / "run" / "checkpoints" / "none" / "final.pt", weights_only=False)
    assert [h["validation_cost_mean"] for h in final["history"]] == [3.0, 1.0, float("inf"), 2.0]
    assert final["best_iteration"] == 2
    assert [n for _, n in seen_validation] == [7, 7, 7, 7]
    for k, t in final["policy"].items():
        assert torch.equal(t, seen["none"][1][k]), k
        assert torch.equal(t, seen_validation[1][0][k]), k
    assert sorted(final["iteration_policies"]) == [1, 2, 3, 4]
    for p in range(4):
        for k, t in final["iteration_policies"][p + 1].items():
            assert torch.equal(t, seen["none"][p][k]), (p, k)
    report = (tmp_path / "run" / "report.md").read_text()
    assert "lowest mean cost in the torch model on 7 validation starts" in report


def test_validation_in_pybullet_chooses_by_pybullet_and_records_the_model_beside(
    tmp_path, monkeypatch
):
    """``admm.validation_env=pybullet``: the choice follows the PyBullet summaries (scripted
    3, 1, 2 against the model's 1, 2, 3), the model's are recorded as ``model_validation_*``."""
    scripted = {"pybullet": iter([3.0, 1.0, 2.0]), "model": iter([1.0, 2.0, 3.0])}
    calls = []

    def summary(task, policy, starts, where="model"):
        calls.append(where)
        return {"cost_mean": next(scripted[where]), "cost_median": 0.0, "task_error_mean": 0.0}

    monkeypatch.setattr(chain, "rollout_summary", summary)
    over = [*_validation_overrides(iterations=3, starts=5), "admm.validation_env=pybullet"]
    _scripted(tmp_path / "run", {"none": [4.0, 3.0, 2.0]}, over)
    final = torch.load(tmp_path / "run" / "checkpoints" / "none" / "final.pt", weights_only=False)
    assert calls == ["pybullet", "model"] * 3
    assert [h["validation_cost_mean"] for h in final["history"]] == [3.0, 1.0, 2.0]
    assert [h["model_validation_cost_mean"] for h in final["history"]] == [1.0, 2.0, 3.0]
    assert final["best_iteration"] == 2
    report = (tmp_path / "run" / "report.md").read_text()
    assert "lowest mean cost in PyBullet on 5 validation starts" in report


def test_patience_stops_and_the_best_policy_is_kept(scripted_run):
    run_dir, seen = scripted_run
    none = torch.load(run_dir / "checkpoints" / "none" / "final.pt", weights_only=False)
    gauss = torch.load(run_dir / "checkpoints" / "gaussian" / "final.pt", weights_only=False)
    assert [h["q_bc"] for h in none["history"]] == [5.0, 3.0, 3.0, 4.0]
    assert none["best_iteration"] == 2 and len(seen["none"]) == 4
    assert [h["q_bc"] for h in gauss["history"]] == SCRIPT["gaussian"][:5]
    assert gauss["best_iteration"] == 5 and len(seen["gaussian"]) == 5
    # the kept policy is the one trained in the best iteration, not the last one
    for k, t in none["policy"].items():
        assert torch.equal(t, seen["none"][1][k]), k
    assert any(not torch.equal(t, seen["none"][3][k]) for k, t in none["policy"].items())
    assert any(not torch.equal(t, seen["none"][2][k]) for k, t in none["policy"].items())
    for k, t in gauss["policy"].items():
        assert torch.equal(t, seen["gaussian"][4][k]), k
    lines = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [(r["variant"], r["iteration"]) for r in lines] == [
        *(("none", p) for p in range(1, 5)),
        *(("gaussian", p) for p in range(1, 6)),
    ]
    report = json.loads((run_dir / "report.json").read_text())
    assert report["admm"]["none"] == [
        {"iteration": p, "q_bc": q} for p, q in enumerate([5.0, 3.0, 3.0, 4.0], 1)
    ]
    # the saved final policy is what load_policies gives
    loaded = pipeline.load_policies(run_dir)["none"]
    for k, t in loaded.state_dict().items():
        assert torch.equal(t, none["policy"][k]), k


def test_q_bc_hand_computed():
    """π(o) = diag(1, 2) o + (0, 1) on 6 samples: squared errors 1, 0, 1, 4, 4, 25 (summed over
    the 2 action dims) → Q_BC = 35 / 6, for a [2, 3] batch and in chunks of 4."""
    lin = torch.nn.Linear(2, 2).double()
    with torch.no_grad():
        lin.weight.copy_(torch.tensor([[1.0, 0.0], [0.0, 2.0]]))
        lin.bias.copy_(torch.tensor([0.0, 1.0]))
    policy = TensorDictModule(lin, ["observation"], ["action"])
    obs = torch.tensor([[0, 0], [1, 0], [0, 1], [1, 1], [2, 0], [0, 2]], dtype=torch.float32)
    act = torch.tensor([[0, 0], [1, 1], [1, 3], [1, 1], [0, 1], [0, 0]], dtype=torch.float32)
    demos = TensorDict(observation=obs.view(2, 3, 2), action=act.view(2, 3, 2), batch_size=[2, 3])
    assert pipeline.q_bc(policy, demos) == pytest.approx(35 / 6, rel=1e-12)
    assert pipeline.q_bc(policy, demos, chunk=4) == pytest.approx(35 / 6, rel=1e-12)
    assert pipeline.q_bc(policy, demos[1:]) == pytest.approx((4 + 4 + 25) / 3, rel=1e-12)


def _hand_results(template: dict) -> dict:
    """The run's evaluation with hand-set costs: baseline max 4 → cap 3 × 4 = 12; variant costs
    1, 12, 12.5 (one of three above the cap: 33.3 %; with factor 2 it would be two: 66.7 %)."""
    results = copy.deepcopy(template)
    results["baseline"]["cost"] = torch.tensor([1.0, 4.0, 2.0], dtype=torch.float64)
    for per in results["rollouts"].values():
        for m in per.values():
            m["cost"] = torch.tensor([1.0, 12.0, 12.5], dtype=torch.float64)
    return results


def test_unstable_factor_reaches_report_and_plot_cap(scripted_run, tmp_path, monkeypatch):
    import shutil

    run_dir = tmp_path / "run"
    shutil.copytree(scripted_run[0], run_dir)
    real = torch.load(run_dir / "evaluation.pt", weights_only=False)
    torch.save(_hand_results(real), run_dir / "evaluation.pt")
    figures = {}
    real_save = plots.save_figure

    def keep(fig, path):
        figures[Path(path).name] = [
            (ax.get_ylim(), [line.get_ydata().tolist() for line in ax.get_lines()])
            for ax in fig.axes
        ]
        return real_save(fig, path)

    monkeypatch.setattr(plots, "save_figure", keep)
    report = pipeline.report_run(run_dir)
    assert report["unstable_factor"] == 3.0
    assert report["baseline"]["max_cost"] == 4.0
    for cond in ("undisturbed", "model_mismatch"):
        for v in ("none", "gaussian"):
            assert report["results"][cond][v]["unstable_percent"] == pytest.approx(100 / 3)
    assert json.loads((run_dir / "report.json").read_text()) == report
    md = (run_dir / "report.md").read_text()
    assert "cost exceeds 3 × the baseline maximum" in md
    unstable = md.split("## Unstable rollouts (%)")[1].split("##")[0]
    assert "| undisturbed | 33.3 | 33.3 |" in unstable
    # cost-percentile plot: y axis up to 1.05 × cap, every curve clamped at the cap 12
    axes = figures["cost_percentiles.png"]
    assert len(axes) == 2
    for (low, high), lines in axes:
        assert (low, high) == pytest.approx((0.0, 12.6))
        baseline, *variants = lines
        assert max(baseline) == pytest.approx(4.0)
        assert [max(v) for v in variants] == pytest.approx([12.0, 12.0])
        assert all(min(v) == pytest.approx(1.0) for v in variants)


def test_a_shorter_chain_is_the_first_iterations_of_a_longer_one(tmp_path):
    """``--share-from`` a run whose chains ran more ADMM iterations (``select: validation``,
    otherwise the same settings): the K-iteration chain is derived from its first K
    iterations, equal to training it (policy, history, choice), without training."""
    over = [o for o in OVERRIDES if not o.startswith(("loss.variants", "admm.max_iterations"))]
    over += ["loss.variants=[none]", "admm.select=validation", "admm.validation_starts=4"]
    long_run, derived, trained = tmp_path / "long", tmp_path / "derived", tmp_path / "trained"
    pipeline.run_recipe(RECIPE, run_dir=long_run, overrides=[*over, "admm.max_iterations=3"])
    pipeline.run_recipe(RECIPE, run_dir=trained, overrides=[*over, "admm.max_iterations=2"])
    calls = []
    real = PolicyLearner.fit
    mp = pytest.MonkeyPatch()
    mp.setattr(PolicyLearner, "fit", lambda self, *a, **k: calls.append(1) or real(self, *a, **k))
    try:
        pipeline.run_recipe(
            RECIPE,
            run_dir=derived,
            overrides=[*over, "admm.max_iterations=2"],
            share_from=[long_run],
        )
    finally:
        mp.undo()
    assert calls == []  # nothing trained
    got, ref = (
        torch.load(d / "checkpoints" / "none" / "final.pt", weights_only=False)
        for d in (derived, trained)
    )
    assert got["derived_from"]["max_iterations"] == 3
    assert got["best_iteration"] == ref["best_iteration"]
    assert got["history"] == ref["history"]
    assert sorted(got["iteration_policies"]) == [1, 2]
    for k, t in ref["policy"].items():
        assert torch.equal(got["policy"][k], t), k
    for p in (1, 2):
        for k, t in ref["iteration_policies"][p].items():
            assert torch.equal(got["iteration_policies"][p][k], t), (p, k)
    # a longer chain stopped after >= K iterations serves through its chain.pt
    (long_run / "checkpoints" / "none" / "final.pt").unlink()
    stopped = tmp_path / "from_stopped"
    pipeline.adopt_stages(load_config(derived / "config.yaml"), stopped, [long_run])
    again = torch.load(stopped / "checkpoints" / "none" / "final.pt", weights_only=False)
    assert again["derived_from"]["file"] == "chain.pt"
    assert again["history"] == ref["history"]
    for k, t in ref["policy"].items():
        assert torch.equal(again["policy"][k], t), k


def test_shorter_chains_are_derived_only_without_early_stopping(tmp_path):
    mine = {"seed": 0, "admm": {"max_iterations": 2, "select": "q_bc"}}
    theirs = {"seed": 0, "admm": {"max_iterations": 3, "select": "q_bc"}}
    donor = tmp_path / "final.pt"
    torch.save({"history": [], "iteration_policies": {}}, donor)
    assert not derive_shorter_chain(mine, theirs, donor, tmp_path / "out.pt")  # patience
    mine["admm"]["select"] = theirs["admm"]["select"] = "last"
    assert not derive_shorter_chain(mine, theirs, donor, tmp_path / "out.pt")  # no records
    theirs["seed"] = 1
    assert not derive_shorter_chain(mine, theirs, donor, tmp_path / "out.pt")
    # the first-solve and baseline stages have no ADMM selection: never derived, no error
    first = {"seed": 0, "admm": {"rho_x": 1.0, "rho_u": 1.0}}
    assert not derive_shorter_chain(first, {**first, "seed": 1}, donor, tmp_path / "out.pt")
    assert not derive_shorter_chain({"task": {}}, {"task": {"x": 1}}, donor, tmp_path / "o.pt")
    assert not (tmp_path / "out.pt").exists()
