"""BoxDDP iterations and wall time on cart-pole swing-up: zero controls vs the task's warm start.

Side by side in one process, 32 sampled problems (seed 0), ``max_iterations=300``,
``tolerance=1e-5``:

* ``zeros/default``: zero initial controls, ``BoxDDP``'s defaults (Crocoddyl's rules);
* ``zeros/control``: zero initial controls, control-space LM, ``μ₀ = 1e-2``;
* ``warm/control``: :meth:`CartPoleSwingUpTask.initial_actions` (energy-pumping swing-up +
  upright LQR) as initial guess, control-space LM, ``μ₀ = 1e-2``, box-QP gains from the start
  (the cart-pole recipes' teacher).

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/teacher_cartpole_iterations.py``
"""

from __future__ import annotations

import time

import torch

from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import BoxDDP, QuadraticCost


def main(n: int = 32) -> None:
    torch.set_num_threads(1)
    task = make_task("cartpole_swingup")
    init = task.sample(n, generator=torch.Generator().manual_seed(0))
    cost = QuadraticCost(task.Q, task.R, task.Qf)
    settings = {
        "zeros/default": dict(),
        "zeros/control": dict(regularization="control", mu_init=1e-2),
        "warm/control": dict(
            regularization="control",
            mu_init=1e-2,
            box_gains="always",
            warm_start=task.initial_actions,
        ),
    }
    base = None
    for name, kw in settings.items():
        ddp = BoxDDP(task.dynamics, cost, task.horizon, max_iterations=300, tolerance=1e-5, **kw)
        t0 = time.perf_counter()
        out = ddp.solve(init["state"], x_goal=task.goal_state(init["goal"]))
        wall = time.perf_counter() - t0
        it = out["iterations"].float()
        err = task.task_error(out["state"][:, -1], init["goal"])
        base = wall if base is None else base
        print(
            f"{name:14s} wall {wall:6.1f} s ({wall / base:4.2f}x)  iterations mean "
            f"{it.mean():6.1f} median {it.median():5.0f} max {it.max():4.0f}  converged "
            f"{int(out['converged'].sum())}/{n}  cost mean {out['cost'].mean():8.1f}  tip error "
            f"median {err.median():.3f} max {err.max():.3f} m"
        )


if __name__ == "__main__":
    main()
