"""The overrides of the tiny run that tests share (``conftest.tiny_run``, test_pipeline's
reference run) and the helper that trains such runs in the test process; a module of its own so
that test files import it by a name no other conftest shadows."""

import contextlib
import os
import signal
from pathlib import Path

#: A finished run of two variants in seconds, evaluated under the four conditions: shared by
#: the tests that read a run folder (tests/test_pipeline.py's reference run among them).
TINY_RUN = [
    "task.options={horizon: 15}",
    "task.num_initial_conditions=4",
    "teacher.max_iterations=2",
    "teacher.drop_unconverged=false",
    "loss.variants=[none, stackelberg]",
    "learner.epochs=4",
    "learner.batch_size=16",
    "learner.progress=false",
    "admm.max_iterations=2",
    "admm.patience=5",
    "evaluation.num_initial_conditions=4",
    "evaluation.conditions=[undisturbed, sensor_noise, transition_noise, model_mismatch]",
]


def tiny_overrides(changes: dict[str, str | None] | None = None, extra=()) -> list[str]:
    """:data:`TINY_RUN` with some keys given other values (``{"learner.epochs": "2"}``) or
    dropped (``None``), in the same order, then the ``extra`` overrides."""
    changes = dict(changes or {})
    unknown = set(changes) - {o.split("=", 1)[0] for o in TINY_RUN}
    if unknown:
        raise KeyError(f"not overrides of TINY_RUN: {sorted(unknown)}")
    out = []
    for o in TINY_RUN:
        key = o.split("=", 1)[0]
        if key not in changes:
            out.append(o)
        elif changes[key] is not None:
            out.append(f"{key}={changes[key]}")
    return out + list(extra)


@contextlib.contextmanager
def umask(mask: int):
    """The process's umask set to ``mask`` inside the block (restored after)."""
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


def train_in_process(
    run_dir: Path, recipe: Path, overrides, *extra: str, timeout: int = 300
) -> None:
    """``veronica train RECIPE --run-dir RUN_DIR --no-progress OVERRIDES EXTRA`` in the test
    process (``torchrl_veronica.cli.main``, the command's own code, without the 5-7 s CPU that a
    fresh interpreter spends importing torch, torchrl and the package); it must exit 0. The
    kill hook's variable (``VERONICA_KILL_AFTER_BATCHES``) is unset meanwhile. A run past
    ``timeout`` seconds raises ``TimeoutError`` (``SIGALRM``), as the subprocess it replaced
    was killed after 300 s."""
    from torchrl_veronica.cli import main

    def _expired(signum, frame):
        raise TimeoutError(f"veronica train {recipe} ran past {timeout} s in the test process")

    kill = os.environ.pop("VERONICA_KILL_AFTER_BATCHES", None)
    previous = signal.signal(signal.SIGALRM, _expired)
    signal.alarm(timeout)
    try:
        args = ["train", str(recipe), "--run-dir", str(run_dir), "--no-progress"]
        assert main([*args, *overrides, *extra]) == 0
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
        if kill is not None:
            os.environ["VERONICA_KILL_AFTER_BATCHES"] = kill
