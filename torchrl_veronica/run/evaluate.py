"""A trained run's policies, its TO baseline, and its PyBullet evaluation (``evaluation.pt``)."""

from __future__ import annotations

import copy
import os
from collections.abc import Iterable
from pathlib import Path

import torch
from tensordict import TensorDict

from .._utils import (
    atomic_torch_save,
    check_free_space,
    check_settings,
    derive_seed,
    load_checkpoint,
)
from ..config import PPO, RecipeConfig, dump_config, load_config
from .builders import build_policy, make_task
from .folder import BASELINE, RunFolder, clock, log, record_time
from .report import admm_history, training_cost, write_run_report, write_seed_report
from .settings import evaluation_bytes, fingerprints

__all__ = [
    "baseline_solve",
    "evaluate_run",
    "evaluation_overrides",
    "load_baseline",
    "load_policies",
]


def load_policies(
    run_dir: str | os.PathLike,
    cfg: RecipeConfig | None = None,
    task=None,
    *,
    variants: Iterable[str] | None = None,
):
    """The final policy of every variant of a finished run: ``{variant: TensorDictModule}``
    (``variants``: only those; :func:`torchrl_veronica.load_policy` checks the names)."""
    folder = RunFolder(run_dir)
    cfg = cfg or load_config(folder.config)
    task = task or make_task(cfg)
    policies = {}
    for variant in cfg.loss.variants if variants is None else variants:
        path = folder.final(variant)
        if not path.is_file():
            raise FileNotFoundError(f"no trained policy for {variant!r}: {str(path)!r} is missing")
        state = load_checkpoint(path)["policy"]
        if variant == PPO:
            from ..training import make_ppo_policy

            p = cfg.policy
            policy = make_ppo_policy(task, kind=p.kind, hidden=p.hidden, activation=p.activation)
            policy.load_state_dict(state)
            policies[variant] = policy
            continue
        built = cfg
        if cfg.policy.normalize and not any(k.endswith(".scale") for k in state):
            # a run from before `policy.normalize` existed (its config.yaml lacks the key)
            built = copy.deepcopy(cfg)
            object.__setattr__(built.policy, "normalize", False)
        policy = build_policy(built, task)
        policy.load_state_dict(state)
        policies[variant] = policy
    return policies


def load_baseline(path: str | os.PathLike, settings: dict | None = None) -> TensorDict:
    """The TO baseline's solve in ``RUN/checkpoints/baseline.pt`` (``solve_baseline``'s
    ``TensorDict``; older runs saved it bare, newer ones beside the settings it was solved
    under, which ``settings`` — :func:`stage_settings`'s ``baseline`` — is checked against)."""
    path = Path(path)
    saved = load_checkpoint(path)
    if isinstance(saved, dict):
        check_settings(path, saved.get("settings"), settings, stage="the TO baseline")
        return saved["baseline"]
    check_settings(path, None, settings, stage="the TO baseline")
    return saved


def baseline_solve(
    cfg: RecipeConfig, task, initial: TensorDict, path: Path, *, save: bool = True
) -> TensorDict:
    """The TO baseline on the evaluation starts ``initial``: read from ``path`` when there
    (checked against the recipe's settings when ``save``), else solved (``solve_baseline``,
    re-seeded from the starts' seed) and, when ``save``, written there with its wall time."""
    from ..collectors import solve_baseline

    ev = cfg.evaluation.resolved()
    settings = fingerprints(cfg)[BASELINE] if save else None
    if path.is_file():
        return load_baseline(path, settings)
    if save:
        log(f"evaluation: TO baseline on {ev.num_initial_conditions} held-out problems")
    torch.manual_seed(derive_seed(ev.seed, "baseline_solve"))
    started = clock()
    baseline = solve_baseline(task, initial, cfg.teacher)
    if save:
        atomic_torch_save({"baseline": baseline, "settings": settings}, path)
        record_time(path.parents[1], started, "baseline_solve")
    return baseline


def evaluation_overrides(overrides: Iterable[str]) -> tuple[list[str], str]:
    """Check that every override is ``evaluation.<key>=<value>``; return them and their folder
    name (``sensor_noise_zeta=0.05,mass_offset=-0.1``)."""
    overrides = [o.strip() for o in overrides]
    bad = [o for o in overrides if not o.startswith("evaluation.") or "=" not in o]
    if bad:
        raise ValueError(
            f"veronica evaluate takes only evaluation.<key>=<value> overrides, got {bad}"
        )
    name = ",".join(o[len("evaluation.") :].replace("/", "_").replace(" ", "") for o in overrides)
    return overrides, name


def evaluate_run(
    run_dir: str | os.PathLike, *, overrides: Iterable[str] = (), progress: bool = True
) -> dict:
    """(Re-)run the PyBullet evaluation of a trained run; write ``evaluation.pt``; return it.

    With ``overrides`` (``evaluation.<key>=<value>`` only, e.g.
    ``evaluation.sensor_noise_zeta=0.05``) the saved policies are evaluated under those settings
    and everything (``config.yaml``, ``evaluation.pt``, ``report.md``/``.json``, ``plots/``) goes
    to ``RUN/evaluations/<overrides>/``; the run's own results are left untouched. A multi-seed
    run evaluates every seed so and writes the report across seeds there too.
    """
    from ..collectors import evaluate_policies, model_mismatch_masses

    run = RunFolder(run_dir)
    run_dir = run.root
    cfg_path = run.require_config()
    overrides, name = evaluation_overrides(overrides)
    base_cfg = load_config(cfg_path)
    cfg = load_config(cfg_path, overrides)
    out = run.evaluations(name) if overrides else run
    if cfg.seeds:
        results = {
            s: evaluate_run(run.seed(s).root, overrides=overrides, progress=progress)
            for s in cfg.seeds
        }
        if overrides:
            dump_config(cfg, out.config)
            seed_dirs = {s: run.seed(s).evaluations(name).root for s in cfg.seeds}
            write_seed_report(cfg, out.root, seed_dirs)
        return results
    task = make_task(cfg)
    model_mismatch_masses(task, cfg.evaluation)
    policies = load_policies(run_dir, cfg, task)
    ev = cfg.evaluation.resolved()  # seed: the test or the validation starts' (split)
    gen = torch.Generator().manual_seed(ev.seed)
    initial = task.sample(ev.num_initial_conditions, generator=gen)
    same_starts = (ev.seed, ev.num_initial_conditions) == (
        base_cfg.evaluation.starts_seed,
        base_cfg.evaluation.num_initial_conditions,
    )
    base_path = (run if same_starts else out).baseline
    check_free_space(out.root, evaluation_bytes(cfg, task, len(policies), base_path), "evaluation")
    baseline = baseline_solve(cfg, task, initial, base_path)
    log(f"evaluation: {len(policies)} variants x {len(ev.conditions)} conditions in PyBullet")
    started = clock()
    if cfg.teacher.backend == "ray":  # the rollouts shard like the teacher's solves
        from ..collectors import evaluate_policies_sharded

        results = evaluate_policies_sharded(
            task, policies, initial, ev, baseline=baseline, num_workers=cfg.teacher.num_workers,
            address=cfg.teacher.ray_address, progress=progress,
        )  # fmt: skip
    else:
        results = evaluate_policies(
            task, policies, initial, ev, baseline=baseline, progress=progress
        )
    out.root.mkdir(parents=True, exist_ok=True)
    record_time(out.root, started, "evaluation")
    saved = {**results, "settings": fingerprints(cfg)["evaluation"]}
    if overrides:
        dump_config(cfg, out.config)
        atomic_torch_save(saved, out.evaluation)
        hist, training = admm_history(run_dir, cfg), training_cost(run_dir, cfg)
        write_run_report(cfg, results, hist, out.root, training, run_dir)
    else:
        atomic_torch_save(saved, run.evaluation)
    return results
