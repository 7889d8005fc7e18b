"""A run's reports: ``report.md``, ``report.json``, ``plots/`` and ``training_cost.md`` of one
run from its ``evaluation.pt`` and checkpoints, the report across seeds, and what a report's
numbers depend on, in words."""

from __future__ import annotations

import json
import os
from pathlib import Path

from .._utils import atomic_write, load_checkpoint
from ..config import PPO, RecipeConfig, load_config
from .builders import is_admm, make_task
from .folder import RunFolder, stage_timings

__all__ = [
    "admm_history",
    "histories",
    "report_run",
    "report_settings",
    "training_cost",
    "write_run_report",
    "write_seed_report",
]


def histories(run_dir: str | os.PathLike, cfg: RecipeConfig) -> dict[str, list[dict]]:
    """Every finished method's training history (``final.pt``'s ``history``), by method."""
    folder = RunFolder(run_dir)
    out = {}
    for variant in cfg.loss.variants:
        path = folder.final(variant)
        if path.is_file():
            out[variant] = load_checkpoint(path)["history"]
    return out


def _mass_floor_note(cfg: RecipeConfig) -> str:
    """``evaluation.mass_floor`` in words, with the links it floors (``""`` when unset)."""
    from ..collectors import model_mismatch_masses

    ev = cfg.evaluation
    if ev.mass_floor is None:
        return ""
    masses = model_mismatch_masses(make_task(cfg), ev)
    floored = [
        f"{k} {m:g} → {new:g} kg" for k, (m, new) in masses.items() if m + ev.mass_offset < new
    ]
    return f", floored at {ev.mass_floor:g} kg (evaluation.mass_floor" + (
        f": {', '.join(floored)})" if floored else ": no link floored)"
    )


def report_settings(cfg: RecipeConfig) -> dict:
    """What a report's numbers depend on, in words (listed in ``report.md``)."""
    ev, lo = cfg.evaluation, cfg.loss
    units = "standardized observation units" if cfg.policy.normalize else "raw observation units"
    return {
        "task": f"{cfg.task.name} {cfg.task.options or ''}".strip(),
        "training": (
            (f"seeds {list(cfg.seeds)}" if cfg.seeds else f"seed {cfg.seed}")
            + f", N = {cfg.task.num_initial_conditions} trajectories, "
            f"{cfg.learner.epochs} epochs x at most {cfg.admm.max_iterations} ADMM iterations, "
            f"batch {cfg.learner.batch_size}"
            + (
                f", DAgger {cfg.admm.relabel_states} state(s)/trajectory (warm start: "
                f"{cfg.admm.relabel_warm_start}, rollout noise ζ = {cfg.admm.relabel_noise:g}"
                + (", rollouts in PyBullet" if cfg.admm.relabel_env == "pybullet" else "")
                + (", from fresh starts" if cfg.admm.relabel_starts == "fresh" else "")
                + ")"
                if cfg.admm.relabel_states
                else ""
            )
            + (", the last ADMM iteration's policy kept" if cfg.admm.select == "last" else "")
            + (
                ", the ADMM iteration of the lowest mean cost in "
                + ("PyBullet" if cfg.admm.validation_env == "pybullet" else "the torch model")
                + f" on {cfg.admm.validation_starts} validation starts kept"
                if cfg.admm.select == "validation"
                else ""
            )
        ),
        "evaluation starts": (
            f"{ev.num_initial_conditions} held-out {ev.split} starts, seed {ev.starts_seed} "
            f"(test starts: seed {ev.seed}, evaluated once at the end; validation starts, "
            f"on which settings are chosen: seed {ev.validation_seed})"
        ),
        "disturbances": (
            f"sensor noise ζ = {ev.sensor_noise_zeta:g}, transition noise ζ = "
            f"{ev.transition_noise_zeta:g} (uniform, ℓ∞), model mismatch {ev.mass_offset:+g} kg "
            "per link" + _mass_floor_note(cfg)
        ),
        "regularizers": (
            f"α = {lo.alpha:g}; AR/SAR: ε = {lo.epsilon:g}, K = {lo.num_steps}, "
            f"{lo.follower} follower step {lo.step_size:g}, δ⁰ ~ N(0, σ²I) with σ = "
            f"{lo.init_std:g}; Gaussian: the randomized-smoothing consistency term "
            f"||π(x) − π(x + δ)||², δ ~ N(0, σ²I), σ = {lo.init_std:g}; all in {units}"
        ),
    }


def admm_history(run_dir: str | os.PathLike, cfg: RecipeConfig) -> dict:
    """Q_BC per ADMM iteration of every finished ADMM variant (the report's Q_BC plot)."""
    return {
        v: [{"iteration": h["iteration"], "q_bc": h["q_bc"]} for h in hs]
        for v, hs in histories(run_dir, cfg).items()
        if is_admm(v)
    }


def training_cost(run_dir: str | os.PathLike, cfg: RecipeConfig | None = None) -> dict:
    """What each method's training took, ``{"teacher": {...}, method: {...}}``.

    ``wall_time_s``: ADMM variants, the sum of their stages in ``timings.json`` (primal TO,
    policy update, primal PL, dual); ``teacher``, the first box-DDP solve that every ADMM
    variant shares (not in their own entries); PPO, its kept batches. ``model_steps``:
    transitions of the task's torch model (DDP rollouts and line-search trials, DAgger
    rollouts), where the run counted them. ``env_steps``: PPO's environment steps.
    """
    folder = RunFolder(run_dir)
    cfg = cfg or load_config(folder.config)
    timings = stage_timings(run_dir)
    out: dict = {}
    if folder.initial.is_file() and any(is_admm(v) for v in cfg.loss.variants):
        state = load_checkpoint(folder.initial)
        out["teacher"] = {"wall_time_s": timings.get("first_solve")}
        if "model_steps" in state:
            out["teacher"]["model_steps"] = state["model_steps"]
    for variant in cfg.loss.variants:
        path = folder.final(variant)
        if not path.is_file():
            continue
        final = load_checkpoint(path)
        entry = {k: final[k] for k in ("wall_time_s", "env_steps", "model_steps") if k in final}
        if is_admm(variant) and isinstance(timings.get(variant), dict):
            stages = ("primal_to", "policy", "primal_pl", "dual")
            entry["wall_time_s"] = sum(timings[variant].get(k, 0.0) for k in stages)
        out[variant] = entry
    return out


def write_run_report(
    cfg: RecipeConfig,
    results: dict,
    hist: dict,
    out_dir: Path,
    training: dict | None = None,
    run_dir: Path | None = None,
) -> dict:
    """``plots/``, ``report.md`` and ``report.json`` of one run's evaluation results
    (``report.json`` last: a seed folder holding it is finished, see ``run_seeds``).

    ``training`` (:func:`training_cost`): its step counts go to both files, the whole of it
    with the wall times to ``training_cost.md`` (so that a resumed run's report stays equal to
    an uninterrupted run's).
    """
    from ..evaluation import build_report, make_plots, write_report
    from ..evaluation.render import link_videos

    counts = None
    if training:
        counts = {
            m: {k: v for k, v in e.items() if k != "wall_time_s"} for m, e in training.items()
        }
    report = build_report(
        results,
        unstable_factor=cfg.evaluation.unstable_factor,
        admm_history=hist,
        settings=report_settings(cfg),
        training=counts,
    )
    ppo = RunFolder(run_dir).final(PPO) if run_dir is not None else None
    make_plots(
        results,
        out_dir / "plots",
        admm_history=hist,
        unstable_factor=cfg.evaluation.unstable_factor,
        joint_index=cfg.evaluation.plot_joint,
        ppo_history=load_checkpoint(ppo)["history"] if ppo is not None and ppo.is_file() else None,
    )
    if training:  # with the wall times, which a resumed run's report must not depend on
        from ..evaluation.report import render_training_cost

        text = render_training_cost(training)
        atomic_write(RunFolder(out_dir).training_cost_md, lambda q: q.write_text(text))
    write_report(report, out_dir)
    link_videos(out_dir)  # keep the links to `veronica render` GIFs
    return report


def write_seed_report(cfg: RecipeConfig, out_dir: Path, seed_dirs: dict) -> dict:
    """The report across seeds from each seed's ``report.json`` (``{seed: folder}``)."""
    from ..evaluation import aggregate_seed_reports
    from ..evaluation import write_seed_report as write_aggregate
    from ..evaluation.render import link_videos

    reports = {s: json.loads(RunFolder(d).report_json.read_text()) for s, d in seed_dirs.items()}
    aggregate = aggregate_seed_reports(reports)
    aggregate["settings"] = report_settings(cfg)
    write_aggregate(aggregate, out_dir)
    link_videos(out_dir)
    return aggregate


def report_run(run_dir: str | os.PathLike, *, rebuild_seeds: bool = True) -> dict:
    """(Re-)write ``report.md``, ``report.json`` and ``plots/`` from ``evaluation.pt``.

    For a multi-seed run, the report across seeds; ``rebuild_seeds=False`` reads the seeds'
    ``report.json`` as they are instead of rewriting them first.
    """
    run = RunFolder(run_dir)
    cfg = load_config(run.require_config())
    if cfg.seeds:
        if rebuild_seeds:
            for s in cfg.seeds:
                report_run(run.seed(s).root)
        return write_seed_report(cfg, run.root, {s: run.seed(s).root for s in cfg.seeds})
    if not run.evaluation.is_file():
        raise FileNotFoundError(
            f"{str(run.evaluation)!r} is missing; run `veronica evaluate` first"
        )
    hist, training = admm_history(run.root, cfg), training_cost(run.root, cfg)
    evaluation = load_checkpoint(run.evaluation)
    return write_run_report(cfg, evaluation, hist, run.root, training, run.root)
