"""The run folder: every path a run writes, its stages' names, its clock and its log line.

A run folder holds ``config.yaml`` (the resolved recipe), ``checkpoints/`` (``initial.pt``, the
first teacher solve; ``baseline.pt``, the TO baseline; ``<variant>/chain.pt`` while a chain
runs, ``<variant>/final.pt`` when it is done, beside the learner's ``learner.pt`` or PPO's
``trainer.pt``), ``demonstrations/initial``, ``metrics.jsonl``, ``timings.json``, ``logs/``,
``evaluation.pt``, ``report.md``, ``report.json``, ``plots/``; a multi-seed run one such folder
per seed in ``seed<k>/``; ``veronica evaluate`` with overrides one in ``evaluations/<name>/``.
:class:`RunFolder` is the one place that spells these paths.
"""

from __future__ import annotations

import enum
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .._utils import atomic_write

__all__ = [
    "BASELINE",
    "FIRST_SOLVE",
    "ChainStage",
    "RunFolder",
    "default_run_dir",
    "log",
    "record_time",
    "stage_timings",
    "stage_variant",
    "variant_stage",
]

#: The shareable stages of a run (``stage_settings``' keys) besides one per variant.
FIRST_SOLVE, BASELINE = "first_solve", "baseline"
_VARIANT_PREFIX = "variant/"


def variant_stage(variant: str) -> str:
    """The shareable stage of a variant's finished chain: ``"variant/<variant>"``."""
    return _VARIANT_PREFIX + variant


def stage_variant(stage: str) -> str | None:
    """The variant of a :func:`variant_stage` name; ``None`` for the other stages."""
    return stage[len(_VARIANT_PREFIX) :] if stage.startswith(_VARIANT_PREFIX) else None


class ChainStage(enum.Enum):
    """The last finished stage of an ADMM iteration, as ``chain.pt`` records it (``value``).

    An iteration runs policy update → primal PL update → dual update → the next iteration's
    primal TO update; ``timing`` is the stage's name in ``timings.json``.
    """

    TO_DONE = "to_done"
    POLICY_DONE = "policy_done"
    PL_DONE = "pl_done"
    DUAL_DONE = "dual_done"

    @property
    def timing(self) -> str:
        """The name ``timings.json`` gives the stage whose end this marks."""
        return {"to_done": "primal_to", "policy_done": "policy", "pl_done": "primal_pl"}.get(
            self.value, "dual"
        )


@dataclass(frozen=True)
class RunFolder:
    """The paths of one run folder (nothing is created or read by building one).

    Examples:
        >>> run = RunFolder("runs/quick")
        >>> run.final("none").as_posix(), run.seed(2).root.as_posix()
        ('runs/quick/checkpoints/none/final.pt', 'runs/quick/seed2')
    """

    root: Path

    def __init__(self, root: str | os.PathLike) -> None:
        object.__setattr__(self, "root", Path(root))

    config = property(lambda self: self.root / "config.yaml")
    checkpoints = property(lambda self: self.root / "checkpoints")
    initial = property(lambda self: self.checkpoints / "initial.pt")
    initial_demonstrations = property(lambda self: self.root / "demonstrations" / "initial")
    baseline = property(lambda self: self.checkpoints / "baseline.pt")
    evaluation = property(lambda self: self.root / "evaluation.pt")
    metrics = property(lambda self: self.root / "metrics.jsonl")
    timings = property(lambda self: self.root / "timings.json")
    logs = property(lambda self: self.root / "logs")
    report_json = property(lambda self: self.root / "report.json")
    report_md = property(lambda self: self.root / "report.md")
    training_cost_md = property(lambda self: self.root / "training_cost.md")
    plots = property(lambda self: self.root / "plots")

    def variant_dir(self, variant: str) -> Path:
        """``checkpoints/<variant>/``: the variant's chain, learner and final checkpoints."""
        return self.checkpoints / variant

    def final(self, variant: str) -> Path:
        """``checkpoints/<variant>/final.pt``: the variant's finished training."""
        return self.variant_dir(variant) / "final.pt"

    def chain(self, variant: str) -> Path:
        """``checkpoints/<variant>/chain.pt``: an unfinished ADMM chain."""
        return self.variant_dir(variant) / "chain.pt"

    def seed(self, seed: int) -> RunFolder:
        """The folder of one seed of a multi-seed run: ``seed<k>/``."""
        return RunFolder(self.root / f"seed{int(seed)}")

    def evaluations(self, name: str) -> RunFolder:
        """The folder of ``veronica evaluate`` under overrides: ``evaluations/<name>/``."""
        return RunFolder(self.root / "evaluations" / name)

    def stage_files(self, stage: str) -> tuple[Path, ...]:
        """The files a shareable stage (``first_solve``, ``baseline``, ``variant/<v>``) writes."""
        if stage == FIRST_SOLVE:
            return (self.initial, self.initial_demonstrations)
        if stage == BASELINE:
            return (self.baseline,)
        return (self.final(stage_variant(stage)),)

    def require_config(self) -> Path:
        """``config.yaml``, or ``FileNotFoundError`` saying this is not a run folder."""
        if not self.config.is_file():
            raise FileNotFoundError(f"{str(self.root)!r} is not a run folder (no config.yaml)")
        return self.config


def default_run_dir(stem: str, resume: bool) -> Path:
    """A fresh timestamped ``runs/<stem>-<time>`` folder, or the latest one when resuming."""
    if resume:
        previous = sorted(Path("runs").glob(f"{stem}-*[0-9]"))
        if not previous:
            raise FileNotFoundError(
                f"cannot resume: no earlier run of {stem!r} under 'runs/' (pass --run-dir)"
            )
        return previous[-1]
    return Path("runs") / f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}"


_START = time.monotonic()


def log(msg: str) -> None:
    """One progress line on stderr, stamped with the seconds since the package was loaded."""
    print(f"[veronica {time.monotonic() - _START:7.1f}s] {msg}", file=sys.stderr, flush=True)


def clock() -> float:
    """The clock every stage's wall time is read from (``time.perf_counter``)."""
    return time.perf_counter()


def record_time(run_dir: str | os.PathLike, started: float, *path: str) -> None:
    """Store ``clock() - started`` at ``path`` in ``RUN/timings.json`` (atomic).

    Kept apart from ``metrics.jsonl`` so that a resumed run's metrics stay identical to an
    uninterrupted run's; a stage resumed after a kill records only its last attempt.
    """
    seconds = clock() - started
    file = RunFolder(run_dir).timings
    timings = json.loads(file.read_text()) if file.is_file() else {}
    node = timings
    for key in path[:-1]:
        node = node.setdefault(key, {})
    node[path[-1]] = seconds
    text = json.dumps(timings, indent=1) + "\n"
    atomic_write(file, lambda q: q.write_text(text))


def stage_timings(run_dir: str | os.PathLike) -> dict:
    """Wall seconds per stage of a run, from ``RUN/timings.json`` (paper Algorithm 2's stages).

    Returns ``first_solve`` (the shared first primal TO update), per variant the sums over its
    ADMM iterations of ``primal_to``, ``policy`` (the learner's epochs, and DAgger when on),
    ``primal_pl`` and ``dual`` with ``iterations`` (how many) and ``runs`` (per stage, in how
    many iterations it ran: a chain's first iteration has no primal TO update of its own, its
    last no PL and dual updates), then ``baseline_solve`` and
    ``evaluation`` (every variant under every condition in PyBullet, with the baseline's
    replay), as far as they were recorded.
    """
    file = RunFolder(run_dir).timings
    timings = json.loads(file.read_text()) if file.is_file() else {}
    out: dict = {}
    for key, value in timings.items():
        if not isinstance(value, dict):
            out[key] = value
            continue
        per: dict = {"iterations": len(value), "runs": {}}
        for stages in value.values():
            for stage, seconds in stages.items():
                per[stage] = per.get(stage, 0.0) + seconds
                per["runs"][stage] = per["runs"].get(stage, 0) + 1
        out[key] = per
    return out
