"""End-to-end: recipe smoke run, kill-and-resume equals uninterrupted, run-folder errors."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tiny_recipe import TINY_RUN, train_in_process

from torchrl_veronica.pipeline import run_recipe
from torchrl_veronica.training import KILL_AFTER_BATCHES_ENV

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "quick.yaml"
VARIANTS = ("none", "stackelberg")
# conftest.TINY_RUN without its conditions: 4 problems x 15 steps = 60 samples / 16 = 4 batches
# per epoch, 4 epochs, 2 ADMM iterations: 32 optimisation steps per variant (2 DDP iterations do
# not converge: teacher.drop_unconverged=false keeps the 4 x 15 samples).
TINY = [o for o in TINY_RUN if not o.startswith("evaluation.conditions=")]
CONDITIONS = "evaluation.conditions=[undisturbed, sensor_noise, transition_noise, model_mismatch]"
assert [*TINY, CONDITIONS] == TINY_RUN


def _train(run_dir, *extra, env=None):
    cmd = [sys.executable, "-m", "torchrl_veronica.cli", "train", str(RECIPE)]
    cmd += ["--run-dir", str(run_dir), *TINY, CONDITIONS, *extra]
    full_env = {**os.environ, "OMP_NUM_THREADS": "1", **(env or {})}
    full_env.pop(KILL_AFTER_BATCHES_ENV, None) if not env else None
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=full_env, cwd=ROOT)


@pytest.fixture(scope="module")
def reference_run(tiny_run):
    """The uninterrupted run of ``[*TINY, CONDITIONS]`` (conftest's session-wide ``tiny_run``,
    shared with the other tests that read a run folder: copy it before writing into it)."""
    return tiny_run


def test_smoke_run_writes_the_run_folder(reference_run):
    d = reference_run
    for name in ("config.yaml", "metrics.jsonl", "report.md", "report.json", "evaluation.pt"):
        assert (d / name).is_file(), name
    assert (d / "demonstrations" / "initial").is_dir()
    for v in VARIANTS:
        assert (d / "checkpoints" / v / "final.pt").is_file()
    pngs = sorted(p.name for p in (d / "plots").glob("*.png"))
    assert pngs == ["controls.png", "cost_percentiles.png", "q_bc.png"]
    lines = [json.loads(x) for x in (d / "metrics.jsonl").read_text().splitlines()]
    assert [(r["variant"], r["iteration"]) for r in lines] == [
        (v, p) for v in VARIANTS for p in (1, 2)
    ]
    assert all(r["q_bc"] > 0 for r in lines)
    # The chains run 2 iterations: the last one skips the PL and dual updates (they would
    # only feed a primal TO update that never comes), the first one has them.
    for r in lines:
        last = r["iteration"] == 2
        assert r.get("primal_pl_skipped", False) is last, r
        assert ("residual_primal" in r and "residual_dual" in r and "q_bc_pl" in r) is not last
    timings = json.loads((d / "timings.json").read_text())
    for v in VARIANTS:
        assert "primal_pl" not in timings[v]["2"] and timings[v]["1"]["primal_pl"] > 0
    # report.json holds the aggregates of the saved per-rollout metrics (recomputed here)
    report = json.loads((d / "report.json").read_text())
    ev = torch.load(d / "evaluation.pt", weights_only=False)
    every = ["undisturbed", "sensor_noise", "transition_noise", "model_mismatch"]
    assert list(report["conditions"]) == every and list(ev["rollouts"]) == every
    base_max = ev["baseline"]["cost"].max().item()
    for cond, per in ev["rollouts"].items():
        for v in VARIANTS:
            m = per[v]
            got = report["results"][cond][v]
            assert got["task_error"]["mean"] == pytest.approx(m["task_error"].mean().item())
            assert got["task_error"]["std"] == pytest.approx(m["task_error"].std().item())
            want = 100.0 * (m["cost"] > 2.0 * base_max).double().mean().item()
            assert got["unstable_percent"] == pytest.approx(want)
            assert m["cost"].shape == (4,)
    md = (d / "report.md").read_text()
    assert "VERONICA-SAR" in md and "No perturbation" in md
    # Q_BC in metrics.jsonl: mean squared error of the saved best policy on its demonstrations
    # is what the report lists
    assert [h["q_bc"] for h in report["admm"]["none"]] == [
        r["q_bc"] for r in lines if r["variant"] == "none"
    ]


@pytest.mark.slow  # 7-10 s: CI (VERONICA_SLOW=1); the README suite stays under 2 min
def test_kill_mid_epoch_then_resume_equals_uninterrupted(reference_run, tmp_path, capsys):
    """A `veronica train` process SIGKILLed in the middle of an epoch; `--resume` (in this
    process: what it reads is only the folder the killed one left) redoes nothing finished and
    ends with the uninterrupted run's policies, metrics and report."""
    from torchrl_veronica.cli import main

    run_dir = tmp_path / "killed"
    # die in variant 2 (stackelberg), ADMM iteration 1, in the middle of epoch 3
    out = _train(run_dir, env={KILL_AFTER_BATCHES_ENV: "42"})
    assert out.returncode == -signal.SIGKILL, out.stderr[-3000:]
    learner_ckpt = torch.load(
        run_dir / "checkpoints" / "stackelberg" / "learner.pt", weights_only=False
    )
    assert (learner_ckpt["tag"], learner_ckpt["epochs_done"]) == ("iteration1", 2)
    assert not (run_dir / "report.json").exists()
    finished = {
        p: p.stat().st_mtime_ns
        for p in [run_dir / "checkpoints" / "initial.pt", run_dir / "checkpoints/none/final.pt"]
    }
    capsys.readouterr()
    args = ["train", str(RECIPE), "--run-dir", str(run_dir), *TINY, CONDITIONS, "--resume"]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "first box-DDP solve" not in err  # finished stages were not redone
    assert "variant none" in err and "none: ADMM iteration" not in err
    assert "stackelberg: ADMM iteration 1" in err  # the killed stage is
    for p, mtime in finished.items():
        assert p.stat().st_mtime_ns == mtime
    for v in VARIANTS:
        a = torch.load(reference_run / "checkpoints" / v / "final.pt", weights_only=False)
        b = torch.load(run_dir / "checkpoints" / v / "final.pt", weights_only=False)
        assert a["policy"].keys() == b["policy"].keys()
        for k in a["policy"]:
            assert torch.equal(a["policy"][k], b["policy"][k]), (v, k)
        assert a["history"] == b["history"]
    assert (run_dir / "metrics.jsonl").read_text() == (reference_run / "metrics.jsonl").read_text()
    assert json.loads((run_dir / "report.json").read_text()) == json.loads(
        (reference_run / "report.json").read_text()
    )


def _copy(run, tmp_path):
    import shutil

    shutil.copytree(run, tmp_path / "copy")
    return tmp_path / "copy"


def test_run_folder_errors(reference_run, tmp_path):
    run = _copy(reference_run, tmp_path)
    with pytest.raises(FileExistsError, match="--resume"):
        run_recipe(RECIPE, run_dir=run, overrides=[*TINY, CONDITIONS])
    with pytest.raises(ValueError, match=r"learner\.epochs"):
        run_recipe(
            RECIPE,
            run_dir=run,
            resume=True,
            overrides=[*TINY, CONDITIONS, "learner.epochs=5"],
        )
    with pytest.raises(FileNotFoundError, match="cannot resume"):
        run_recipe(RECIPE, run_dir=tmp_path / "fresh", resume=True, overrides=TINY)


def test_report_and_evaluate_commands_rebuild_the_outputs(reference_run, tmp_path):
    import shutil

    from torchrl_veronica.cli import main

    run_dir = tmp_path / "copy"
    shutil.copytree(reference_run, run_dir)
    want = json.loads((reference_run / "report.json").read_text())
    (run_dir / "report.md").unlink()
    shutil.rmtree(run_dir / "plots")
    assert main(["report", str(run_dir)]) == 0
    assert (run_dir / "report.md").read_text() == (reference_run / "report.md").read_text()
    assert len(list((run_dir / "plots").glob("*.png"))) == 3
    (run_dir / "evaluation.pt").unlink()
    (run_dir / "report.json").unlink()
    assert main(["evaluate", str(run_dir), "--no-progress"]) == 0
    assert json.loads((run_dir / "report.json").read_text()) == want


@pytest.mark.parametrize("variant", ["none", "gaussian", "adversarial", "stackelberg", "jacobian"])
def test_every_variant_builds_its_loss(variant):
    from tensordict import TensorDict

    from torchrl_veronica.config import load_config
    from torchrl_veronica.pipeline import build_policy, make_loss
    from torchrl_veronica.run import make_task

    cfg = load_config(RECIPE)
    task = make_task(cfg)
    policy = build_policy(cfg, task)
    again = build_policy(cfg, task)  # every variant starts from the same weights
    for a, b in zip(policy.parameters(), again.parameters(), strict=True):
        assert torch.equal(a, b)
    batch = TensorDict(
        {
            "observation": torch.randn(8, task.obs_dim, dtype=task.dtype),
            "action": torch.randn(8, task.control_dim, dtype=task.dtype),
        },
        [8],
    )
    out = make_loss(cfg, policy, variant)(batch)
    assert "loss_bc" in out.keys()
    assert ("loss_smooth" in out.keys()) == (variant != "none")


def test_default_run_dir_is_fresh_and_resume_picks_the_latest(tmp_path, monkeypatch):
    from torchrl_veronica.run import default_run_dir

    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError, match="no earlier run of 'quick'"):
        default_run_dir("quick", resume=True)
    fresh = default_run_dir("quick", resume=False)
    assert fresh.parent == Path("runs") and fresh.name.startswith("quick-")
    for name in ["quick-20260101-000000", "quick-20261213-101010", "quickish-20270101-000000"]:
        (tmp_path / "runs" / name).mkdir(parents=True)
    assert default_run_dir("quick", resume=True) == Path("runs") / "quick-20261213-101010"


def test_seeds_relabel_and_unconverged_counts(tmp_path):
    """`seeds` runs each seed in its own folder and reports mean ± std across them; DAgger
    relabelling (warm-started from the demonstrations) adds demonstrations; unconverged DDP
    solutions are left out and counted. One variant (the aggregation is per variant)."""
    over = [o for o in TINY if not o.startswith(("teacher.", "loss.variants"))]
    over += ["teacher.max_iterations=5", "loss.variants=[none]"]
    over += ["evaluation.conditions=[undisturbed]", "seeds=[0, 1]", "admm.relabel_states=1"]
    over += ["admm.relabel_warm_start=demonstration"]
    run_dir = tmp_path / "seeds"
    report = run_recipe(RECIPE, run_dir=run_dir, overrides=over, progress=False)
    assert report["seeds"] == [0, 1]
    per = {s: json.loads((run_dir / f"seed{s}" / "report.json").read_text()) for s in (0, 1)}
    assert list(report["results"]["undisturbed"]) == ["none"]
    for v in ("none",):
        vals = [per[s]["results"]["undisturbed"][v]["task_error"]["mean"] for s in (0, 1)]
        cell = report["results"]["undisturbed"][v]["task_error.mean"]
        assert cell["values"] == pytest.approx(vals)
        assert cell["mean"] == pytest.approx(sum(vals) / 2)
    assert "across 2 seeds" in (run_dir / "report.md").read_text()
    for s in (0, 1):
        sub = run_dir / f"seed{s}"
        initial = torch.load(sub / "checkpoints" / "initial.pt", weights_only=False)
        bad = int((~initial["solution"]["converged"]).sum())
        lines = [json.loads(x) for x in (sub / "metrics.jsonl").read_text().splitlines()]
        first = [r for r in lines if r["iteration"] == 1]
        assert all(r["unconverged"] == (bad if bad < 4 else 0) for r in first)
        assert all(r["relabel_relabeled"] + r["relabel_unconverged"] == 4 for r in first)
        second = [r for r in lines if r["iteration"] == 2]
        # iteration 2 trains on the ADMM demonstrations plus the relabeled ones
        assert all(
            b["demonstrations"]
            == a["demonstrations"] + a["relabel_relabeled"] - b["unconverged"] + a["unconverged"]
            for a, b in zip(first, second, strict=True)
        )


def test_evaluate_with_overrides_writes_a_sub_folder_and_keeps_the_run(reference_run, tmp_path):
    """`veronica evaluate RUN evaluation.k=v` re-evaluates the saved policies into
    RUN/evaluations/<k=v>/; at the run's own settings it reproduces the run's numbers."""
    from torchrl_veronica.cli import main

    reference_run = _copy(reference_run, tmp_path)
    report_path = reference_run / "report.json"
    before = report_path.stat().st_mtime_ns
    report = json.loads(report_path.read_text())
    assert main(["evaluate", str(reference_run), "evaluation.sensor_noise_zeta=0.01"]) == 0
    same = reference_run / "evaluations" / "sensor_noise_zeta=0.01"
    again = json.loads((same / "report.json").read_text())
    for cond in report["conditions"]:
        for v in VARIANTS:
            assert again["results"][cond][v] == report["results"][cond][v], (cond, v)
    assert "ζ = 0.01" in (same / "report.md").read_text()
    # The override reaches the sensor noise and nothing else. Reference for ζ = 0: the
    # undisturbed rollouts (no noise at all), bit for bit; for ζ = 0.2: the other three
    # conditions as the run evaluated them, and controls that vary more than twice as much as at
    # ζ = 0.01 (20x the noise on the policy input).
    assert main(["evaluate", str(reference_run), "evaluation.sensor_noise_zeta=0"]) == 0
    zero = torch.load(
        reference_run / "evaluations" / "sensor_noise_zeta=0" / "evaluation.pt", weights_only=True
    )["rollouts"]
    for v in VARIANTS:
        _same(zero["sensor_noise"][v], zero["undisturbed"][v], v)
    own = torch.load(reference_run / "evaluation.pt", weights_only=True)["rollouts"]
    assert not torch.equal(own["sensor_noise"]["none"]["cost"], own["undisturbed"]["none"]["cost"])
    assert main(["evaluate", str(reference_run), "evaluation.sensor_noise_zeta=0.2"]) == 0
    strong_dir = reference_run / "evaluations" / "sensor_noise_zeta=0.2"
    strong = json.loads((strong_dir / "report.json").read_text())
    assert "ζ = 0.2" in strong["settings"]["disturbances"]
    rollouts = torch.load(strong_dir / "evaluation.pt", weights_only=True)["rollouts"]
    for cond in ("undisturbed", "transition_noise", "model_mismatch"):
        _same(rollouts[cond], own[cond], cond)
    for v in VARIANTS:
        tv = (
            rollouts["sensor_noise"][v]["total_variation"],
            own["sensor_noise"][v]["total_variation"],
        )
        assert float(tv[0].mean()) > 2 * float(tv[1].mean()), (v, tv)  # measured: 3.5x
    assert report_path.stat().st_mtime_ns == before  # the run's own report is untouched
    assert main(["evaluate", str(reference_run), "learner.epochs=3"]) == 2


SEEDS = ["seeds=[0, 1]", "evaluation.conditions=[undisturbed]"]


@pytest.fixture(scope="module")
def multi_seed_reference(tmp_path_factory):
    """The uninterrupted `seeds` run, trained in this process (the kill/resume tests' runs are
    processes of their own)."""
    ref = tmp_path_factory.mktemp("seeds") / "ref"
    train_in_process(ref, RECIPE, [*TINY, CONDITIONS, *SEEDS])
    return ref


@pytest.mark.slow  # subprocess kill/resume runs: CI (VERONICA_SLOW=1)
def test_multi_seed_run_killed_in_its_second_seed_resumes_to_the_same_report(
    multi_seed_reference, tmp_path
):
    """A `seeds` run killed in the middle of seed 1 resumes (seed 0 untouched) and ends with
    exactly the report of an uninterrupted run."""
    extra, ref = SEEDS, multi_seed_reference
    run = tmp_path / "killed"
    # 64 optimisation steps per seed (2 variants x 32): die in seed 1, variant none
    out = _train(run, *extra, env={KILL_AFTER_BATCHES_ENV: "80"})
    assert out.returncode == -signal.SIGKILL, out.stderr[-3000:]
    assert (run / "seed0" / "report.json").is_file() and not (
        run / "seed1" / "report.json"
    ).exists()
    seed0 = (run / "seed0" / "report.json").stat().st_mtime_ns
    out = _train(run, *extra, "--resume")
    assert out.returncode == 0, out.stderr[-3000:]
    assert (run / "seed0" / "report.json").stat().st_mtime_ns == seed0
    for name in ("report.json", "seed0/report.json", "seed1/report.json", "seed1/metrics.jsonl"):
        assert (run / name).read_text() == (ref / name).read_text(), name


def test_policies_of_a_run_from_before_normalization_still_load(reference_run, tmp_path):
    """A config.yaml written before `policy.normalize` existed defaults to normalize=True; its
    saved (unnormalized) policies still load and act as saved."""
    import shutil

    from tensordict import TensorDict

    from torchrl_veronica.pipeline import build_policy, load_policies

    old = tmp_path / "old"
    shutil.copytree(reference_run, old)
    cfg_text = (old / "config.yaml").read_text()
    from torchrl_veronica.config import load_config

    cfg = load_config(old / "config.yaml", ["policy.normalize=false"])
    from torchrl_veronica.run import make_task

    task = make_task(cfg)
    plain = build_policy(cfg, task)
    torch.save({"policy": plain.state_dict()}, old / "checkpoints" / "none" / "final.pt")
    (old / "config.yaml").write_text(cfg_text.replace("  normalize: true\n", ""))
    loaded = load_policies(old)["none"]
    obs = torch.randn(5, task.obs_dim, dtype=task.dtype)
    td = TensorDict(observation=obs, batch_size=[5])
    torch.testing.assert_close(loaded(td.clone())["action"], plain(td.clone())["action"])


def test_stage_timings_cover_every_stage_within_the_run_time(reference_run):
    from torchrl_veronica.pipeline import stage_timings

    t = stage_timings(reference_run)
    raw = json.loads((reference_run / "timings.json").read_text())
    for v in VARIANTS:
        # iteration 1 starts from the shared first solve; iteration 2 re-solves the TO and,
        # the last, has no PL and dual updates
        assert raw[v]["1"].keys() == {"policy", "primal_pl", "dual"}
        assert raw[v]["2"].keys() == {"primal_to", "policy"}
        assert t[v]["iterations"] == 2
        assert t[v]["runs"] == {"policy": 2, "primal_pl": 1, "dual": 1, "primal_to": 1}
        assert t[v]["policy"] == pytest.approx(raw[v]["1"]["policy"] + raw[v]["2"]["policy"])
    stages = [t["first_solve"], t["baseline_solve"], t["evaluation"]]
    stages += [t[v][s] for v in VARIANTS for s in ("primal_to", "policy", "primal_pl", "dual")]
    assert all(s > 0 for s in stages)
    # the stages ran one after the other between config.yaml (written first) and report.json
    elapsed = (reference_run / "report.json").stat().st_mtime - (
        reference_run / "config.yaml"
    ).stat().st_mtime
    assert sum(stages) <= elapsed


def test_stage_timings_are_the_time_spent_in_each_stage(tmp_path, monkeypatch):
    """Against a clock that only the stages move: each stage's function (the teacher's TO, PL
    and dual updates, the learner's epochs, the baseline solve, the evaluation) advances it by
    its own known amount, so ``timings.json`` must hold exactly those amounts, each under its
    own stage, iteration and variant (a timer started too early or read too late, or a stage
    booked under another's name, gives other numbers)."""
    from types import SimpleNamespace

    from torchrl_veronica import collectors
    from torchrl_veronica.pipeline import stage_timings
    from torchrl_veronica.run import folder
    from torchrl_veronica.teacher import ADMMTeacher
    from torchrl_veronica.training import PolicyLearner

    clock = {"now": 0.0}
    cost = {"primal_to_update": 1000.0, "fit": 100.0, "primal_pl_update": 10.0,
            "dual_update": 1.0, "solve_baseline": 0.5, "evaluate_policies": 0.25}  # fmt: skip

    def advancing(owner, name):
        original = getattr(owner, name)

        def timed(*args, **kwargs):
            out = original(*args, **kwargs)
            clock["now"] += cost[name]
            return out

        monkeypatch.setattr(owner, name, timed)

    for owner, name in [
        (ADMMTeacher, "primal_to_update"), (ADMMTeacher, "primal_pl_update"),
        (ADMMTeacher, "dual_update"), (PolicyLearner, "fit"),
        (collectors, "solve_baseline"), (collectors, "evaluate_policies"),
    ]:  # fmt: skip
        advancing(owner, name)
    fake = SimpleNamespace(
        perf_counter=lambda: clock["now"], monotonic=folder.time.monotonic,
        strftime=folder.time.strftime,
    )  # fmt: skip
    monkeypatch.setattr(folder, "time", fake)  # the one clock every stage is timed by
    over = [o for o in TINY if not o.startswith("loss.variants")]
    over += ["loss.variants=[none, stackelberg]", "evaluation.conditions=[undisturbed]"]
    run_recipe(RECIPE, run_dir=tmp_path / "run", overrides=over, progress=False)
    raw = json.loads((tmp_path / "run" / "timings.json").read_text())
    chain = {"1": {"policy": 100.0, "primal_pl": 10.0, "dual": 1.0},  # iteration 1: shared TO
             "2": {"primal_to": 1000.0, "policy": 100.0}}  # the last: no PL, no dual  # fmt: skip
    assert raw == {
        "first_solve": 1000.0, "none": chain, "stackelberg": chain,
        "baseline_solve": 0.5, "evaluation": 0.25,
    }  # fmt: skip
    t = stage_timings(tmp_path / "run")
    assert t["none"]["primal_to"] == 1000.0 and t["stackelberg"]["policy"] == 200.0
    assert t["none"]["runs"] == {"policy": 2, "primal_pl": 1, "dual": 1, "primal_to": 1}


def _same(a, b, where=""):
    """Nested dicts / lists / TensorDicts of tensors and numbers, bit for bit."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and torch.equal(a, b), where
    elif hasattr(a, "keys"):
        assert set(a.keys()) == set(b.keys()), where
        for k in a.keys():
            _same(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    else:
        assert a == b, where


@pytest.mark.slow  # subprocess kill/resume runs: CI (VERONICA_SLOW=1)
def test_kills_in_every_stage_then_resume_equal_uninterrupted(reference_run, tmp_path):
    """SIGKILLed inside the first TO solve, the demonstrations' dump, the PL update, the dual
    update, a warm-started TO update, right after a policy update, the TO baseline solve and the
    evaluation (one kill per process, resumed each time): every resume redoes exactly the
    stage it lost (no optimisation step, solve or rollout of a saved stage again) and the run
    ends with the uninterrupted run's checkpoints, metrics, evaluation and report, bit for bit."""
    run_dir = tmp_path / "killed"
    log_path = tmp_path / "kills.json"
    kills = [
        # (stage:n-th call in that process, what the folder holds after the kill)
        ("to:1", {"initial": False, "chains": {}}),  # first TO solve, shared by the variants
        ("dumps:1", {"initial": False, "chains": {}}),  # demonstrations dumped, initial.pt not
        ("pl:1", {"chains": {"none": "1:policy_done"}}),
        ("dual:1", {"chains": {"none": "1:pl_done"}}),
        ("to:1", {"chains": {"none": "2:dual_done"}}),  # warm-started TO of iteration 2
        ("q_bc:1", {"chains": {"none": "2:to_done"}}),  # policy trained, its stage not saved
        # (iteration 2 is the last: it has no PL update, so this is stackelberg's first)
        ("pl:1", {"chains": {"none": "final", "stackelberg": "1:policy_done"}}),
        ("baseline:1", {"baseline": False, "chains": {"none": "final", "stackelberg": "final"}}),
        ("rollout:5", {"baseline": True, "evaluation": False, "report": False}),
    ]
    cmd = [sys.executable, str(ROOT / "tests" / "kill_resume_driver.py"), str(log_path)]
    cmd += [spec for spec, _ in kills]
    cmd += ["--", "train", str(RECIPE), "--run-dir", str(run_dir), *TINY, CONDITIONS]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop(KILL_AFTER_BATCHES_ENV, None)
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=env, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    log = json.loads(log_path.read_text())
    assert [e["spec"] for e in log] == [spec for spec, _ in kills] + [None], out.stderr[-3000:]
    for entry, (spec, want) in zip(log, kills, strict=False):
        assert entry["killed"], (spec, out.stderr[-3000:])
        got = {k: entry["after"][k] for k in want}
        if "chains" in want:
            got["chains"] = {v: s for v, s in got["chains"].items() if v in want["chains"]}
        assert got == want, spec
    assert log[-1]["exit"] == 0 and log[-1]["after"]["report"], out.stderr[-3000:]

    # Calls over all processes = an uninterrupted run's + the lost call of each kill (the
    # dump's kill also loses the first TO solve; an evaluation restarts from its first rollout).
    V, P, C, steps = len(VARIANTS), 2, 4, 4 * 4  # variants, ADMM iterations, conditions, steps
    # (the last ADMM iteration has no PL and dual updates)
    want = {"to": 1 + V * (P - 1), "pl": V * (P - 1), "dual": V * (P - 1), "q_bc": V * P}
    want["dumps"] = 1
    # rollouts: the baseline undisturbed, every variant in every condition, the baseline in
    # every condition but sensor noise (its feedback reads the true state)
    want.update(baseline=1, rollout=1 + V * C + (C - 1), optimisation_steps=V * P * steps)
    for spec, _ in kills:
        stage, n = spec.split(":")
        want[stage] += int(n) if stage == "rollout" else 1
    want["to"] += 1  # the kill in the dump
    total = {k: sum(e["calls"][k] for e in log) for k in want}
    assert total == want

    for name in ("initial.pt", "baseline.pt", *(f"{v}/final.pt" for v in VARIANTS)):
        _same(
            torch.load(reference_run / "checkpoints" / name, weights_only=False),
            torch.load(run_dir / "checkpoints" / name, weights_only=False),
            name,
        )
    _same(
        torch.load(reference_run / "evaluation.pt", weights_only=False),
        torch.load(run_dir / "evaluation.pt", weights_only=False),
        "evaluation.pt",
    )
    for name in ("metrics.jsonl", "report.json", "report.md"):
        assert (run_dir / name).read_text() == (reference_run / name).read_text(), name


@pytest.mark.slow  # subprocess kill/resume runs: CI (VERONICA_SLOW=1)
def test_multi_seed_run_killed_while_writing_a_seed_report_resumes_it(
    multi_seed_reference, tmp_path
):
    """Killed while seed 0's plots are written (its report.json already there): the resumed
    run completes seed 0's report and plots and ends with the uninterrupted run's files."""
    run, log_path = tmp_path / "killed", tmp_path / "kills.json"
    cmd = [sys.executable, str(ROOT / "tests" / "kill_resume_driver.py"), str(log_path)]
    cmd += ["plot_controls:1", "--", "train", str(RECIPE), "--run-dir", str(run)]
    cmd += [*TINY, CONDITIONS, *SEEDS]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop(KILL_AFTER_BATCHES_ENV, None)
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=env, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    log = json.loads(log_path.read_text())
    assert [(e["spec"], e["killed"]) for e in log] == [("plot_controls:1", True), (None, False)]
    assert log[-1]["exit"] == 0, out.stderr[-3000:]
    ref = multi_seed_reference
    for seed in ("seed0", "seed1"):
        pngs = sorted(q.name for q in (run / seed / "plots").glob("*.png"))
        assert pngs == sorted(q.name for q in (ref / seed / "plots").glob("*.png")), seed
        for name in ("report.json", "report.md", "metrics.jsonl"):
            assert (run / seed / name).read_text() == (ref / seed / name).read_text(), name
    for name in ("report.json", "report.md"):
        assert (run / name).read_text() == (ref / name).read_text(), name


def test_teacher_chunk_size_chunks_the_first_solve_with_the_same_result():
    from torchrl_veronica.config import load_config
    from torchrl_veronica.run import make_task, make_teacher

    over = ["task.name=kuka3_reach", "task.options={horizon: 20}", "teacher.warm_start=true"]
    cfg = load_config(None, over)
    task = make_task(cfg)
    initial = task.sample(7, generator=torch.Generator().manual_seed(1))
    whole, chunked = (
        make_teacher(cfg, task),
        make_teacher(load_config(None, [*over, "teacher.chunk_size=3"]), task),
    )
    assert (whole.chunk_size, chunked.chunk_size) == (None, 3)
    outs = []
    for teacher in (whole, chunked):
        teacher.reset(initial)
        outs.append(teacher.primal_to_update())
    torch.testing.assert_close(outs[1]["cost"], outs[0]["cost"], rtol=1e-4, atol=0)
    assert torch.equal(outs[1]["converged"], outs[0]["converged"])


def test_policies_in_model_script_matches_a_hand_rollout(reference_run):
    """``scripts/policies_in_model.py``: each variant's cost and task error from the run's
    held-out starts in the torch model equal a hand loop of ``task.dynamics.step`` with the
    clipped policy output and the cost of eq. TO written out (x̂ᵀQx̂ + uᵀRu, x̂_Tᵀ Q_f x̂_T with
    x̂ = x − x_goal and x_goal = (q_goal, 0): the arm at rest at its goal)."""
    import importlib.util

    from tensordict import TensorDict

    from torchrl_veronica import pipeline
    from torchrl_veronica.config import load_config
    from torchrl_veronica.run import make_task

    spec = importlib.util.spec_from_file_location(
        "policies_in_model", ROOT / "scripts" / "policies_in_model.py"
    )
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    got = script.model_rollouts(reference_run)
    cfg = load_config(reference_run / "config.yaml")
    task = make_task(cfg)
    ev = cfg.evaluation
    start = task.sample(ev.num_initial_conditions, generator=torch.Generator().manual_seed(ev.seed))
    assert sorted(got) == sorted(cfg.loss.variants)
    for variant, policy in pipeline.load_policies(reference_run, cfg, task).items():
        policy.eval()
        x, goal = start["state"], start["goal"]
        xg = torch.cat([goal, torch.zeros_like(goal)], -1)
        Q, R, Qf = (w.to(x) for w in (task.Q, task.R, task.Qf))
        cost = torch.zeros(x.shape[0], dtype=torch.float64)
        with torch.no_grad():
            for _ in range(task.horizon):
                obs = task.observation(x, goal)
                td = TensorDict({"observation": obs}, batch_size=[x.shape[0]])
                u = policy(td)["action"].to(x)
                u = torch.maximum(torch.minimum(u, task.control_high.to(x)), task.control_low.to(x))
                e = x - xg
                cost += torch.einsum("bi,ij,bj->b", e, Q, e).double()
                cost += torch.einsum("bi,ij,bj->b", u, R, u).double()
                x = task.dynamics.step(x, u)
            cost += torch.einsum("bi,ij,bj->b", x - xg, Qf, x - xg).double()
        assert got[variant]["cost_median"] == pytest.approx(float(cost.median()), rel=1e-4)
        assert got[variant]["cost_mean"] == pytest.approx(float(cost.mean()), rel=1e-4)
        err = float(task.task_error(x, goal).double().mean())
        assert got[variant]["task_error_mean"] == pytest.approx(err, rel=1e-4, abs=1e-9)
        assert "upright_percent" not in got[variant]  # the cart-pole has no upright test
        assert "reached_percent" not in got[variant]


def _script(name: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_admm_iterations_script_reproduces_the_kept_policys_evaluation(reference_run):
    """``scripts/admm_iterations.py``: one row per ADMM iteration; the row of the iteration the
    run kept has the PyBullet undisturbed costs of the run's own evaluation (``evaluation.pt``),
    and the rules pick by hand: Q_BC's minimum is ``best_iteration``."""
    script = _script("admm_iterations")
    table = script.iteration_table(reference_run)
    ev = torch.load(reference_run / "evaluation.pt", weights_only=False)
    assert sorted(table) == sorted(VARIANTS)
    for v in VARIANTS:
        final = torch.load(reference_run / "checkpoints" / v / "final.pt", weights_only=False)
        rows = table[v]["iterations"]
        assert [r["iteration"] for r in rows] == [1, 2]
        assert [r["q_bc"] for r in rows] == [h["q_bc"] for h in final["history"]]
        assert table[v]["selections"] == {"q_bc": final["best_iteration"], "last": 2}
        kept = rows[final["best_iteration"] - 1]
        cost = ev["rollouts"]["undisturbed"][v]["cost"]
        assert kept["pybullet_cost_median"] == pytest.approx(float(cost.median()), rel=1e-9)
        assert kept["pybullet_cost_mean"] == pytest.approx(float(cost.mean()), rel=1e-9)


def test_admm_iterations_selections_by_hand():
    script = _script("admm_iterations")
    hist = [
        {"iteration": 1, "q_bc": 3.0, "validation_cost_mean": 5.0},
        {"iteration": 2, "q_bc": 1.0, "validation_cost_mean": 2.0},
        {"iteration": 3, "q_bc": 2.0, "validation_cost_mean": 2.0},
        {"iteration": 4, "q_bc": 0.5, "validation_cost_mean": 1.0},
    ]
    assert script.selections(hist) == {
        "q_bc": 4,
        "last": 4,
        "validation@1": 1,
        "validation@2": 2,
        "validation@3": 2,
        "validation": 4,
    }
    assert script.selections([*hist[:2], {"iteration": 3, "q_bc": 0.1}]) == {"q_bc": 3, "last": 3}
