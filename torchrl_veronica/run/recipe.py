"""The entry point of a run: :func:`run_recipe` (paper Algorithm 2 end to end), one run per
seed for a multi-seed recipe, and the run folder's preparation (a fresh folder, or the one to
resume with the same recipe)."""

from __future__ import annotations

import contextlib
import copy
import json
import os
from collections.abc import Iterable
from pathlib import Path

from .._utils import (
    atomic_write,
    check_settings,
    clean_orphan_temp_files,
    load_checkpoint,
    make_run_folder,
    resolve_device,
    run_folder_lock,
    seed_everything,
)
from ..config import PPO, RecipeConfig, config_to_dict, dump_config, load_config
from .builders import ModelSteps, is_admm, make_task
from .chain import run_variant
from .evaluate import evaluate_run
from .first_solve import first_solve
from .folder import RunFolder, clock, default_run_dir, log, record_time
from .ppo import run_ppo
from .report import report_run
from .settings import fingerprints
from .sharing import adopt_stages

__all__ = ["prepare_run_dir", "run_recipe", "run_seeds", "seed_config", "write_metrics"]


def prepare_run_dir(cfg: RecipeConfig, run_dir: Path, resume: bool) -> RecipeConfig:
    """The run folder made and ``cfg`` written to its ``config.yaml``, or, when resuming, the
    folder's own recipe (which must equal ``cfg``); refuses a folder that already holds a run."""
    folder = RunFolder(run_dir)
    saved = folder.config
    if resume:
        if not saved.is_file():
            raise FileNotFoundError(
                f"cannot resume: {str(saved)!r} does not exist (start without --resume)"
            )
        old = load_config(saved)
        if config_to_dict(old) != config_to_dict(cfg):
            a, b = config_to_dict(old), config_to_dict(cfg)
            diff = [
                f"{s}.{k}" if isinstance(a[s], dict) else s
                for s in a
                for k in (a[s] if isinstance(a[s], dict) else [None])
                if (a[s].get(k) if k else a[s]) != (b[s].get(k) if k else b[s])
            ]
            raise ValueError(
                f"cannot resume {str(run_dir)!r}: the recipe differs from its config.yaml in {diff}"
            )
        return old
    if saved.exists() or folder.checkpoints.exists():
        raise FileExistsError(
            f"run folder {str(run_dir)!r} already holds a run; pass resume=True (--resume) or "
            "choose another run folder"
        )
    make_run_folder(run_dir)
    dump_config(cfg, saved)
    return cfg


def write_metrics(run_dir: Path, histories: dict[str, list[dict]]) -> None:
    """``metrics.jsonl``: one line per ADMM iteration (PPO batch) and method, atomically."""
    lines = [json.dumps(h) for v in histories for h in histories[v]]
    text = "\n".join(lines) + ("\n" if lines else "")
    atomic_write(RunFolder(run_dir).metrics, lambda p: p.write_text(text))


def seed_config(cfg: RecipeConfig, seed: int) -> RecipeConfig:
    """The single-seed recipe of one seed of a multi-seed recipe (``seed``, no ``seeds``)."""
    one = copy.deepcopy(cfg)
    object.__setattr__(one, "seed", int(seed))
    object.__setattr__(one, "seeds", ())
    return one


def run_seeds(
    cfg: RecipeConfig, run_dir: Path, resume: bool, progress: bool, share_from=()
) -> dict:
    """One full run per seed in ``RUN/seed<k>/``, then the report across seeds."""
    share_from = [RunFolder(d) for d in share_from]
    for seed in cfg.seeds:
        sub = RunFolder(run_dir).seed(seed)
        if resume and sub.report_json.is_file():  # written last: this seed is finished
            log(f"seed {seed}: finished earlier ({sub.root})")
            continue
        log(f"seed {seed}: {sub.root}")
        again = resume and sub.config.is_file()
        run_recipe(
            seed_config(cfg, seed),
            run_dir=sub.root,
            resume=again,
            progress=progress,
            share_from=[d.seed(seed).root for d in share_from],
        )
    report = report_run(run_dir, rebuild_seeds=False)
    log(f"done: {RunFolder(run_dir).report_md}")
    return report


def run_recipe(
    recipe_or_path: str | os.PathLike | dict | RecipeConfig,
    *,
    run_dir: str | os.PathLike | None = None,
    resume: bool = False,
    overrides: Iterable[str] = (),
    progress: bool | None = None,
    share_from: Iterable[str | os.PathLike] = (),
) -> dict:
    """Train every variant of a recipe, evaluate them and write the report (Algorithm 2).

    Args:
        recipe_or_path: YAML path, dict or :class:`RecipeConfig`.
        run_dir: run folder (default ``runs/<recipe or task name>-<YYYYmmdd-HHMMSS>``; with
            ``resume`` and no folder, the latest such folder).
        resume: continue the interrupted run in ``run_dir`` (its ``config.yaml`` must match).
        overrides: ``section.key=value`` strings applied to the recipe.
        progress: progress bars (default: ``learner.progress``).
        share_from: earlier run folders (of the same seeds' layout) whose finished first
            teacher solve, TO baseline and variant chains this run reuses where they were
            computed under the same settings (``adopt_stages``; ``veronica sweep``).

    Returns:
        The report dict (also written to ``report.json``).
    """
    cfg = load_config(recipe_or_path, overrides)
    if run_dir is None:
        stem = (
            Path(recipe_or_path).stem
            if isinstance(recipe_or_path, (str, os.PathLike))
            else cfg.task.name
        )
        run_dir = default_run_dir(stem, resume)
    run_dir = Path(run_dir)
    task = make_task(cfg)  # fail early on an unknown task before touching the folder
    resolve_device(cfg.device)  # and on a GPU that is not there
    from ..collectors import model_mismatch_masses

    model_mismatch_masses(task, cfg.evaluation)  # and on links the mismatch leaves massless
    if cfg.learner.logger == "tensorboard":
        import importlib.util

        if importlib.util.find_spec("tensorboard") is None:
            raise ValueError(
                "learner.logger='tensorboard' needs the tensorboard package "
                "(pip install tensorboard); use learner.logger=csv otherwise"
            )
    # one process per run folder (a missing folder to resume: prepare_run_dir says so)
    lock = run_folder_lock(run_dir) if run_dir.is_dir() or not resume else contextlib.nullcontext()
    with lock:
        cfg = prepare_run_dir(cfg, run_dir, resume)
        removed = clean_orphan_temp_files(run_dir)  # under the lock: no other run writes
        if removed:
            names = ", ".join(str(p.relative_to(run_dir)) for p in removed[:3])
            more = f" and {len(removed) - 3} more" if len(removed) > 3 else ""
            log(f"removed what an interrupted run left half-written: {names}{more}")
        return _train(cfg, task, run_dir, resume, progress, share_from)


def _train(cfg: RecipeConfig, task, run_dir: Path, resume: bool, progress, share_from) -> dict:
    """:func:`run_recipe` in a prepared run folder whose lock this process holds."""
    progress = cfg.learner.progress if progress is None else progress
    if cfg.seeds:
        return run_seeds(cfg, run_dir, resume, progress, share_from)
    folder = RunFolder(run_dir)
    adopt_stages(cfg, run_dir, share_from)
    seed_everything(cfg.seed)
    task.dynamics.to(resolve_device(cfg.device))  # teacher, policy update, PL update
    steps = ModelSteps(task)
    admm = [v for v in cfg.loss.variants if is_admm(v)]
    shared = first_solve(cfg, task, run_dir, steps) if admm else None
    histories = {}
    for variant in cfg.loss.variants:
        if variant == PPO:
            log(f"ppo: {cfg.ppo.frames} env-step budget in TorchTaskEnv")
            started = clock()
            done = folder.final(PPO).is_file()
            histories[variant] = run_ppo(cfg, task, run_dir, progress)["history"]
            if not done:
                record_time(run_dir, started, PPO)
        else:
            log(f"variant {variant}: ADMM chain")
            out = run_variant(cfg, task, run_dir, variant, shared, progress, steps)
            histories[variant] = out["history"]
        write_metrics(run_dir, histories)
    if not folder.evaluation.is_file():
        evaluate_run(run_dir, progress=progress)
    else:  # from an earlier attempt: computed under the settings config.yaml now gives?
        recorded = load_checkpoint(folder.evaluation).get("settings")
        expected = fingerprints(cfg)["evaluation"]
        check_settings(folder.evaluation, recorded, expected, stage="evaluation")
    report = report_run(run_dir)
    log(f"done: {folder.report_md}")
    return report
