import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_veronica.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]


def test_missing_recipe(tmp_path, capsys):
    assert main(["train", str(tmp_path / "missing.yaml")]) == 2
    err = capsys.readouterr().err
    assert "recipe file not found" in err and "missing.yaml" in err


def test_unknown_key_and_variant(tmp_path, capsys):
    recipe = ROOT / "recipes" / "quick.yaml"
    assert main(["train", str(recipe), "learner.epohcs=3", "--run-dir", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "learner.epohcs" in err and "epochs" in err
    assert main(["train", str(recipe), "loss.variants=[none, sar]"]) == 2
    assert "loss.variants" in capsys.readouterr().err
    assert main(["train", str(recipe), "notanoverride"]) == 2
    assert "key=value" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_unknown_task(tmp_path, capsys):
    recipe = ROOT / "recipes" / "quick.yaml"
    assert main(["train", str(recipe), "task.name=moon_lander", "--run-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "moon_lander" in err and "cartpole_swingup" in err


def test_report_and_evaluate_need_a_run_folder(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "not a run folder" in capsys.readouterr().err
    assert main(["evaluate", str(tmp_path)]) == 2
    assert "not a run folder" in capsys.readouterr().err


def test_parser_shape():
    args = build_parser().parse_args(["train", "r.yaml", "a.b=1", "--resume", "--run-dir", "d"])
    assert (args.recipe, args.overrides, args.resume, args.run_dir) == (
        "r.yaml",
        ["a.b=1"],
        True,
        "d",
    )
    with pytest.raises(SystemExit):
        build_parser().parse_args([])


def test_console_entry_point_runs():
    out = subprocess.run(
        [sys.executable, "-m", "torchrl_veronica.cli", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0 and "train" in out.stdout


def test_malformed_recipe_is_one_error_line_with_exit_code_2(tmp_path, capsys):
    recipe = tmp_path / "broken.yaml"
    recipe.write_text("task:\n  name: kuka3_reach\nloss:\n  epsilon: [1, 2\nlearner: {}\n")
    assert main(["train", str(recipe), "--run-dir", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"veronica train: error: recipe {str(recipe)!r}, line 5, column 8: ")
    assert not (tmp_path / "r").exists()


def test_out_of_range_value_fails_before_the_teacher_solve(tmp_path, capsys):
    recipe = ROOT / "recipes" / "quick.yaml"
    run = tmp_path / "r"
    assert main(["train", str(recipe), "loss.epsilon=-1", "--run-dir", str(run)]) == 2
    err = capsys.readouterr().err
    assert err == "veronica train: error: loss.epsilon must be a finite number >= 0, got -1.0\n"
    assert not run.exists()  # nothing was solved or written


def test_train_share_from_reaches_run_recipe(monkeypatch):
    """``--share-from`` (repeatable) hands its folders to ``run_recipe(share_from=)``, whose
    stage adoption ``tests/test_sweep.py`` checks (the sweep shares stages the same way)."""
    import torchrl_veronica.pipeline as pipeline

    seen = {}
    monkeypatch.setattr(pipeline, "run_recipe", lambda recipe, **kw: seen.update(kw))
    recipe = str(ROOT / "recipes" / "quick.yaml")
    argv = ["train", recipe, "seed=1", "--share-from", "runs/a", "--share-from", "runs/b"]
    assert main(argv) == 0
    assert seen["share_from"] == ["runs/a", "runs/b"] and seen["overrides"] == ["seed=1"]
    assert main(["train", recipe]) == 0 and seen["share_from"] == []
