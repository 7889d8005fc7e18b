"""The ``device`` key: teacher (box-DDP), policy update and primal PL update on the chosen
device, the evaluation in PyBullet on the CPU, run-folder files on the CPU. CPU tests here;
the CUDA ones skip without a GPU (``scripts/gpu_check.sh`` runs them where one is lent)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from torchrl_veronica._utils import load_checkpoint, resolve_device
from torchrl_veronica.config import load_config
from torchrl_veronica.pipeline import run_recipe
from torchrl_veronica.teacher import ADMMTeacher
from torchrl_veronica.training import PolicyLearner

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "quick.yaml"
TINY = [
    "task.options={horizon: 15, position_weight: 100.0}",
    "task.num_initial_conditions=4",
    "teacher.max_iterations=3",
    "teacher.drop_unconverged=false",
    "loss.variants=[none, stackelberg]",
    "learner.epochs=3",
    "learner.batch_size=16",
    "learner.progress=false",
    "learner.logger=none",
    "admm.max_iterations=2",
    "admm.patience=5",
    "evaluation.num_initial_conditions=3",
    "evaluation.conditions=[undisturbed]",
]
CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
NO_CUDA = pytest.mark.skipif(torch.cuda.is_available(), reason="torch sees a GPU here")


def test_resolution_and_named_errors():
    assert resolve_device("cpu") == torch.device("cpu")
    want = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device("auto") == torch.device(want)
    with pytest.raises(ValueError, match=r"device must be 'auto', 'cpu', 'cuda' or 'cuda:<k>'"):
        load_config(overrides=["device=gpu"])
    assert load_config().device == "cpu" and load_config(overrides=["device=cuda:1"]).device
    with pytest.raises(ValueError, match=r"device='cuda:99' but torch .* sees"):
        resolve_device("cuda:99")


@NO_CUDA
def test_cuda_refused_without_a_gpu_before_the_run_folder(tmp_path):
    with pytest.raises(ValueError, match=r"device='cuda' but torch .* sees no CUDA GPU"):
        resolve_device("cuda")
    with pytest.raises(ValueError, match="sees no CUDA GPU"):
        run_recipe(RECIPE, overrides=[*TINY, "device=cuda"], run_dir=tmp_path / "run")
    assert not (tmp_path / "run").exists()


def _spy(monkeypatch, seen):
    """Record the device of every stage's tensors: the teacher's solves, the policy and its
    minibatches in the policy update, the policy in the PL update."""
    fit, pl, to = (
        PolicyLearner.fit,
        ADMMTeacher.primal_pl_update,
        ADMMTeacher.primal_to_update,
    )

    def spy_fit(self, buffer, **kw):
        seen.add(("policy update", next(self.policy.parameters()).device.type))
        seen.add(("minibatch", next(iter(buffer.epoch())).device.type))
        return fit(self, buffer, **kw)

    def spy_pl(self, policy, *a, **kw):
        seen.add(("primal PL", next(policy.parameters()).device.type))
        return pl(self, policy, *a, **kw)

    def spy_to(self, *a, **kw):
        out = to(self, *a, **kw)
        seen.add(("teacher", out.get("action").device.type))
        return out

    monkeypatch.setattr(PolicyLearner, "fit", spy_fit)
    monkeypatch.setattr(ADMMTeacher, "primal_pl_update", spy_pl)
    monkeypatch.setattr(ADMMTeacher, "primal_to_update", spy_to)


def _run(tmp_path, name, monkeypatch, *extra):
    seen: set = set()
    with monkeypatch.context() as m:
        _spy(m, seen)
        report = run_recipe(RECIPE, overrides=[*TINY, *extra], run_dir=tmp_path / name)
    return seen, report


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=CUDA)])
def test_every_stage_runs_on_the_device_and_files_load_on_the_cpu(tmp_path, monkeypatch, device):
    seen, _ = _run(tmp_path, device, monkeypatch, f"device={device}")
    stages = {"teacher", "policy update", "minibatch", "primal PL"}
    assert {s for s, _ in seen} == stages
    assert {d for _, d in seen} == {device}, seen
    for path in (tmp_path / device / "checkpoints").rglob("*.pt"):
        state = load_checkpoint(path)  # map nothing: every tensor was saved on the CPU
        tensors = [state] if isinstance(state, torch.Tensor) else []
        stack = [state]
        while stack:
            x = stack.pop()
            if isinstance(x, dict):
                stack.extend(x.values())
            elif isinstance(x, (list, tuple)):
                stack.extend(x)
            elif isinstance(x, torch.Tensor):
                tensors.append(x)
            elif hasattr(x, "values") and hasattr(x, "batch_size"):
                tensors.extend(x.values(include_nested=True, leaves_only=True))
        assert all(t.device.type == "cpu" for t in tensors), path


@pytest.mark.slow
def test_explicit_cpu_equals_the_default(tmp_path, monkeypatch):
    _, default = _run(tmp_path, "default", monkeypatch)
    _, cpu = _run(tmp_path, "cpu", monkeypatch, "device=cpu")
    assert json.dumps(default["results"], sort_keys=True) == json.dumps(
        cpu["results"], sort_keys=True
    )


@CUDA
def test_cuda_report_equals_the_cpu_report_to_round_off(tmp_path, monkeypatch):
    """float64 throughout: the none variant (no random perturbations, whose draws differ on the
    GPU's generator) gives the CPU's task errors to round-off."""
    extra = ["loss.variants=[none]"]
    _, cpu = _run(tmp_path, "cpu", monkeypatch, *extra)
    _, gpu = _run(tmp_path, "cuda", monkeypatch, *extra, "device=cuda")
    a = cpu["results"]["undisturbed"]["none"]["task_error"]["median"]
    b = gpu["results"]["undisturbed"]["none"]["task_error"]["median"]
    assert b == pytest.approx(a, rel=1e-6, abs=1e-9)
