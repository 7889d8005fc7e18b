"""Teacher throughput at equal cores: batched BoxDDP vs Crocoddyl SolverBoxFDDP on kuka7_reach.

Trajectories solved per second, ours at several batch sizes B against Crocoddyl on the same
problems, measured fairly:

* equal cores: torch runs ``--threads N`` threads; Crocoddyl runs N worker processes (one
  thread each) solving disjoint contiguous shares of its ``--croc-problems`` problems
  (≥ 64) at the same time, its throughput being problems / wall time from a common start
  (a barrier) to the last worker's end;
* interleaved repeats: Crocoddyl is timed before and after each of our measurements (each B
  in turn, every repeat), each ratio against the geometric mean of the two Crocoddyl runs
  around it, so load changes on a shared machine hit both; ratios are summarized (median,
  range) with the load average, per wall second and per CPU second (the processes' own CPU
  time, all threads or workers together: what a loaded shared machine distorts least);
* first calls excluded: ours solves a small batch once before timing, every Crocoddyl worker
  one problem; both first-call times are reported apart;
* B = 1 is latency: ``--b1-solves`` problems solved one at a time, throughput 1 / mean time;
* same final costs: per problem both solved, the relative difference of the final costs
  (median, max, and how many are within ``1e-6``).

The problem is kuka7_reach with zero joint damping (Crocoddyl's free forward dynamics has no
joint damping; everything else is identical: URDF through Pinocchio, quadratic cost, T, dt,
semi-implicit Euler, torque limits). Stopping rules differ: ours stops when the expected
reduction (or the accepted decrease) is below ``tolerance·(1 + |J|)``, Crocoddyl when its
stopping criterion is below ``th_stop``. Both start from the same controls: ``--warm-start
task`` (default) is the task's computed-torque PD guess ``KukaReachTask.initial_actions`` (what
the teacher uses), ``--warm-start gravity`` holds ``q0`` against gravity (a hard start: the arm
drifts with its initial velocity, some problems take 50-100 iterations in both solvers).
Crocoddyl runs in its default ``is_feasible=False`` mode from the rollout (zero gaps: its FDDP
steps are DDP steps); ``BoxDDP``'s defaults follow its rules (unconstrained gains until the
first full step, μ on Q_uu and V_xx from 1e-9).

Usage:
    python benchmarks/teacher_throughput.py [--batch-sizes 1 64 1024] [--threads 1]
        [--repeats 3] [--croc-problems 64] [--b1-solves 8] [--horizon 100]
        [--dtype float64] [--backward-dtype float32] [--device cpu]
        [--warm-start task|gravity]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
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


def _croc_worker(conn, barrier, horizon, x0, x_goal, u_init, tolerance, max_iterations):
    """One Crocoddyl process: build its share of problems, solve the first once (first-call
    time), then on every ``"solve"`` wait at the barrier and solve the whole share."""
    import crocoddyl

    task = make_task("kuka7_reach", joint_damping=0.0, horizon=horizon)
    problems = [crocoddyl_problem(task, x0[i], x_goal[i]) for i in range(x0.shape[0])]

    def solve_one(i):
        problems[i].nthreads = 1  # its OpenMP default spins badly on a shared CPU
        solver = crocoddyl.SolverBoxFDDP(problems[i])
        solver.th_stop = tolerance
        us = list(u_init[i])
        converged = solver.solve(problems[i].rollout(us), us, max_iterations, False)
        # solver.iter is the 0-based index of the iteration it stopped in: count backward
        # passes like ours (iterations[i] of BoxDDP)
        return solver.cost, solver.iter + 1 if converged else solver.iter

    t = time.perf_counter()
    solve_one(0)
    conn.send(time.perf_counter() - t)
    while conn.recv() == "solve":
        barrier.wait()
        t0 = time.perf_counter()  # CLOCK_MONOTONIC: comparable across processes
        c0 = time.process_time()
        res = [solve_one(i) for i in range(x0.shape[0])]
        cpu = time.process_time() - c0
        conn.send((t0, time.perf_counter(), cpu, [c for c, _ in res], [n for _, n in res]))


class CrocoddylPool:
    """``n`` Crocoddyl processes, each solving a disjoint contiguous share of the problems."""

    def __init__(self, n, horizon, x0, x_goal, u_init, tolerance, max_iterations):
        ctx = mp.get_context("spawn")
        self.barrier = ctx.Barrier(n)
        shares = np.array_split(np.arange(x0.shape[0]), n)
        self.conns, self.procs = [], []
        for share in shares:
            a, b = ctx.Pipe()
            args = (b, self.barrier, horizon, x0[share], x_goal[share], u_init[share])
            p = ctx.Process(target=_croc_worker, args=(*args, tolerance, max_iterations))
            p.start()
            self.conns.append(a)
            self.procs.append(p)
        self.first_call = [c.recv() for c in self.conns]

    def solve(self):
        """``(problems per second, per CPU second, costs, iterations)`` of one timed solve of
        all problems (CPU seconds summed over the workers)."""
        for c in self.conns:
            c.send("solve")
        out = [c.recv() for c in self.conns]
        wall = max(o[1] for o in out) - min(o[0] for o in out)
        cpu = sum(o[2] for o in out)
        costs = np.concatenate([o[3] for o in out])
        iters = np.concatenate([o[4] for o in out])
        return costs.size / wall, costs.size / cpu, costs, iters

    def close(self):
        for c in self.conns:
            c.send("stop")
        for p in self.procs:
            p.join()


def solve_ours(ddp, x0, u_init, x_goal, B, b1_solves, sync):
    """``(trajectories per second, per CPU second, costs, iterations)``; B = 1 solves
    ``b1_solves`` problems one at a time (latency), otherwise one batch of B. CPU seconds are
    this process's, all torch threads together."""
    n = b1_solves if B == 1 else 1
    size = 1 if B == 1 else B
    costs, iters, elapsed, cpu = [], [], 0.0, 0.0
    for i in range(n):
        sl = slice(i * size, (i + 1) * size)
        sync()
        t, c = time.perf_counter(), time.process_time()
        out = ddp.solve(x0[sl], u_init=u_init[sl], x_goal=x_goal[sl])
        sync()
        elapsed += time.perf_counter() - t
        cpu += time.process_time() - c
        costs.append(out["cost"])
        iters.append(out["iterations"])
    return n * size / elapsed, n * size / cpu, torch.cat(costs), torch.cat(iters)


def _summary(values):
    return f"{statistics.median(values):.3g} [{min(values):.3g}, {max(values):.3g}]"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 64, 1024])
    p.add_argument("--threads", type=int, default=1, help="torch threads = Crocoddyl processes")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--croc-problems", type=int, default=64)
    p.add_argument("--b1-solves", type=int, default=8)
    p.add_argument("--horizon", type=int, default=100)
    p.add_argument("--max-iterations", type=int, default=100)
    p.add_argument("--tolerance", type=float, default=1e-6)
    p.add_argument("--dtype", choices=["float32", "float64"], default="float64")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--warm-start", choices=["gravity", "task"], default="task")
    p.add_argument(
        "--backward-dtype",
        choices=["float32", "float64"],
        default=None,
        help="BoxDDP(backward_dtype=...): linearization and backward pass in this dtype",
    )
    args = p.parse_args()
    if args.croc_problems < 64:
        p.error(
            f"--croc-problems must be >= 64 (a fair sample of problems), got {args.croc_problems}"
        )
    torch.set_num_threads(args.threads)
    cuda = args.device.startswith("cuda")

    def sync():
        if cuda:
            torch.cuda.synchronize()

    dtype = getattr(torch, args.dtype)
    task = make_task("kuka7_reach", joint_damping=0.0, horizon=args.horizon)
    dyn = task.dynamics.to(dtype=dtype, device=args.device)
    n_all = max(max(args.batch_sizes), args.croc_problems, args.b1_solves)
    init = task.sample(n_all, generator=torch.Generator().manual_seed(args.seed))
    x0_all = init["state"].to(dtype=torch.float64)
    xg_all = task.goal_state(init["goal"]).to(dtype=torch.float64)
    if args.warm_start == "gravity":
        u_init_all = gravity_warm_start(task, x0_all)
    else:
        u_init_all = task.initial_actions(x0_all, xg_all).double()
    cost = QuadraticCost(task.Q, task.R, task.Qf)
    backward_dtype = None if args.backward_dtype is None else getattr(torch, args.backward_dtype)
    ddp = BoxDDP(
        dyn, cost, args.horizon, max_iterations=args.max_iterations, tolerance=args.tolerance,
        backward_dtype=backward_dtype,
    )  # fmt: skip
    x0, xg, u0 = (t.to(dtype=dtype, device=args.device) for t in (x0_all, xg_all, u_init_all))
    sync()
    t = time.perf_counter()
    ddp.solve(x0[:2], u_init=u0[:2], x_goal=xg[:2])
    sync()
    ours_first = time.perf_counter() - t

    try:
        import crocoddyl
    except ImportError:
        crocoddyl = None
    print(
        f"kuka7_reach (zero damping), T={args.horizon}, dt={task.dt}, ours in {args.dtype} "
        f"(backward pass in {args.backward_dtype or args.dtype}) on "
        f"{args.device} with {torch.get_num_threads()} torch thread(s); Crocoddyl SolverBoxFDDP "
        f"(float64) in {args.threads} process(es) of 1 thread on {args.croc_problems} problems; "
        f"tolerance {args.tolerance}, warm start: {args.warm_start}, {args.repeats} interleaved "
        f"repeats; load average at start {' '.join(f'{v:.1f}' for v in _loadavg())}"
    )
    print(f"first calls (excluded): ours {ours_first:.2f} s (B=2)", end="")
    pool = None
    if crocoddyl is not None:
        n = args.croc_problems
        pool = CrocoddylPool(
            args.threads, args.horizon, x0_all[:n].numpy(), xg_all[:n].numpy(),
            u_init_all[:n].numpy(), args.tolerance, args.max_iterations,
        )  # fmt: skip
        print(f", Crocoddyl {_summary(pool.first_call)} s per worker (one problem)")
    else:
        print("; Crocoddyl not installed: ours only")
    rates = {B: [] for B in args.batch_sizes}
    ratios = {B: [] for B in args.batch_sizes}
    cpu_ratios = {B: [] for B in args.batch_sizes}
    croc_rates, croc_cpu, results = [], [], {}
    try:
        for rep in range(args.repeats):
            # Crocoddyl is timed between every two of our measurements: each ratio uses the
            # Crocoddyl runs just before and after (geometric mean), so load changes on a
            # shared machine hit both.
            c_before = cc_before = None
            if pool is not None:
                c_before, cc_before, c_costs, c_iters = pool.solve()
                croc_rates.append(c_before)
                croc_cpu.append(cc_before)
            for B in args.batch_sizes:
                rate, cpu_rate, costs, iters = solve_ours(ddp, x0, u0, xg, B, args.b1_solves, sync)
                rates[B].append(rate)
                if pool is not None:
                    c_after, cc_after, c_costs, c_iters = pool.solve()
                    croc_rates.append(c_after)
                    croc_cpu.append(cc_after)
                    ratios[B].append(rate / (c_before * c_after) ** 0.5)
                    cpu_ratios[B].append(cpu_rate / (cc_before * cc_after) ** 0.5)
                    c_before, cc_before = c_after, cc_after
                    print(
                        f"  B={B}: {rate:.3g} trajectories/s, {cpu_rate:.3g} per CPU second; "
                        f"ratios {ratios[B][-1]:.3g} (wall), {cpu_ratios[B][-1]:.3g} (CPU)",
                        flush=True,
                    )
                results[B] = (costs.double().cpu().numpy(), iters.cpu().numpy())
            line = " ".join(f"B={B}: {rates[B][-1]:.1f}" for B in args.batch_sizes)
            n_c = len(args.batch_sizes) + 1
            croc_line = (
                f"Crocoddyl {' '.join(f'{c:.1f}' for c in croc_rates[-n_c:])}, "
                if pool is not None
                else ""
            )
            print(f"repeat {rep + 1}: {croc_line}ours {line} trajectories/s", flush=True)
    finally:
        if pool is not None:
            pool.close()
    print(f"load average at end {' '.join(f'{v:.1f}' for v in _loadavg())}")
    if pool is not None:
        print(
            f"Crocoddyl: {_summary(croc_rates)} trajectories/s, {_summary(croc_cpu)} per CPU "
            f"second (median [min, max] over its runs), mean {c_iters.mean():.2f} iterations "
            f"(max {c_iters.max()})"
        )
    header = f"{'B':>6} {'ours traj/s':>22} {'wall ratio':>24} {'CPU-time ratio':>24}"
    header += f" {'iters mean/max':>15}"
    header += f" {'|ΔJ|/J median':>14} {'max':>9} {'≤1e-6':>9}" if pool is not None else ""
    print(header)
    for B in args.batch_sizes:
        costs, iters = results[B]
        row = f"{B:>6} {_summary(rates[B]):>22} "
        row += f"{_summary(ratios[B]) if ratios[B] else 'n/a':>24} "
        row += f"{_summary(cpu_ratios[B]) if cpu_ratios[B] else 'n/a':>24} "
        row += f"{f'{iters.mean():.2f}/{iters.max()}':>15}"
        if pool is not None:
            m = min(costs.size, c_costs.size)
            rel = np.abs(costs[:m] - c_costs[:m]) / np.abs(c_costs[:m])
            row += f" {np.median(rel):>14.2e} {rel.max():>9.2e} {f'{(rel <= 1e-6).sum()}/{m}':>9}"
        print(row)
    print(
        "ratios: ours / Crocoddyl timed just before and after, in trajectories per wall second "
        "and per CPU second (all threads or processes; less sensitive to other load on a "
        "shared machine); costs: the problems both solved (the first min(B, croc problems); "
        "B=1: the b1 solves)."
    )


def _loadavg():
    try:
        import os

        return os.getloadavg()
    except OSError:
        return (float("nan"),) * 3


if __name__ == "__main__":
    main()
