"""Reliability (issue 25, item 6): bad inputs replayed as tests, each one named line (exit 2,
no traceback), and SIGKILLs at seeded random points in every stage, each resumed to a
``report.json`` byte-identical to an uninterrupted run's.

The run-folder cases (crafted pickles, truncated or stale checkpoints, a second process, a full
disk, orphan temporary files, file modes) are in ``tests/test_run_folder_safety.py``.
"""

import dataclasses
import json
import os
import random
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from tiny_recipe import tiny_overrides

from torchrl_veronica.cli import main

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "quick.yaml"
# two variants, 4 problems x 15 steps, 2 epochs x 2 ADMM iterations, two conditions: seconds
TINY = tiny_overrides(
    {"learner.epochs": "2", "evaluation.conditions": "[undisturbed, model_mismatch]"}
)


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if x.strip() and not x.startswith("[veronica")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture
def files(tmp_path):
    (tmp_path / "syntax.yaml").write_text("task:\n  name: kuka3_reach\n   horizon: 3\n")
    (tmp_path / "list.yaml").write_text("- a\n- b\n")
    (tmp_path / "notes.txt").write_text("not a run")
    (tmp_path / "empty_dir").mkdir()
    return tmp_path


#: (case, argv with T = the temporary folder, words the one error line must hold)
BAD_INPUTS = [
    ("missing recipe", ["train", "T/nope.yaml"], ["recipe file not found", "T/nope.yaml"]),
    ("YAML syntax", ["train", "T/syntax.yaml"], ["line 3, column 11", "invalid YAML"]),
    ("recipe not a mapping", ["train", "T/list.yaml"], ["must be a YAML mapping", "list"]),
    ("unknown key", ["train", "R", "learner.epoch=3"], ["'learner.epoch'", "'epochs'"]),
    ("unknown section", ["train", "R", "lerner.epochs=3"], ["'lerner'", "'learner'"]),
    ("override syntax", ["train", "R", "learner.epochs"], ["section.key=value"]),
    ("zero epochs", ["train", "R", "learner.epochs=0"], ["learner.epochs must be >= 1"]),
    ("epochs a word", ["train", "R", "learner.epochs=many"], ["must be an int", "'many'"]),
    ("negative N", ["train", "R", "task.num_initial_conditions=-4"], ["must be >= 1", "-4"]),
    ("unknown task", ["train", "R", "task.name=moon_lander"], ["task.name", "'moon_lander'"]),
    ("bad horizon", ["train", "R", "task.options={horizon: -3}"], ["horizon", "-3"]),
    ("unknown variant", ["train", "R", "loss.variants=[bogus]"], ["loss.variants[0]", "bogus"]),
    ("unknown condition", ["train", "R", "evaluation.conditions=[windy]"], ["windy"]),
    (
        "mass offset -100 kg",
        ["train", "R", "evaluation.mass_offset=-100"],
        ["evaluation.mass_offset=-100", "'lbr_iiwa_link_7' (0.3 kg -> -99.7 kg)", "> -0.3 kg"],
    ),
    ("mass offset NaN", ["train", "R", "evaluation.mass_offset=nan"], ["mass_offset", "nan"]),
    ("mass floor 0", ["train", "R", "evaluation.mass_floor=0"], ["mass_floor", "> 0"]),
    ("negative noise", ["train", "R", "evaluation.sensor_noise_zeta=-1"], [">= 0", "-1.0"]),
    ("plot index", ["train", "R", "evaluation.plot_index=1000"], ["plot_index", "1000"]),
    ("batch 0", ["train", "R", "learner.batch_size=0"], ["learner.batch_size must be >= 1"]),
    ("seed twice", ["train", "R", "seeds=[1, 1]"], ["seeds lists [1] more than once"]),
    ("absent GPU", ["train", "R", "device=cuda:7"], ["device='cuda:7'", "device=cpu"]),
    ("resume nothing", ["train", "R", "--resume"], ["cannot resume", "config.yaml"]),
    ("report no run", ["report", "T/empty_dir"], ["is not a run folder", "T/empty_dir"]),
    ("report a file", ["report", "T/notes.txt"], ["is not a run folder", "T/notes.txt"]),
    ("evaluate no run", ["evaluate", "T/missing"], ["is not a run folder", "T/missing"]),
    ("render no run", ["render", "T/empty_dir"], ["is not a run folder"]),
    ("compare no run", ["report", "--compare", "T/missing", "T/empty_dir"], ["T/missing"]),
]


@pytest.mark.parametrize(("case", "argv", "words"), BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
def test_a_bad_input_is_one_named_line_and_touches_nothing(files, capsys, case, argv, words):
    def fill(a):
        return str(RECIPE) if a == "R" else a.replace("T/", f"{files}/")

    args = [fill(a) for a in argv]
    if args[0] == "train":
        args[2:2] = ["--run-dir", str(files / "run")]
    before = sorted(files.rglob("*"))
    assert main(args) == 2, case
    line = _one_error_line(capsys)
    assert line.startswith(f"veronica {args[0]}: error: ")
    for w in words:
        assert fill(w) in line, (case, line)
    assert sorted(files.rglob("*")) == before  # no run folder begun, nothing written


def _urdf_masses(path) -> dict[str, float]:
    """The links with mass, read from the URDF itself (the reference the tests compare with)."""
    out = {}
    for link in ET.parse(path).getroot().findall("link"):
        mass = link.find("inertial/mass")
        if mass is not None and float(mass.get("value")) > 0:
            out[link.get("name")] = float(mass.get("value"))
    return out


#: The links each recipe's ``evaluation.mass_offset`` would leave at or below 0 kg, by hand
#: from the URDFs (hopper.urdf: foot 0.2 kg; pybullet_data's panda.urdf: panda_link7 0.2 kg,
#: each finger 0.1 kg; the iiwa's lightest link 0.3 kg, the cart-pole's pole 0.1 kg against
#: -0.05 kg); those recipes set ``evaluation.mass_floor: 0.001``.
MASSLESS = {
    "hopper.yaml": {"foot": 0.2},
    "custom_arm.yaml": {"panda_link7": 0.2, "panda_leftfinger": 0.1, "panda_rightfinger": 0.1},
}


@pytest.mark.parametrize("recipe", sorted(p.name for p in (ROOT / "recipes").glob("*.yaml")))
def test_every_recipe_keeps_every_link_massive_or_floors_it_explicitly(recipe):
    from torchrl_veronica.collectors import model_mismatch_masses
    from torchrl_veronica.config import load_config
    from torchrl_veronica.run import make_task

    cfg = load_config(ROOT / "recipes" / recipe)
    ev = cfg.evaluation
    task = make_task(cfg)
    urdf = _urdf_masses(task.bullet.model.urdf_path)
    massless = {k: m for k, m in urdf.items() if m + ev.mass_offset <= 0}
    assert massless == MASSLESS.get(recipe, {})
    assert ev.mass_floor == (0.001 if massless else None)
    masses = model_mismatch_masses(task, ev)
    want = {k: (m, max(m + ev.mass_offset, ev.mass_floor or 0.0)) for k, m in urdf.items()}
    assert masses.keys() == want.keys()
    for k, (m, new) in masses.items():
        assert m == want[k][0] and new == pytest.approx(want[k][1], abs=1e-12), k
    if massless:  # without the floor: refused, naming every such link and the allowed range
        lightest = min(urdf.values())
        with pytest.raises(ValueError, match=rf"must be > {-lightest:g} kg") as err:
            model_mismatch_masses(task, dataclasses.replace(ev, mass_floor=None))
        for k, m in massless.items():
            assert f"'{k}' ({m:g} kg -> {m + ev.mass_offset:+g} kg)" in str(err.value)


def test_the_report_states_the_mass_floor_and_the_links_it_floors():
    from torchrl_veronica.config import load_config
    from torchrl_veronica.pipeline import report_settings

    hopper = report_settings(load_config(ROOT / "recipes" / "hopper.yaml"))["disturbances"]
    assert hopper.endswith(
        "model mismatch -0.25 kg per link, floored at 0.001 kg "
        "(evaluation.mass_floor: foot 0.2 → 0.001 kg)"
    )
    quick = report_settings(load_config(RECIPE))["disturbances"]
    assert quick.endswith("model mismatch -0.25 kg per link")


# ---------------------------------------------------------------- fault injection

#: What the kill points follow besides tests/kill_resume_driver.py's stages: an optimisation
#: step, a ``torch.save`` (inside an atomic write: its temporary file is left behind), and the
#: report's plots and files.
_RUNNER = """
import json, sys
sys.path.insert(0, {tests!r})
import torch
import kill_resume_driver as k
import torchrl_veronica.evaluation as evaluation
import torchrl_veronica.evaluation.plots as plots
import torchrl_veronica.training.learner as learner
k.STAGES.update(
    batch=(learner, "maybe_kill"),
    torch_save=(torch, "save"),
    plot_cost_percentiles=(plots, "plot_cost_percentiles"),
    plot_qbc=(plots, "plot_qbc"),
    write_report=(evaluation, "write_report"),
)
for argv in json.load(open(sys.argv[1])):
    k.main(argv)
"""

#: The stages a kill is drawn in, each with the stage calls that fall in it.
CATEGORIES = {
    "first solve": ["to:1", "dumps:1"],
    "training": ["batch", "q_bc", "to"],  # optimisation steps, a policy update, a TO update
    "PL": ["pl"],
    "dual": ["dual"],
    "evaluation": ["baseline", "rollout"],
    "report": ["plot_cost_percentiles:1", "plot_controls:1", "plot_qbc:1", "write_report:1"],
    "atomic write": ["torch_save"],
}


def _run_plan(tmp_path, name, plan):
    runner, plan_path = tmp_path / "runner.py", tmp_path / f"{name}.json"
    runner.write_text(_RUNNER.format(tests=str(ROOT / "tests")))
    plan_path.write_text(json.dumps(plan))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("VERONICA_KILL_AFTER_BATCHES", None)
    cmd = [sys.executable, str(runner), str(plan_path)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=3000, env=env, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    return out


def _draw_kill_points(calls: dict, rng: random.Random) -> list[list[str]]:
    """Two kills per stage: its first kind of call and a random other one (or two draws of its
    only kind), each ``kind:n`` with ``n`` drawn among the calls an uninterrupted run makes (a
    training TO update: from the second ``to``, the first is the first solve). After a kill in
    the first solve nothing is saved, so the resumed run makes every call again: a second
    kill, drawn in a random later stage, kills the resumed run too."""

    def spec_of(kind):
        if ":" in kind:
            return kind
        return f"{kind}:{rng.randint(2 if kind == 'to' else 1, calls[kind])}"

    later = [c for c in CATEGORIES if c != "first solve"]
    scenarios = []
    for category, kinds in CATEGORIES.items():
        chosen = [kinds[0], rng.choice(kinds[1:])] if len(kinds) > 1 else kinds * 2
        picks = []
        for kind in chosen:
            spec = spec_of(kind)
            while spec in picks:  # one kind drawn twice: two different calls of it
                spec = spec_of(kind)
            picks.append(spec)
        for spec in picks:
            chain = [spec]
            if category == "first solve":
                chain.append(spec_of(rng.choice(CATEGORIES[rng.choice(later)])))
            scenarios.append(chain)
    return scenarios


@pytest.mark.slow
def test_sigkills_at_random_points_of_every_stage_resume_to_the_same_report(tmp_path):
    """SIGKILL after a seeded random call of every stage (first solve, optimisation steps,
    policy and TO updates, PL, dual, TO baseline, rollouts, plots and report files, and inside
    atomic writes), ``--resume`` until done: every resumed report.json equals the
    uninterrupted run's byte for byte, and no temporary file is left."""
    train = ["train", str(RECIPE), "--no-progress", *TINY]
    ref_dir, ref_log = tmp_path / "reference", tmp_path / "reference.log.json"
    _run_plan(tmp_path, "reference", [[str(ref_log), "--", *train, "--run-dir", str(ref_dir)]])
    (ref,) = json.loads(ref_log.read_text())
    assert ref["exit"] == 0 and not ref["killed"]
    calls = ref["calls"]
    # 2 variants x 2 ADMM iterations x 2 epochs x 4 batches; the last iteration has no PL/dual
    assert (calls["batch"], calls["q_bc"], calls["to"], calls["pl"], calls["dual"]) == (
        32,
        4,
        3,
        2,
        2,
    )
    # the baseline undisturbed, 2 variants x 2 conditions, the baseline under both conditions
    assert (calls["baseline"], calls["rollout"]) == (1, 1 + 2 * 2 + 2)
    want = (ref_dir / "report.json").read_bytes()

    scenarios = _draw_kill_points(calls, random.Random(25))
    assert sum(len(s) for s in scenarios) >= 10
    plan = [
        [
            str(tmp_path / f"s{i}.log.json"),
            *specs,
            "--",
            *train,
            "--run-dir",
            str(tmp_path / f"s{i}"),
        ]
        for i, specs in enumerate(scenarios)
    ]
    out = _run_plan(tmp_path, "kills", plan)
    for i, specs in enumerate(scenarios):
        log = json.loads((tmp_path / f"s{i}.log.json").read_text())
        assert [e["spec"] for e in log] == [*specs, None], (specs, out.stderr[-3000:])
        assert all(e["killed"] for e in log[:-1]) and log[-1]["exit"] == 0, specs
        run = tmp_path / f"s{i}"
        assert (run / "report.json").read_bytes() == want, specs
        assert [p for p in run.rglob("*") if ".tmp" in p.name or ".old-" in p.name] == [], specs
    if any(s.startswith("torch_save") for chain in scenarios for s in chain):
        assert "removed what an interrupted run left half-written" in out.stderr
    print("kill points:", scenarios)
