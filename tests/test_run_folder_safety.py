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
from tiny_recipe import tiny_overrides, train_in_process, umask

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
TINY = tiny_overrides({"learner.epochs": "2", "evaluation.conditions": "[undisturbed]"})


#: the umask the module's finished run is trained under (not the usual 022: the file modes
#: must follow the umask, not be fixed)
RUN_UMASK = 0o027


def _train(run_dir, *extra):
    """`veronica train` in a process of its own."""
    cmd = [sys.executable, "-m", "torchrl_veronica.cli", "train", str(RECIPE)]
    cmd += ["--run-dir", str(run_dir), "--no-progress", *TINY, *extra]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("VERONICA_KILL_AFTER_BATCHES", None)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """`veronica train` under :data:`RUN_UMASK`, in this process (imported under another
    umask: a mode fixed at import time would show)."""
    run_dir = tmp_path_factory.mktemp("safety") / "run"
    with umask(RUN_UMASK):
        train_in_process(run_dir, RECIPE, TINY)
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
def test_resume_refuses_a_checkpoint_of_other_settings(
    run_copy, capsys, section, key, old, new, stale
):
    """config.yaml edited, then resumed with the matching override: the first checkpoint whose
    stage reads the key is refused, naming it, the key and both values; `veronica train
    --resume` says so in one line and exits 2."""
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
    capsys.readouterr()
    args = ["train", str(RECIPE), "--run-dir", str(run_copy), "--resume", *TINY]
    assert main([*args, f"{section}.{key}={new}"]) == 2
    line = _one_error_line(capsys)
    assert str(run_copy / stale) in line and f"{section}.{key}={new!r}" in line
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


@pytest.mark.slow  # 7-10 s: CI (VERONICA_SLOW=1); the README suite stays under 2 min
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


# ---------------------------------------------------------------- file modes (item 5)


def test_every_file_and_folder_of_a_run_follows_the_umask(finished_run):
    """One policy: files ``0o666 & ~umask``, folders ``0o777 & ~umask``, for checkpoints
    (atomic writes), the demonstrations' memmaps, logs, plots, reports and the lock."""
    want_file, want_dir = 0o666 & ~RUN_UMASK, 0o777 & ~RUN_UMASK  # 0o640, 0o750
    modes = {p: p.stat().st_mode & 0o777 for p in [finished_run, *finished_run.rglob("*")]}
    kinds = {p.suffix for p in modes if p.is_file()}
    assert {".pt", ".memmap", ".csv", ".png", ".json", ".md", ".yaml", ".jsonl"} <= kinds
    wrong = {
        str(p.relative_to(finished_run)): oct(m)
        for p, m in modes.items()
        if m != (want_dir if p.is_dir() else want_file)
    }
    assert wrong == {}


def test_the_file_mode_helpers_read_the_umask(tmp_path):
    from torchrl_veronica._utils import atomic_write, file_mode, folder_mode, make_temp_dir

    old = os.umask(0o077)
    try:
        assert (file_mode(), folder_mode()) == (0o600, 0o700)
        path = atomic_write(tmp_path / "a.txt", lambda p: p.write_text("x"))
        assert path.stat().st_mode & 0o777 == 0o600
        os.umask(0o002)
        assert (file_mode(), folder_mode()) == (0o664, 0o775)
        assert atomic_write(path, lambda p: p.write_text("y")).stat().st_mode & 0o777 == 0o664
        assert make_temp_dir(tmp_path / "d").stat().st_mode & 0o777 == 0o775
    finally:
        os.umask(old)


# ---------------------------------------------------------------- disk space (item 4)


def _fake_disk(monkeypatch, free):
    """``shutil.disk_usage`` reporting ``free`` bytes free everywhere."""
    usage = shutil.disk_usage("/")
    fake = type(usage)(usage.total, usage.total - free, free)
    monkeypatch.setattr(shutil, "disk_usage", lambda path: fake)


def _temp_names(folder):
    return sorted(str(p) for p in Path(folder).rglob("*") if ".tmp" in p.name)


def test_too_little_space_for_the_first_solve_is_refused_before_it(tmp_path, capsys):
    from torchrl_veronica.config import load_config
    from torchrl_veronica.run import first_solve_bytes, make_task

    run_dir = tmp_path / "run"
    args = ["train", str(RECIPE), "--run-dir", str(run_dir), *TINY]
    mp = pytest.MonkeyPatch()
    _fake_disk(mp, 10_000)
    try:
        assert main(args) == 2
    finally:
        mp.undo()
    line = _one_error_line(capsys)
    cfg = load_config(RECIPE, TINY)
    need = first_solve_bytes(cfg, make_task(cfg))
    assert str(run_dir) in line and "not enough disk space" in line and "first teacher" in line
    assert f"about {need} bytes" in line and "10000 bytes (9.8 KiB) free" in line
    assert "--resume" in line
    # refused before the solve: nothing of it written, no temporary file, no timing
    assert sorted(p.name for p in run_dir.iterdir()) == [".lock", "config.yaml"]
    assert main([*args, "--resume"]) == 0  # space freed: the remedy given works
    assert (run_dir / "report.json").is_file() and _temp_names(run_dir) == []


def test_first_solve_bytes_bounds_what_it_writes(finished_run):
    """The estimate checked before the first solve covers the demonstrations' dump (the
    capacity is 1024 samples of 4-byte state 6, observation 9, action 3, goal 3, cost, and
    8-byte trajectory id, time index and torchrl index: 112 bytes) and initial.pt."""
    from torchrl_veronica.config import load_config
    from torchrl_veronica.run import first_solve_bytes, make_task

    storage = finished_run / "demonstrations" / "initial" / "replay_buffer" / "storage"
    memmaps = sum(p.stat().st_size for p in storage.glob("*.memmap"))
    assert memmaps == 1024 * (4 * (6 + 9 + 3 + 3 + 1) + 3 * 8)
    written = sum(p.stat().st_size for p in (finished_run / "demonstrations").rglob("*"))
    written += (finished_run / "checkpoints" / "initial.pt").stat().st_size
    cfg = load_config(finished_run / "config.yaml")
    assert written <= first_solve_bytes(cfg, make_task(cfg)) <= 3 * written


def test_too_little_space_for_the_evaluation_is_refused_before_it(run_copy, capsys):
    (run_copy / "evaluation.pt").unlink()
    report = (run_copy / "report.json").read_text()
    args = ["train", str(RECIPE), "--run-dir", str(run_copy), "--resume", *TINY]
    mp = pytest.MonkeyPatch()
    _fake_disk(mp, 1 << 20)
    try:
        assert main(args) == 2
    finally:
        mp.undo()
    line = _one_error_line(capsys)
    assert "not enough disk space for evaluation" in line and str(run_copy) in line
    assert "1048576 bytes (1.0 MiB) free" in line
    assert not (run_copy / "evaluation.pt").exists() and _temp_names(run_copy) == []
    assert main(args) == 0 and (run_copy / "report.json").read_text() == report


def test_a_checkpoint_larger_than_the_free_space_is_refused_and_the_old_one_kept(
    tmp_path, monkeypatch
):
    from torchrl_veronica._utils import DiskSpaceError, payload_bytes

    path = tmp_path / "final.pt"
    atomic_torch_save({"w": torch.zeros(10)}, path)
    big = {"w": torch.zeros(1 << 18)}  # 1 MiB of float32
    assert 1 << 20 < payload_bytes(big) < (1 << 20) + (80 << 10)
    _fake_disk(monkeypatch, 1 << 19)
    with pytest.raises(DiskSpaceError, match=r"'final.pt'.*524288 bytes \(512.0 KiB\) free"):
        atomic_torch_save(big, path)
    assert torch.equal(load_checkpoint(path)["w"], torch.zeros(10))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["final.pt"]


@pytest.mark.parametrize("writer", ["torch_save", "text"])
def test_enospc_while_writing_is_a_disk_space_error_and_leaves_nothing(
    tmp_path, monkeypatch, writer
):
    """The disk fills up mid-write (``OSError(ENOSPC)`` after half the bytes): the named error
    with what was needed and is free, the temporary file removed, the old copy kept."""
    import errno

    from torchrl_veronica._utils import DiskSpaceError, atomic_write

    path = tmp_path / ("evaluation.pt" if writer == "torch_save" else "report.json")
    atomic_write(path, lambda p: p.write_text("old"))
    real_save = torch.save

    def fill_up(obj, f, *args, **kwargs):
        f.write(b"x" * 100)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    if writer == "torch_save":
        monkeypatch.setattr(torch, "save", fill_up)
        with pytest.raises(DiskSpaceError) as err:
            atomic_torch_save({"w": torch.zeros(1000)}, path)
        assert "about 70560 bytes (68.9 KiB)" in str(err.value)  # 4000 + 1024 + 65536
    else:
        with pytest.raises(DiskSpaceError) as err:
            atomic_write(path, lambda p: fill_up(None, open(p, "wb")))
        assert "more than is free" in str(err.value)
    monkeypatch.setattr(torch, "save", real_save)
    msg = str(err.value)
    assert str(tmp_path) in msg and repr(path.name) in msg and "bytes" in msg and "free" in msg
    assert ".tmp" not in msg and "--resume" in msg
    assert path.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def _buffer(n=4, t=15):
    from tensordict import TensorDict

    from torchrl_veronica.data import DemonstrationBuffer

    g = torch.Generator().manual_seed(0)
    td = TensorDict(
        {
            "observation": torch.randn(n, t, 9, generator=g),
            "action": torch.randn(n, t, 3, generator=g),
            "goal": torch.randn(n, t, 3, generator=g),
            "state": torch.randn(n, t, 6, generator=g),
            "trajectory_id": torch.arange(n).repeat_interleave(t).view(n, t),
            "time_index": torch.arange(t).repeat(n, 1),
            "cost": torch.rand(n, t, generator=g),
        },
        [n, t],
    )
    buf = DemonstrationBuffer(batch_size=16)
    buf.extend(td)
    return buf


def test_dumping_demonstrations_without_space_is_refused_before_any_write(tmp_path, monkeypatch):
    from torchrl_veronica._utils import DiskSpaceError

    buf = _buffer()
    # 1024 slots x (22 floats x 4 bytes + 3 int64) + 64 KiB
    assert buf.nbytes() == 1024 * (88 + 24) + (64 << 10)
    _fake_disk(monkeypatch, 100_000)
    with pytest.raises(DiskSpaceError) as err:
        buf.dumps(tmp_path / "demonstrations" / "initial")
    msg = str(err.value)
    assert str(tmp_path / "demonstrations") in msg and f"about {buf.nbytes()} bytes" in msg
    assert "100000 bytes (97.7 KiB) free" in msg
    assert list((tmp_path / "demonstrations").iterdir()) == []


def test_enospc_while_dumping_demonstrations_removes_the_partial_folder(tmp_path, monkeypatch):
    import errno

    from torchrl.data import TensorDictReplayBuffer

    from torchrl_veronica._utils import DiskSpaceError
    from torchrl_veronica.data import DemonstrationBuffer

    buf, path = _buffer(), tmp_path / "demonstrations" / "initial"
    buf.dumps(path)
    before = sorted(str(p.relative_to(path)) for p in path.rglob("*"))
    real = TensorDictReplayBuffer.dumps

    def fill_up(self, where):
        real(self, where)  # most of it written, then the disk is full
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(where))

    monkeypatch.setattr(TensorDictReplayBuffer, "dumps", fill_up)
    with pytest.raises(DiskSpaceError, match="not enough disk space for the demonstrations"):
        _buffer(8).dumps(path)
    assert sorted(p.name for p in path.parent.iterdir()) == ["initial"]  # no .initial.tmp-*
    assert sorted(str(p.relative_to(path)) for p in path.rglob("*")) == before
    assert len(DemonstrationBuffer.loads(path)) == 60  # the previous copy, intact


def test_disk_storage_without_space_is_refused_before_the_memmap(tmp_path, monkeypatch):
    from torchrl_veronica._utils import DiskSpaceError
    from torchrl_veronica.data import DemonstrationBuffer

    _fake_disk(monkeypatch, 50_000)
    buf = DemonstrationBuffer(storage="disk", path=tmp_path / "scratch", batch_size=16)
    with pytest.raises(DiskSpaceError, match=r"disk storage.*about 180224 bytes"):
        buf.extend(_buffer().as_tensordict())
    assert len(buf) == 0


# ---------------------------------------------------------------- orphan temporary files


def _dead_pid():
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_temporary_files_a_killed_run_left_are_removed_on_resume(run_copy, capsys):
    """What ``atomic_write``, ``make_temp_dir`` and ``DemonstrationBuffer.dumps`` leave when
    killed is removed by the next ``--resume`` (it holds the run lock); a temporary name of a
    process that still runs, and files that are no temporary, stay."""
    dead = _dead_pid()
    alive = os.getppid()  # a running process: this one's parent
    ck, demos = run_copy / "checkpoints", run_copy / "demonstrations"
    orphans = [
        ck / f".initial.pt.tmp-{dead}-k3j_x9q2",  # atomic_write
        run_copy / ".report.json.a1b2c3d4.tmp",  # atomic_write before names had the pid
        demos / f".initial.tmp-{dead}-0a9z8y7x",  # dumps' folder
        demos / ".initial.tmp-abcdefgh",  # dumps' folder before names had the pid
        demos / ".initial.old-0123abcd",  # dumps' previous copy, "initial" is there
    ]
    for p in orphans[:2]:
        p.write_bytes(b"half a checkpoint")
    for p in orphans[2:]:
        (p / "replay_buffer").mkdir(parents=True)
        (p / "replay_buffer" / "state.memmap").write_bytes(bytes(4096))
    kept = [
        ck / "none" / f".final.pt.tmp-{alive}-livewrit",  # a live writer's
        run_copy / "notes.tmp",
        run_copy / ".my.old-notes",
        ck / "initial.pt",
    ]
    for p in kept[:3]:
        p.write_text("keep me")
    want = (run_copy / "report.json").read_text()
    from torchrl_veronica.pipeline import run_recipe

    run_recipe(RECIPE, run_dir=run_copy, resume=True, overrides=TINY)
    assert [p for p in orphans if p.exists()] == [] and all(p.exists() for p in kept)
    err = capsys.readouterr().err
    assert "removed what an interrupted run left half-written" in err and "and 2 more" in err
    assert (run_copy / "report.json").read_text() == want


def test_a_dumped_folders_previous_copy_stays_while_it_is_the_only_one(tmp_path):
    """Killed between the two renames of ``dumps``: only ``.initial.old-*`` holds the
    demonstrations (``loads`` falls back to it), so the clean-up keeps it."""
    from torchrl_veronica._utils import clean_orphan_temp_files
    from torchrl_veronica.data import DemonstrationBuffer

    path = tmp_path / "initial"
    _buffer().dumps(path)
    old = tmp_path / ".initial.old-89abcdef"
    os.replace(path, old)
    assert clean_orphan_temp_files(tmp_path) == [] and old.is_dir()
    assert len(DemonstrationBuffer.loads(path)) == 60
