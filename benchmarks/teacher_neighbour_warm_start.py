"""The first teacher solve with the plain warm start vs the nearest-neighbour warm start.

Side by side in one process, on the recipe's first N training problems (the pipeline's seeded
sampler) and with its teacher settings (``make_solver``): the plain solve of all N problems,
then :class:`~torchrl_veronica.teacher.NeighbourWarmStart` (``--seeds`` problems solved
first, the rest started from the best of ``--candidates`` nearest seeds' local policies and
the plain guess) for each candidate count. Prints iterations, wall times and their ratio, the
sources of the chosen guesses and the per-problem final-cost agreement with the plain solve.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/teacher_neighbour_warm_start.py
recipes/kuka7_reach.yaml --n 2048 --seeds 512 --candidates 4`` (recipe overrides after it, e.g.
``teacher.warm_start=false``)
"""

from __future__ import annotations

import argparse
import time

import torch

from torchrl_veronica.config import load_config
from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import NeighbourWarmStart, make_solver
from torchrl_veronica.training import derive_seed


def _line(name, out, wall, ref=None):
    it = out["iterations"].double()
    text = (
        f"{name:28s} wall {wall:7.1f} s  iterations sum {int(it.sum()):6d} mean {it.mean():5.2f} "
        f"max {int(it.max()):3d}  converged {int(out['converged'].sum())}/{it.numel()}"
    )
    if ref is not None:
        rel = (out["cost"].double() - ref["cost"].double()) / (1.0 + ref["cost"].double().abs())
        text += (
            f"  cost vs plain (J - J_plain)/(1 + |J_plain|): median {rel.median():+.1e} "
            f"min {rel.min():+.1e} max {rel.max():+.1e}, |.| < 1e-4: "
            f"{int((rel.abs() < 1e-4).sum())}/{it.numel()}"
        )
    print(text, flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("recipe")
    p.add_argument("--n", type=int, default=1024)
    p.add_argument("--seeds", type=int, default=256)
    p.add_argument("--candidates", default="1,4")
    p.add_argument("overrides", nargs="*", help="recipe overrides, e.g. teacher.warm_start=false")
    args = p.parse_intermixed_args()
    torch.set_num_threads(1)
    cfg = load_config(args.recipe, args.overrides)
    task = make_task(cfg.task.name, **cfg.task.options)
    gen = torch.Generator().manual_seed(derive_seed(cfg.seed, "train_initial_conditions"))
    initial = task.sample(args.n, generator=gen)
    x0, goal = initial["state"], task.goal_state(initial["goal"])
    print(
        f"{cfg.task.name}: N = {args.n}, T = {task.horizon}, {task.dtype}, teacher "
        f"max_iterations {cfg.teacher.max_iterations}, tolerance {cfg.teacher.tolerance}, "
        f"warm_start {cfg.teacher.warm_start}",
        flush=True,
    )
    t0 = time.perf_counter()
    plain = make_solver(task, cfg.teacher).solve(x0, x_goal=goal)
    wall_plain = time.perf_counter() - t0
    _line("plain", plain, wall_plain)
    for k in (int(c) for c in args.candidates.split(",")):
        solver = NeighbourWarmStart(make_solver(task, cfg.teacher), args.seeds, candidates=k)
        t0 = time.perf_counter()
        out = solver.solve(x0, x_goal=goal)
        wall = time.perf_counter() - t0
        _line(f"nearest seeds={args.seeds} k={k}", out, wall, plain)
        src = solver.last_sources
        rest = src != -1
        it, itp = out["iterations"][rest].double(), plain["iterations"][rest].double()
        print(
            f"    wall ratio nearest/plain {wall / wall_plain:.3f}; iterations ratio "
            f"{out['iterations'].sum() / plain['iterations'].sum():.3f} (non-seed problems: "
            f"mean {it.mean():.2f} vs plain {itp.mean():.2f}); guesses from a neighbour "
            f"{int((src >= 0).sum())}, plain guess kept {int((src == -2).sum())}; timings "
            + ", ".join(f"{n} {t:.1f} s" for n, t in solver.last_timings.items()),
            flush=True,
        )


if __name__ == "__main__":
    main()
