"""Teacher throughput: batched BoxDDP vs Crocoddyl SolverBoxFDDP on kuka7_reach.

Trajectories solved per second at several batch sizes B, against Crocoddyl solving the same
problems one after another with the same tolerance (``th_stop``), printed side by side with the
final costs. To keep the run short, Crocoddyl solves only the first ``--croc-solves`` problems
and its throughput is extrapolated from the mean time per trajectory (said in the output).

The problem is kuka7_reach with zero joint damping (Crocoddyl's free forward dynamics has no
joint damping; everything else is identical: URDF through Pinocchio, quadratic cost, T, dt,
semi-implicit Euler, torque limits). Stopping rules differ: ours stops when the expected
reduction (or the accepted decrease) is below ``tolerance·(1 + |J|)``, Crocoddyl when its
stopping criterion is below ``th_stop``. Both start from the same controls (a zero-torque
start lets the undamped arm fall and diverge over T = 100 steps): ``--warm-start gravity``
holds ``q0`` against gravity (the arm then drifts with its initial velocity: a hard start,
some problems take 50-100 iterations in both solvers), ``--warm-start task`` is the task's
computed-torque PD guess ``KukaReachTask.initial_actions`` (what the teacher uses).
Crocoddyl runs in its default ``is_feasible=False`` mode: from a rollout the gaps are zero, so
its FDDP steps are DDP steps, but until a full step is accepted its backward pass uses
unconstrained gains (controls clamped in the forward pass). ``BoxDDP``'s default
``box_gains="after_full_step"`` follows the same rule, and its default Levenberg-Marquardt
schedule is Crocoddyl's (μ on Q_uu and V_xx, from 1e-9): both take about the same number of
iterations here and reach the same costs.

Usage:
    python benchmarks/teacher_throughput.py [--batch-sizes 1 64 1024] [--horizon 100]
        [--max-iterations 100] [--tolerance 1e-6] [--croc-solves 8] [--dtype float64]
        [--device cpu] [--warm-start gravity|task]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import BoxDDP, QuadraticCost


def crocoddyl_problem(task, x0, x_goal):
    """The Crocoddyl twin of ``task`` from ``x0`` to ``x_goal`` (numpy arrays)."""
    import crocoddyl
    import pinocchio

    model = pinocchio.buildModelFromUrdf(task.dynamics.urdf_path)
    state = crocoddyl.StateMultibody(model)
    actuation = crocoddyl.ActuationModelFull(state)
    dt, nu = task.dt, state.nv
    q_w, r_w, qf_w = (np.diag(m.double().cpu().numpy()) for m in (task.Q, task.R, task.Qf))

    def costs(xw, uw, scale):
        # Euler scales running costs by dt; WeightedQuad is ½ rᵀWr.
        c = crocoddyl.CostModelSum(state, nu)
        res = crocoddyl.ResidualModelState(state, x_goal, nu)
        act = crocoddyl.ActivationModelWeightedQuad(2 * xw / scale)
        c.addCost("x", crocoddyl.CostModelResidual(state, act, res), 1.0)
        if uw is not None:
            act = crocoddyl.ActivationModelWeightedQuad(2 * uw / scale)
            res = crocoddyl.ResidualModelControl(state, nu)
            c.addCost("u", crocoddyl.CostModelResidual(state, act, res), 1.0)
        return c

    fwd = crocoddyl.DifferentialActionModelFreeFwdDynamics
    running = crocoddyl.IntegratedActionModelEuler(fwd(state, actuation, costs(q_w, r_w, dt)), dt)
    running.u_lb = task.control_low.double().cpu().numpy()
    running.u_ub = task.control_high.double().cpu().numpy()
    terminal = crocoddyl.IntegratedActionModelEuler(fwd(state, actuation, costs(qf_w, None, 1)), 0)
    return crocoddyl.ShootingProblem(x0, [running] * task.horizon, terminal)


def gravity_warm_start(task, x0: torch.Tensor) -> torch.Tensor:
    """``u_init [B, T, nu]``: the torques holding ``q0`` against gravity, at every step (a zero
    torque start lets the undamped arm fall for T steps, which diverges)."""
    nq = task.dynamics.model.nq
    g = task.dynamics.model.gravity_torques(x0[:, :nq])
    g = torch.maximum(torch.minimum(g, task.control_high.to(g)), task.control_low.to(g))
    return g.unsqueeze(1).expand(-1, task.horizon, -1).contiguous()


def solve_crocoddyl(task, x0, x_goal, u_init, tolerance, max_iterations, threads=1):
    """Solve each problem in turn; return (seconds per trajectory, costs, iterations)."""
    import crocoddyl

    costs, iters, elapsed = [], [], 0.0
    for i in range(x0.shape[0]):
        problem = crocoddyl_problem(task, x0[i], x_goal[i])
        problem.nthreads = threads  # its OpenMP default spins badly on a shared CPU
        solver = crocoddyl.SolverBoxFDDP(problem)
        solver.th_stop = tolerance
        us = list(u_init[i])
        xs = problem.rollout(us)
        t = time.perf_counter()
        converged = solver.solve(xs, us, max_iterations, False)
        elapsed += time.perf_counter() - t
        costs.append(solver.cost)
        # solver.iter is the 0-based index of the iteration it stopped in: count backward
        # passes like ours (iterations[i] of BoxDDP)
        iters.append(solver.iter + 1 if converged else solver.iter)
    return elapsed / x0.shape[0], np.array(costs), np.array(iters)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 64, 1024])
    p.add_argument("--horizon", type=int, default=100)
    p.add_argument("--max-iterations", type=int, default=100)
    p.add_argument("--tolerance", type=float, default=1e-6)
    p.add_argument("--croc-solves", type=int, default=8)
    p.add_argument("--dtype", choices=["float32", "float64"], default="float64")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--croc-threads", type=int, default=1)
    p.add_argument("--warm-start", choices=["gravity", "task"], default="gravity")
    args = p.parse_args()

    dtype = getattr(torch, args.dtype)
    task = make_task("kuka7_reach", joint_damping=0.0, horizon=args.horizon)
    dyn = task.dynamics.to(dtype=dtype, device=args.device)
    init = task.sample(max(args.batch_sizes), generator=torch.Generator().manual_seed(args.seed))
    x0_all = init["state"].to(dtype=dtype, device=args.device)
    xg_all = task.goal_state(init["goal"]).to(dtype=dtype, device=args.device)
    if args.warm_start == "gravity":
        u_init_all = gravity_warm_start(task, x0_all)
    else:
        u_init_all = task.initial_actions(x0_all, xg_all).to(dtype=dtype, device=args.device)
    cost = QuadraticCost(task.Q, task.R, task.Qf)
    ddp = BoxDDP(
        dyn, cost, args.horizon, max_iterations=args.max_iterations, tolerance=args.tolerance
    )
    try:
        import crocoddyl  # noqa: F401

        have_croc = True
    except ImportError:
        have_croc = False

    print(
        f"kuka7_reach (zero damping), T={args.horizon}, dt={task.dt}, {args.dtype} on "
        f"{args.device}, torch threads={torch.get_num_threads()}, tolerance={args.tolerance}, "
        f"warm start: {args.warm_start}"
    )
    n_croc = min(args.croc_solves, max(args.batch_sizes))
    croc = None
    if have_croc:
        x0n = x0_all[:n_croc].double().cpu().numpy()
        xgn = xg_all[:n_croc].double().cpu().numpy()
        u0n = u_init_all[:n_croc].double().cpu().numpy()
        sec, c_costs, c_iters = solve_crocoddyl(
            task, x0n, xgn, u0n, args.tolerance, args.max_iterations, args.croc_threads
        )
        croc = (sec, c_costs, c_iters)
        print(
            f"Crocoddyl BoxFDDP: {n_croc} problems solved one after another, "
            f"{args.croc_threads} thread(s), {sec * 1e3:.1f} ms/trajectory "
            f"(mean {c_iters.mean():.1f} iterations); "
            f"throughput extrapolated as 1/(time per trajectory)."
        )
    header = (
        f"{'B':>6} {'ours traj/s':>12} {'croc traj/s':>12} {'ratio':>8} "
        f"{'ours iters':>10} {'ms/iter':>9} {'ours cost*':>12} {'croc cost*':>12} "
        f"{'cost ratio':>10}"
    )
    print(header)
    for B in args.batch_sizes:
        if args.device.startswith("cuda"):
            torch.cuda.synchronize()
        t = time.perf_counter()
        out = ddp.solve(x0_all[:B], u_init=u_init_all[:B], x_goal=xg_all[:B])
        if args.device.startswith("cuda"):
            torch.cuda.synchronize()
        el = time.perf_counter() - t
        ours_rate = B / el
        m = min(B, n_croc)
        ours_cost = float(out["cost"][:m].double().mean())
        iters = float(out["iterations"].double().mean())
        per_iter = 1e3 * el / max(int(out["iterations"].max()), 1)
        if croc is not None:
            croc_rate = 1.0 / croc[0]
            croc_cost = float(croc[1][:m].mean())
            print(
                f"{B:>6} {ours_rate:>12.2f} {croc_rate:>12.2f} {ours_rate / croc_rate:>8.3f} "
                f"{iters:>10.1f} {per_iter:>9.1f} {ours_cost:>12.4f} {croc_cost:>12.4f} "
                f"{ours_cost / croc_cost:>10.5f}"
            )
        else:
            print(
                f"{B:>6} {ours_rate:>12.2f} {'n/a':>12} {'n/a':>8} {iters:>10.1f} {per_iter:>9.1f} "
                f"{ours_cost:>12.4f}"
            )
    print(f"* mean final cost over the first min(B, {n_croc}) problems (the ones both solved).")
    print("ms/iter: wall time of our batched solve divided by its largest iteration count.")


if __name__ == "__main__":
    main()
