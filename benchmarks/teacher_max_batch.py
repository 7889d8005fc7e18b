"""The first teacher solve in chunks against one continuous batch (``BoxDDP(max_batch=)``).

Side by side in one process, on the recipe's first N training problems (the pipeline's seeded
sampler) with its teacher settings (``make_solver``): the N problems solved in chunks of C
(what ``teacher.chunk_size: C`` does: every chunk iterates until its slowest problem is done)
and in one solve with ``max_batch = C`` (at most C problems iterate at once; a finished
problem's place goes to the next waiting one, so the set pays one straggler tail). Both bound
the per-iteration memory to C problems. Prints wall times, batched iterations (calls),
problem-iterations and the final-cost agreement.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/teacher_max_batch.py recipes/kuka7_reach.yaml
--n 1024 --max-batch 256`` (recipe overrides after it, e.g. ``teacher.max_iterations=50``)
"""

from __future__ import annotations

import argparse
import copy
import os
import time

import torch

from torchrl_veronica.config import load_config
from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import make_solver
from torchrl_veronica.training import derive_seed


def _timed_solve(solver, *args, **kwargs):
    """``(output, wall seconds, [problems per batched iteration])``: the dynamics' ``linearize``
    (once per DDP iteration) is wrapped for the call only."""
    calls = []
    dyn = solver.dynamics
    lin = dyn.linearize
    dyn.linearize = lambda x, u: (calls.append(x.shape[0]), lin(x, u))[1]
    try:
        t0 = time.perf_counter()
        out = solver.solve(*args, **kwargs)
        return out, time.perf_counter() - t0, calls
    finally:
        del dyn.linearize


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recipe")
    ap.add_argument("overrides", nargs="*")
    ap.add_argument("--n", type=int, default=1024)
    ap.add_argument("--max-batch", type=int, default=256)
    args = ap.parse_args(argv)
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    cfg = load_config(args.recipe, args.overrides)
    task = make_task(cfg.task.name, **(cfg.task.options or {}))
    gen = torch.Generator().manual_seed(derive_seed(cfg.seed, "train_initial_conditions"))
    init = task.sample(args.n, generator=gen)
    x0, goal = init.get("state"), task.goal_state(init.get("goal"))
    c = args.max_batch
    print(
        f"{cfg.task.name}: N = {args.n}, T = {task.horizon}, {x0.dtype}, "
        f"{torch.get_num_threads()} torch thread(s), batch bound C = {c}"
    )
    make_solver(task, cfg.teacher).solve(x0[:2], x_goal=goal[:2])  # first-call overhead

    chunked = make_solver(task, cfg.teacher)
    load0 = os.getloadavg()[0]
    wall_c, calls_c, parts = 0.0, [], []
    for i in range(0, args.n, c):
        out, wall, calls = _timed_solve(chunked, x0[i : i + c], x_goal=goal[i : i + c])
        parts.append(out)
        wall_c += wall
        calls_c += calls
    out_c = torch.cat(parts, 0)
    stream_cfg = copy.deepcopy(cfg.teacher)
    stream_cfg.max_batch = c
    out_s, wall_s, calls_s = _timed_solve(make_solver(task, stream_cfg), x0, x_goal=goal)
    load1 = os.getloadavg()[0]

    for name, out, wall, calls in (
        (f"chunks of {c}", out_c, wall_c, calls_c),
        (f"max_batch = {c}", out_s, wall_s, calls_s),
    ):
        it = out.get("iterations")
        print(
            f"  {name:18s} wall {wall:8.1f} s  batched iterations {len(calls):5d}  "
            f"problem-iterations {sum(calls):7d} (sum of iterations {int(it.sum())}, max "
            f"{int(it.max())})  {1e3 * wall / sum(calls):.2f} ms per problem-iteration"
        )
    rel = (out_s["cost"].double() - out_c["cost"].double()) / out_c["cost"].double().abs()
    print(
        f"  wall ratio max_batch / chunks {wall_s / wall_c:.3f}; final costs: |relative "
        f"difference| median {rel.abs().median():.1e}, max {rel.abs().max():.1e}, within 1e-6: "
        f"{int((rel.abs() <= 1e-6).sum())}/{args.n}; load average {load0:.2f} -> {load1:.2f}"
    )


if __name__ == "__main__":
    main()
