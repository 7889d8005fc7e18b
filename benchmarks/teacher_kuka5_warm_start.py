"""BoxDDP on kuka5_reach: zero controls vs a gravity-compensation + PD warm start.

Side by side in one process, 4 sampled problems (seed 0), ``max_iterations=100``,
``tolerance=1e-6``. The warm start (a prototype for ``KukaReachTask.initial_actions``, which
``BoxDDP(warm_start=...)`` would call with ``(x0, x_goal)``) rolls out
``τ = g(q) + H(q) (k_p (q_goal − q) − k_d q̇)`` on the model, clipped to the torque limits;
the warm-started solve also uses the control-space Levenberg–Marquardt schedule.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/teacher_kuka5_warm_start.py``
"""

from __future__ import annotations

import time

import torch

from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import BoxDDP, QuadraticCost


def pd_gravity_actions(task, x0, x_goal, kp: float = 30.0, kd: float = 8.0) -> torch.Tensor:
    """Controls ``[B, T, nu]`` of computed-torque PD towards ``x_goal`` rolled out on the model."""
    dyn = task.dynamics
    nq = dyn.nq
    low, high = dyn.control_low.to(x0), dyn.control_high.to(x0)
    x, us = x0, []
    for _ in range(task.horizon):
        q, qd = x[:, :nq], x[:, nq:]
        acc = kp * (x_goal[:, :nq] - q) - kd * qd
        tau = dyn.model.gravity_torques(q) + (dyn.model.mass_matrix(q) @ acc.unsqueeze(-1))[..., 0]
        u = torch.maximum(torch.minimum(tau, high), low)
        us.append(u)
        x = dyn.step(x, u)
    return torch.stack(us, 1)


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
            warm_start=lambda x, g: pd_gravity_actions(task, x, g),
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
