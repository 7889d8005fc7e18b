"""``load_policy``: a trained policy of a run folder, by variant (and seed), as a module.

The public way to get a policy out of a finished run (``veronica train`` writes
``RUN/checkpoints/<variant>/final.pt``; a ``seeds: [...]`` recipe one run per seed in
``RUN/seed<k>/``): the very module the run's evaluation rolled out, with its standardization
buffers (``policy.normalize``), in the task's dtype and eval mode.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from ..config import RecipeConfig, load_config
from .builders import make_task
from .evaluate import load_policies
from .folder import RunFolder

if TYPE_CHECKING:
    from tensordict.nn import TensorDictModule

__all__ = ["final_checkpoint", "load_policy", "resolve_run", "run_task"]


def run_task(cfg: RecipeConfig):
    """The run's ``Task``: ``make_task(cfg.task.name, **cfg.task.options)``.

    Examples:
        >>> from torchrl_veronica.config import load_config
        >>> run_task(load_config("recipes/quick.yaml")).name
        'kuka3_reach'
    """
    return make_task(cfg)


def final_checkpoint(run_dir: str | os.PathLike, variant: str) -> Path:
    """Path of a variant's final checkpoint in a (single-seed) run folder."""
    return RunFolder(run_dir).final(variant)


def resolve_run(
    run_dir: str | os.PathLike, variant: str, *, seed: int | None = None
) -> tuple[Path, RecipeConfig]:
    """The single-seed run folder holding ``variant``'s finished policy and its config.

    Raises:
        FileNotFoundError: no such folder, not a run folder, or the variant's run unfinished.
        ValueError: unknown variant (lists the trained ones); a multi-seed run without
            ``seed`` or with a seed it did not train (lists its seeds).
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"no run folder {str(run_dir)!r}")
    cfg = load_config(RunFolder(run_dir).require_config())
    if cfg.seeds:
        seeds = [int(s) for s in cfg.seeds]
        if seed is None:
            raise ValueError(f"{str(run_dir)!r} is a multi-seed run: pass seed= one of {seeds}")
        if int(seed) not in seeds:
            raise ValueError(f"seed {seed!r} was not trained in {str(run_dir)!r}; seeds: {seeds}")
        one = RunFolder(run_dir).seed(seed)
        run_dir = one.root
        if not one.config.is_file():
            raise FileNotFoundError(
                f"seed {seed} of this run is unfinished: {str(one.config)!r} is "
                "missing (veronica train --resume continues it)"
            )
        cfg = load_config(one.config)
    elif seed is not None and int(seed) != cfg.seed:
        raise ValueError(f"seed {seed!r} was not trained in {str(run_dir)!r}; seeds: [{cfg.seed}]")
    trained = list(cfg.loss.variants)
    if variant not in trained:
        raise ValueError(f"unknown variant {variant!r} in {str(run_dir)!r}; trained: {trained}")
    path = final_checkpoint(run_dir, variant)
    if not path.is_file():
        done = [v for v in trained if final_checkpoint(run_dir, v).is_file()]
        raise FileNotFoundError(
            f"the run is unfinished: no final checkpoint for variant {variant!r} "
            f"({str(path)!r} is missing; finished variants: {done}); veronica train --resume "
            "continues it"
        )
    return run_dir, cfg


def load_policy(
    run_dir: str | os.PathLike, variant: str, *, seed: int | None = None
) -> TensorDictModule:
    """The final policy of ``variant`` in a finished run: ``"observation" -> "action"``.

    Args:
        run_dir: the run folder ``veronica train`` wrote.
        variant: one of the run's ``loss.variants`` (``none``, ``gaussian``, ``adversarial``,
            ``stackelberg``, ``jacobian``, ``ppo``).
        seed: which seed of a multi-seed run (``seeds: [...]``); required there.

    Returns:
        The policy the run's evaluation rolled out (task dtype, eval mode): observations
        ``[B, obs_dim]`` in the task's units in, actions ``[B, nu]`` (torques) out.

    Raises:
        FileNotFoundError: no such run folder, or no final checkpoint of ``variant``.
        ValueError: unknown variant or seed (the message lists the trained ones).

    Examples:
        >>> load_policy("no/such/run", "none")
        Traceback (most recent call last):
        ...
        FileNotFoundError: no run folder 'no/such/run'
    """
    run_dir, cfg = resolve_run(run_dir, variant, seed=seed)
    policy = load_policies(run_dir, cfg, run_task(cfg), variants=[variant])[variant]
    return policy.eval()
