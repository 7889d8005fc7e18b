"""Where one box-DDP solve spends its time: dynamics step, linearization, backward pass, box-QPs.

Wraps ``dynamics.step``, ``dynamics.linearize``, ``box_qp`` and ``BoxDDP``'s private stages with
timers (inclusive wall time: ``_closed_loop`` contains the steps of the line-search rollouts,
``_backward`` the box-QPs) and solves kuka7_reach (zero damping, the task's PD warm start) once
after a small warm-up solve. Shares, not absolute times, are what to compare across machines.

Usage:
    python benchmarks/teacher_time_split.py [--batch 256] [--dtype float64] [--horizon 100]
"""

from __future__ import annotations

import argparse
import collections
import time

import torch

import torchrl_veronica.teacher.box_ddp as box_ddp_module
from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import BoxDDP, QuadraticCost


def _timed(obj, name: str, label: str, totals: collections.Counter) -> None:
    f = getattr(obj, name)

    def wrapper(*args, **kwargs):
        t = time.perf_counter()
        try:
            return f(*args, **kwargs)
        finally:
            totals[label] += time.perf_counter() - t

    setattr(obj, name, wrapper)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--dtype", choices=["float32", "float64"], default="float64")
    p.add_argument("--horizon", type=int, default=100)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    task = make_task("kuka7_reach", joint_damping=0.0, horizon=args.horizon)
    dyn = task.dynamics.to(dtype=dtype)
    init = task.sample(args.batch, generator=torch.Generator().manual_seed(0))
    x0 = init["state"].double()
    xg = task.goal_state(init["goal"]).double()
    u0 = task.initial_actions(x0, xg).double()
    x0, xg, u0 = (t.to(dtype) for t in (x0, xg, u0))
    ddp = BoxDDP(dyn, QuadraticCost(task.Q, task.R, task.Qf), args.horizon, tolerance=1e-6)
    ddp.solve(x0[:2], u_init=u0[:2], x_goal=xg[:2])  # first calls, not timed
    totals: collections.Counter = collections.Counter()
    _timed(dyn, "step", "dynamics.step", totals)
    _timed(dyn, "linearize", "dynamics.linearize", totals)
    _timed(box_ddp_module, "box_qp", "box_qp (in _backward)", totals)
    _timed(ddp, "_closed_loop", "_closed_loop (line-search rollouts)", totals)
    _timed(ddp, "_backward", "_backward (incl. box_qp)", totals)
    t = time.perf_counter()
    out = ddp.solve(x0, u_init=u0, x_goal=xg)
    wall = time.perf_counter() - t
    it = out["iterations"]
    print(
        f"kuka7_reach T={args.horizon}, B={args.batch}, {args.dtype}, {args.threads} thread(s): "
        f"{wall:.2f} s, {int(it.sum())} problem-iterations (max {int(it.max())})"
    )
    for label, seconds in totals.most_common():
        print(f"  {label:40s} {seconds:8.2f} s  {100 * seconds / wall:5.1f} %")


if __name__ == "__main__":
    main()
