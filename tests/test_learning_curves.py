"""scripts/learning_curves.py: a tiny run writes consistent JSON, PNG and policies; bad sizes."""

import importlib.util
import json
import math
from pathlib import Path

import pytest
import torch

from torchrl_veronica.config import load_config
from torchrl_veronica.pipeline import build_policy, q_bc
from torchrl_veronica.run import make_task

ROOT = Path(__file__).resolve().parents[1]
RECIPE = str(ROOT / "recipes" / "quick.yaml")
TINY = ["task.options={horizon: 10, position_weight: 100.0}", "teacher.max_iterations=20"]


def _script():
    spec = importlib.util.spec_from_file_location(
        "learning_curves", ROOT / "scripts" / "learning_curves.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def lc():
    return _script()


@pytest.fixture(scope="module")
def tiny_run(lc, tmp_path_factory):
    out = tmp_path_factory.mktemp("lc")
    argv = [RECIPE, "--out", str(out), "--sizes", "4,8", "--validation", "4", "--epochs", "2"]
    assert lc.main([*argv, "--pool", "16", *TINY]) == 0
    return out


def test_json_structure_and_values(tiny_run):
    data = json.loads((tiny_run / "learning_curves.json").read_text())
    assert data["sizes"] == [4, 8] and data["epochs"] == 2 and data["variants"] == ["none"]
    assert data["train_trajectories"] + data["unconverged"]["train"] == 16
    assert data["heldout_trajectories"] + data["unconverged"]["heldout"] == 4
    for n in ("4", "8"):
        r = data["results"]["none"][n]
        assert len(r["train_q_bc"]) == len(r["heldout_q_bc"]) == 2
        values = [*r["train_q_bc"], *r["heldout_q_bc"], r["final_train_q_bc"]]
        assert all(math.isfinite(v) and v > 0 for v in [*values, r["final_heldout_q_bc"]])
        assert r["samples"] == int(n) * data["horizon"]
        assert r["wall_s"] >= 0 and r["eval_wall_s"] >= 0
    assert (tiny_run / "learning_curves.png").stat().st_size > 1000


def test_saved_policies_reproduce_final_q_bc(tiny_run):
    data = json.loads((tiny_run / "learning_curves.json").read_text())
    saved = torch.load(tiny_run / "learning_curves.pt", weights_only=False)
    cfg = load_config(RECIPE, TINY)
    task = make_task(cfg)
    for n in ("4", "8"):
        policy = build_policy(cfg, task)
        policy.load_state_dict(saved["policies"]["none"][n])
        r = data["results"]["none"][n]
        heldout = q_bc(policy, saved["heldout"])
        train = q_bc(policy, saved["train"][: int(n)])
        assert heldout == pytest.approx(r["final_heldout_q_bc"], rel=1e-9)
        assert train == pytest.approx(r["final_train_q_bc"], rel=1e-9)


@pytest.mark.parametrize(
    "sizes, match", [("0,4", "positive"), ("4,-2", "positive"), ("4,x", "integers")]
)
def test_bad_sizes_are_argparse_errors(lc, tmp_path, capsys, sizes, match):
    with pytest.raises(SystemExit) as err:
        lc.main([RECIPE, "--out", str(tmp_path), "--sizes", sizes, *TINY])
    assert err.value.code == 2
    assert match in capsys.readouterr().err


def test_sizes_larger_than_converged_pool(lc, tmp_path, capsys):
    one = [*TINY, "teacher.max_iterations=1"]  # --pool 8 solves stopped after 1 DDP iteration
    with pytest.raises(SystemExit) as err:
        lc.main([RECIPE, "--out", str(tmp_path), "--sizes", "4,8", "--validation", "2", *one])
    assert err.value.code == 2
    assert "larger than the" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        lc.main([RECIPE, "--out", str(tmp_path), "--sizes", "4,8", "--pool", "6", *TINY])
    assert "smaller than the largest size" in capsys.readouterr().err
    assert not (tmp_path / "learning_curves.json").exists()
