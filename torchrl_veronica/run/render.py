"""``veronica render``: an animated GIF of a finished run's PyBullet rollout, the TO baseline
beside a policy.

The rollouts are the evaluation's own: every held-out start is rolled out together exactly as
:func:`~torchrl_veronica.collectors.evaluate_policies` does (same starts, same seeds, same
disturbance draws), the TO baseline with its DDP feedback gains in the undisturbed simulator and
the policy under the chosen condition, and start ``I`` is shown. The frames are drawn by
:func:`~torchrl_veronica.evaluation.render.render_frames`; the GIF goes to ``RUN/videos/`` and
``report.md`` links every GIF there (:func:`~torchrl_veronica.evaluation.render.link_videos`).
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from .._utils import atomic_write
from ..config import CONDITIONS, load_config
from ..evaluation.render import link_videos, render_frames
from ..evaluation.report import VARIANT_LABELS
from .builders import make_task
from .evaluate import baseline_solve, load_policies
from .folder import RunFolder

__all__ = ["render_rollout", "rollout_states"]


def rollout_states(run_dir: Path, cfg, task, variant: str, condition: str) -> dict:
    """States ``[B, T+1, nx]`` of the TO baseline and of ``variant`` under ``condition`` on
    every held-out start, with their task errors ``[B]`` (the evaluation's rollouts)."""
    from .._utils import derive_seed
    from ..collectors import (
        OpenLoopPolicy,
        TrackingPolicy,
        make_condition_env,
        rollout,
        rollout_metrics,
    )
    from ..keys import ACTION, FEEDBACK_GAIN, STATE

    ev = cfg.evaluation.resolved()  # the split's starts, as the evaluation drew them
    policies = load_policies(run_dir, cfg, task)
    initial = task.sample(
        ev.num_initial_conditions, generator=torch.Generator().manual_seed(ev.seed)
    )
    # the run's own baseline when there, else solved here (and not saved)
    baseline = baseline_solve(cfg, task, initial, RunFolder(run_dir).baseline, save=False)
    out = {}
    for name, cond in (("baseline", "undisturbed"), (variant, condition)):
        env = make_condition_env(task, ev.num_initial_conditions, cond, ev)
        try:
            if name == "baseline":
                torch.manual_seed(derive_seed(ev.seed, "baseline"))
                if FEEDBACK_GAIN in baseline.keys():
                    pi = TrackingPolicy(
                        baseline.get(ACTION), baseline.get(STATE), baseline.get(FEEDBACK_GAIN),
                        task.control_low, task.control_high,
                    )  # fmt: skip
                else:
                    pi = OpenLoopPolicy(baseline.get(ACTION))
            else:
                torch.manual_seed(derive_seed(ev.seed, cond))
                pi = policies[variant].eval()
            m = rollout_metrics(task, rollout(env, pi, initial, task.horizon))
        finally:
            env.close()
        out[name] = {"states": m["states"], "task_error": m["task_error"]}
    out["goal"] = initial.get("goal")
    return out


def render_rollout(
    run_dir: str | os.PathLike,
    *,
    variant: str | None = None,
    condition: str = "undisturbed",
    start: int = 0,
    out: str | os.PathLike | None = None,
    stride: int = 5,
    width: int = 240,
    height: int = 180,
) -> dict:
    """Write the GIF of start ``start``: TO baseline (left) beside ``variant`` under
    ``condition`` (right); link it from ``report.md``. Returns ``{"path", "frames",
    "task_error": {"baseline", variant}}``.

    A multi-seed run is rendered from its first seed (the GIF still goes to ``RUN/videos/``).
    ``variant`` defaults to VERONICA-SAR when trained, else the recipe's last variant.

    Raises:
        FileNotFoundError: not a trained run folder. ValueError: unknown variant or condition,
            ``start`` outside the held-out starts, ``stride < 1``.
    """
    run = RunFolder(run_dir)
    run_dir = run.root
    cfg = load_config(run.require_config())
    source = run_dir
    if cfg.seeds:
        source = run.seed(cfg.seeds[0]).root
        cfg = load_config(RunFolder(source).config)
    variants = list(cfg.loss.variants)
    if variant is None:
        variant = "stackelberg" if "stackelberg" in variants else variants[-1]
    if variant not in variants:
        raise ValueError(f"--variant must be one of the run's variants {variants}, got {variant!r}")
    if condition not in CONDITIONS:
        raise ValueError(f"--condition must be one of {list(CONDITIONS)}, got {condition!r}")
    n = cfg.evaluation.num_initial_conditions
    if not 0 <= start < n:
        raise ValueError(f"--start must be in [0, {n}) (the held-out starts), got {start}")
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    task = make_task(cfg)
    roll = rollout_states(source, cfg, task, variant, condition)
    label = VARIANT_LABELS.get(variant, variant)
    frames = render_frames(
        task,
        [
            ("TO baseline (undisturbed)", roll["baseline"]["states"][start]),
            (f"{label} ({condition})", roll[variant]["states"][start]),
        ],
        goal=roll["goal"][start],
        stride=stride,
        width=width,
        height=height,
    )
    if out is None:
        out = run_dir / "videos" / f"{variant}_{condition}_start{start}.gif"
    out = Path(out)
    duration = max(20, round(1000 * task.dt * stride))  # real time (GIF: 10 ms units)

    def save(p: Path) -> None:
        frames[0].save(
            p, format="GIF", save_all=True, append_images=frames[1:], duration=duration, loop=0
        )

    atomic_write(out, save)
    link_videos(run_dir)
    return {
        "path": out,
        "frames": len(frames),
        "task_error": {
            "baseline": float(roll["baseline"]["task_error"][start]),
            variant: float(roll[variant]["task_error"][start]),
        },
    }
