"""BoxDDP on kuka5_reach: zero controls vs a gravity-compensation + PD warm start.

Side by side in one process, 4 sampled problems (seed 0), ``max_iterations=100``,
``tolerance=1e-6``. The warm start ``KukaReachTask.initial_actions`` (which
``BoxDDP(warm_start=...)`` calls with ``(x0, x_goal)``) rolls out
``τ = g(q) + H(q) (k_p (q_goal − q) − k_d q̇)`` on the model, clipped to the torque limits;
the warm-started solve also uses the control-space Levenberg–Marquardt schedule.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/teacher_kuka5_warm_start.py``
"""

from __future__ import annotations

import time

import torch

from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import BoxDDP, QuadraticCost


def main(n: int = 4) -> None:
    torch.set_num_threads(1)
    task = make_task("kuka5_reach")
    init = task.sample(n, generator=torch.Generator().manual_seed(0))
    x0, x_goal = init["state"], task.goal_state(init["goal"])
    cost = QuadraticCost(task.Q, task.R, task.Qf)
    settings = {
        "zeros/state": {},
        "pd+gravity/control": dict(
            regularization="control",
            mu_init=1e-2,
            warm_start=task.initial_actions,
        ),
    }
    for name, kw in settings.items():
        ddp = BoxDDP(task.dynamics, cost, task.horizon, max_iterations=100, tolerance=1e-6, **kw)
        t0 = time.perf_counter()
        out = ddp.solve(x0, x_goal=x_goal)
        wall = time.perf_counter() - t0
        err = task.task_error(out["state"][:, -1], init["goal"])
        print(
            f"{name:20s} wall {wall:6.1f} s  iterations {out['iterations'].tolist()}  converged "
            f"{out['converged'].tolist()}  end-effector error (m) "
            f"{[round(e, 4) for e in err.tolist()]}"
        )


if __name__ == "__main__":
    main()
