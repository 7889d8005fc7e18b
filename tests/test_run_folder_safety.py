"""Run folders that are safe and honest to share and resume: no file runs code when read, a
corrupt or stale checkpoint is a named error, filesystem failures are one line (issue 25)."""

import builtins
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from torchrl_veronica._utils import (
    CorruptCheckpointError,
    UnsafeCheckpointError,
    atomic_torch_save,
    load_checkpoint,
)
from torchrl_veronica.cli import main
from torchrl_veronica.pipeline import report_run

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "quick.yaml"
# two variants, 4 problems x 15 steps, 2 epochs x 2 ADMM iterations: a few seconds
TINY = [
    "task.options={horizon: 15}",
    "task.num_initial_conditions=4",
    "teacher.max_iterations=2",
    "teacher.drop_unconverged=false",
    "loss.variants=[none, stackelberg]",
    "learner.epochs=2",
    "learner.batch_size=16",
    "learner.progress=false",
    "admm.max_iterations=2",
    "admm.patience=5",
    "evaluation.num_initial_conditions=4",
    "evaluation.conditions=[undisturbed]",
]


def _train(run_dir, *extra):
    cmd = [sys.executable, "-m", "torchrl_veronica.cli", "train", str(RECIPE)]
    cmd += ["--run-dir", str(run_dir), "--no-progress", *TINY, *extra]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("VERONICA_KILL_AFTER_BATCHES", None)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("safety") / "run"
    out = _train(run_dir)
    assert out.returncode == 0, out.stderr[-3000:]
    return run_dir


@pytest.fixture
def run_copy(finished_run, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(finished_run, dst)
    return dst


class _WritesAFile:
    """Unpickling this calls ``builtins.open(path, "w")``: it creates ``path``."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (builtins.open, (self.path, "w"))


class _RunsAShellCommand:
    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (os.system, (f"touch {self.path}",))


def test_every_file_of_a_finished_run_loads_with_weights_only(finished_run):
    import tensordict  # noqa: F401  (its safe globals, as load_checkpoint has them)

    files = sorted(finished_run.rglob("*.pt"))
    names = {str(p.relative_to(finished_run)) for p in files}
    assert {"evaluation.pt", "checkpoints/initial.pt", "checkpoints/baseline.pt"} <= names
    assert {"checkpoints/none/final.pt", "checkpoints/stackelberg/learner.pt"} <= names
    for p in files:
        torch.load(p, weights_only=True)  # raises on anything but tensors and plain data


@pytest.mark.parametrize(
    "name", ["evaluation.pt", "checkpoints/none/final.pt", "checkpoints/initial.pt"]
)
@pytest.mark.parametrize("payload", [_WritesAFile, _RunsAShellCommand])
def test_a_crafted_pickle_in_a_run_folder_is_refused_and_runs_nothing(
    run_copy, tmp_path, capsys, name, payload
):
    marker = tmp_path / "payload_ran"
    target = run_copy / name
    real = load_checkpoint(target)
    real["history" if "history" in real else "rollouts"] = payload(marker)
    torch.save(real, target)  # what an attacker would share: a real file plus the payload
    with pytest.raises(UnsafeCheckpointError, match="could run code") as err:
        report_run(run_copy)
    assert str(target) in str(err.value)
    assert main(["report", str(run_copy)]) == 2
    out = capsys.readouterr().err
    assert str(target) in out and "could run code" in out and "Traceback" not in out
    assert len(out.strip().splitlines()) == 1
    assert not marker.exists()


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
@pytest.mark.parametrize("payload", [_WritesAFile, _RunsAShellCommand])
def test_a_raw_pickle_is_refused_and_runs_nothing(tmp_path, payload):
    marker, path = tmp_path / "payload_ran", tmp_path / "evaluation.pt"
    with open(path, "wb") as f:
        pickle.dump({"rollouts": payload(marker)}, f)
    with pytest.raises(UnsafeCheckpointError, match=str(path)):
        load_checkpoint(path)
    assert not marker.exists()
    with open(path, "rb") as f:  # the payload is live: an unrestricted unpickler runs it
        pickle.load(f)
    assert marker.exists()


def test_saving_converts_numpy_and_refuses_what_would_not_load(tmp_path):
    from tensordict import TensorDict

    path = tmp_path / "x.pt"
    td = TensorDict({"a": torch.arange(3), "b": {"c": torch.ones(3, 2)}}, batch_size=[3])
    atomic_torch_save({"arr": np.arange(4.0), "n": np.int64(7), "td": td, 2: (1, None)}, path)
    back = torch.load(path, weights_only=True)
    assert torch.equal(back["arr"], torch.arange(4.0, dtype=torch.float64))
    assert type(back["n"]) is int and back["n"] == 7 and back[2] == (1, None)
    assert back["td"].batch_size == (3,) and torch.equal(back["td"]["b", "c"], torch.ones(3, 2))
    with pytest.raises(TypeError, match=r"\['chain'\]\['bad'\].*Path"):
        atomic_torch_save({"chain": {"bad": tmp_path}}, tmp_path / "y.pt")
    assert not (tmp_path / "y.pt").exists()


def _edit_config(run_dir, section, key, value):
    import yaml

    path = run_dir / "config.yaml"
    cfg = yaml.safe_load(path.read_text())
    cfg[section][key] = value
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))


@pytest.mark.parametrize(
    ("section", "key", "old", "new", "stale"),
    [
        ("task", "num_initial_conditions", 4, 8, "checkpoints/initial.pt"),
        ("learner", "epochs", 2, 3, "checkpoints/none/final.pt"),
        ("evaluation", "sensor_noise_zeta", None, 0.125, "evaluation.pt"),
    ],
)
def test_resume_refuses_a_checkpoint_of_other_settings(run_copy, section, key, old, new, stale):
    """config.yaml edited, then resumed with the matching override: the first checkpoint whose
    stage reads the key is refused, naming it, the key and both values."""
    from torchrl_veronica._utils import StaleCheckpointError
    from torchrl_veronica.config import load_config
    from torchrl_veronica.pipeline import run_recipe

    old = getattr(getattr(load_config(run_copy / "config.yaml"), section), key)
    _edit_config(run_copy, section, key, new)
    before = {p: p.stat().st_mtime_ns for p in run_copy.rglob("*.pt")}
    over = [*TINY, f"{section}.{key}={new}"]
    with pytest.raises(StaleCheckpointError) as err:
        run_recipe(RECIPE, run_dir=run_copy, resume=True, overrides=over)
    msg = str(err.value)
    assert str(run_copy / stale) in msg and f"{section}.{key}={old!r}" in msg
    assert f"{section}.{key}={new!r}" in msg and "--run-dir" in msg
    out = _train(run_copy, "--resume", f"{section}.{key}={new}")
    assert out.returncode == 2, out.stderr[-3000:]
    assert str(run_copy / stale) in out.stderr and "Traceback" not in out.stderr
    assert {p: p.stat().st_mtime_ns for p in run_copy.rglob("*.pt")} == before  # nothing redone


def test_resume_accepts_a_checkpoint_without_settings_with_a_warning(run_copy):
    """Runs from before checkpoints recorded their settings resume as before."""
    from torchrl_veronica.pipeline import run_recipe

    path = run_copy / "checkpoints" / "initial.pt"
    state = load_checkpoint(path)
    assert state.pop("settings")["task"]["num_initial_conditions"] == 4
    atomic_torch_save(state, path)
    want = (run_copy / "report.json").read_text()
    with pytest.warns(UserWarning, match="initial.pt.*records no settings"):
        run_recipe(RECIPE, run_dir=run_copy, resume=True, overrides=TINY)
    assert (run_copy / "report.json").read_text() == want


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if x.strip() and not x.startswith("[veronica")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize("where", ["under", "at"])
def test_run_dir_under_or_at_a_file_is_one_named_error(tmp_path, capsys, where):
    file = tmp_path / "notes.txt"
    file.write_text("not a folder")
    run_dir = file / "run" if where == "under" else file
    assert main(["train", str(RECIPE), "--run-dir", str(run_dir), *TINY]) == 2
    line = _one_error_line(capsys)
    assert str(run_dir) in line and "--run-dir" in line
    assert file.read_text() == "not a folder"


@pytest.mark.parametrize(
    ("code", "words"),
    [(13, "no permission"), (30, "read-only file system")],  # EACCES, EROFS
)
def test_run_dir_refused_by_the_filesystem_is_one_named_error(tmp_path, capsys, code, words):
    """(As root a chmod does not refuse anything: the refusal is simulated.)"""
    run_dir = tmp_path / "runs" / "r"
    real = Path.mkdir

    def refuse(self, *args, **kwargs):
        if self == run_dir:
            raise OSError(code, os.strerror(code), str(self))
        return real(self, *args, **kwargs)

    mp = pytest.MonkeyPatch()
    mp.setattr(Path, "mkdir", refuse)
    try:
        assert main(["train", str(RECIPE), "--run-dir", str(run_dir), *TINY]) == 2
    finally:
        mp.undo()
    line = _one_error_line(capsys)
    assert str(run_dir) in line and words in line


def test_writing_into_a_read_only_run_folder_is_one_named_error(run_copy, capsys, monkeypatch):
    import tempfile

    def refuse(*args, dir=None, **kwargs):
        raise OSError(30, "Read-only file system", str(Path(dir) / ".x.tmp"))

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    assert main(["report", str(run_copy)]) == 2
    line = _one_error_line(capsys)
    assert str(run_copy) in line and "read-only file system" in line and ".tmp" not in line


@pytest.mark.parametrize(
    ("name", "command"),
    [
        ("checkpoints/initial.pt", "resume"),
        ("checkpoints/stackelberg/final.pt", "resume"),
        ("evaluation.pt", "report"),
    ],
)
def test_a_truncated_checkpoint_is_one_named_error(run_copy, capsys, name, command):
    path = run_copy / name
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorruptCheckpointError, match="truncated or corrupt"):
        load_checkpoint(path)
    if command == "resume":
        args = ["train", str(RECIPE), "--run-dir", str(run_copy), "--resume", *TINY]
    else:
        args = ["report", str(run_copy)]
    assert main(args) == 2
    line = _one_error_line(capsys)
    assert str(path) in line and "truncated or corrupt" in line and "delete" in line
    path.unlink()  # the remedy the message gives works
    if command == "resume":
        assert main(args) == 0
    else:
        assert main(["evaluate", str(run_copy), "--no-progress"]) == 0
    assert load_checkpoint(path) is not None


def test_a_second_process_on_a_run_folder_is_refused_while_the_first_runs(run_copy, capsys):
    from torchrl_veronica._utils import LOCK_FILE, RunFolderLockedError, run_folder_lock

    args = ["train", str(RECIPE), "--run-dir", str(run_copy), "--resume", *TINY]
    before = {p: p.stat().st_mtime_ns for p in run_copy.rglob("*") if p.is_file()}
    with run_folder_lock(run_copy):  # what a running `veronica train` holds
        assert main(args) == 2
        line = _one_error_line(capsys)
        assert str(run_copy) in line and "in use by another veronica process" in line
        out = _train(run_copy, "--resume")  # another process: the kernel refuses it too
        assert out.returncode == 2 and "in use" in out.stderr, out.stderr[-2000:]
        with pytest.raises(RunFolderLockedError):
            with run_folder_lock(run_copy):
                pass
    after = {p: p.stat().st_mtime_ns for p in run_copy.rglob("*") if p.is_file()}
    assert after == {**before, run_copy / LOCK_FILE: after[run_copy / LOCK_FILE]}
    assert main(args) == 0  # released: the resume runs


@pytest.mark.parametrize("text", ["", "# only a comment\n"])
def test_an_empty_recipe_is_refused(tmp_path, capsys, text):
    recipe = tmp_path / "empty.yaml"
    recipe.write_text(text)
    assert main(["train", str(recipe), "--run-dir", str(tmp_path / "run")]) == 2
    line = _one_error_line(capsys)
    assert str(recipe) in line and "is empty" in line
    assert not (tmp_path / "run").exists()
