"""The first primal TO update of a run (paper Algorithm 2, line 1): the N training initial
conditions and their box-DDP solve, computed once and shared by every ADMM variant."""

from __future__ import annotations

import torch

from .._utils import (
    atomic_torch_save,
    check_free_space,
    check_settings,
    derive_seed,
    load_checkpoint,
)
from ..config import RecipeConfig
from .builders import (
    ModelSteps,
    add_steps,
    converged_demonstrations,
    make_buffer,
    make_teacher,
    normalization_stats,
)
from .folder import FIRST_SOLVE, RunFolder, clock, log, record_time
from .settings import fingerprints, first_solve_bytes

__all__ = ["first_solve"]


def first_solve(cfg: RecipeConfig, task, run_dir, steps: ModelSteps | None = None) -> dict:
    """Training initial conditions + the first primal TO update, computed once for all variants
    (``checkpoints/initial.pt``, ``demonstrations/initial``); read back when already there."""
    folder = RunFolder(run_dir)
    path = folder.initial
    settings = fingerprints(cfg)[FIRST_SOLVE]
    if path.is_file():
        state = load_checkpoint(path)
        check_settings(path, state.get("settings"), settings, stage="the first teacher solve")
        return state
    what = "the first teacher solve (checkpoints/initial.pt, demonstrations/initial)"
    check_free_space(run_dir, first_solve_bytes(cfg, task), what)
    log(f"teacher: first box-DDP solve of {cfg.task.num_initial_conditions} problems")
    gen = torch.Generator().manual_seed(derive_seed(cfg.seed, "train_initial_conditions"))
    initial = task.sample(cfg.task.num_initial_conditions, generator=gen)
    torch.manual_seed(derive_seed(cfg.seed, "teacher", 0))
    teacher = make_teacher(cfg, task)
    teacher.reset(initial)
    started = clock()
    if steps is not None:
        steps.lap()
    solution = teacher.primal_to_update()
    record_time(run_dir, started, FIRST_SOLVE)
    demos, dropped = converged_demonstrations(cfg, teacher)
    state = {
        "initial": initial,
        "teacher": teacher.state_dict(),
        "solution": solution,
        "normalization": normalization_stats(demos),
        "settings": settings,
    }
    log(
        f"teacher: {int(solution.get('converged').sum())}/{solution.batch_size[0]} converged"
        + (f", {dropped} left out of the demonstrations" if dropped else "")
    )
    add_steps(state, steps)
    buffer = make_buffer(cfg, demos, task.dtype)
    buffer.dumps(str(folder.initial_demonstrations))
    atomic_torch_save(state, path)
    return state
