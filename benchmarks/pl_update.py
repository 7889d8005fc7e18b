"""The primal PL update (eq. xr_update_main): Gauss–Newton, exact Newton and ``auto`` (Gauss–Newton,
then Newton for the samples it leaves), side by side.

For each task: N trajectories of horizon T are solved by box-DDP (the first primal TO update),
the recipe's policy (kuka3: 2×64 MLP; kuka7: the paper's 3×256 residual MLP, both standardized)
is fitted to them by plain BC for a few epochs (so its residuals are those of a trained
policy, as in ADMM), and then the same PL update (ρx = 10, ρu = 1, the paper's 1/N, tolerance
1e-5 as in the recipes) is solved by both methods from the same variables, interleaved
``--repeats`` times. Reported: median wall time, iterations, the final ``max ‖∇g‖`` and how far
the two solutions are apart against the size of the PL step (``max |X^PL − X^TO|``).

``--run RUN_DIR`` instead takes a finished run's first TO solve (``checkpoints/initial.pt``) and
its ``--variant``'s iteration-1 policy (the PL update that run did first, in the recipe's
settings: ρ, tolerance, action units), and adds Gauss–Newton capped at ``--caps`` iterations.

Usage:
    python benchmarks/pl_update.py [--tasks kuka3_reach,kuka7_reach] [--n 8] [--horizon 50]
    python benchmarks/pl_update.py --run runs/kuka7 --variant none [--caps 1,2,3,5]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict

from torchrl_veronica.modules import make_policy, standardization_stats
from torchrl_veronica.objectives import BehaviorCloningLoss
from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import ADMMTeacher, BoxDDP, QuadraticCost

METHODS = ("newton", "gauss_newton", "auto")
#: the recipes' networks (recipes/kuka3_reach.yaml, recipes/kuka7_reach.yaml)
NETWORKS = {"kuka3_reach": ("mlp", [64, 64]), "kuka7_reach": ("residual_mlp", [256, 256, 256])}


def _fitted_policy(task, demos: TensorDict, kind: str, hidden: list[int], epochs: int):
    torch.manual_seed(0)
    obs = demos["observation"].flatten(0, 1).float()
    act = demos["action"].flatten(0, 1).float()
    o_loc, o_scale = standardization_stats(obs)
    a_loc, a_scale = standardization_stats(act)
    policy = make_policy(
        kind, obs.shape[-1], act.shape[-1], hidden=hidden, normalize=True,
        obs_loc=o_loc, obs_scale=o_scale, action_loc=a_loc, action_scale=a_scale,
    ).to(obs.dtype)  # fmt: skip
    loss = BehaviorCloningLoss(policy)
    torch.manual_seed(0)
    opt = torch.optim.Adam(policy.parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(0)
    data = TensorDict(observation=obs, action=act, batch_size=[obs.shape[0]])
    for _ in range(epochs):
        for idx in torch.randperm(obs.shape[0], generator=g).split(256):
            opt.zero_grad()
            loss(data[idx])["loss_bc"].backward()
            opt.step()
    return policy


def _run_setup(run_dir: str, variant: str):
    """The teacher after a run's first solve and the variant's iteration-1 policy."""
    from pathlib import Path

    from torchrl_veronica._utils import load_checkpoint
    from torchrl_veronica.config import load_config
    from torchrl_veronica.pipeline import build_policy, variant_teacher
    from torchrl_veronica.run import run_task

    run = Path(run_dir)
    cfg = load_config(run / "config.yaml")
    task = run_task(cfg)
    shared = load_checkpoint(run / "checkpoints" / "initial.pt")
    final = load_checkpoint(run / "checkpoints" / variant / "final.pt")
    policy = build_policy(cfg, task, shared.get("normalization"))
    policy.load_state_dict(final["iteration_policies"][1])
    teacher = variant_teacher(cfg, task, policy)  # the chain's teacher, as the run built it
    teacher.reset(shared["initial"])
    teacher.load_state_dict(shared["teacher"])
    return f"{cfg.task.name} ({run.name}, {variant})", teacher, policy


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--tasks", default="kuka3_reach,kuka7_reach")
    p.add_argument("--n", type=int, default=8, help="trajectories")
    p.add_argument("--horizon", type=int, default=50)
    p.add_argument("--epochs", type=int, default=30, help="BC epochs before the PL update")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--run", default=None, help="a finished run folder (see above)")
    p.add_argument("--variant", default="none")
    p.add_argument("--caps", default="1,2,3,5", help="Gauss–Newton iteration caps (--run)")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    print(f"N = {args.n}, T = {args.horizon}, {args.threads} thread(s), median of {args.repeats}")
    print(
        "| task | method | wall (s) | µs per sample | iterations | max ‖∇g‖ | "
        "max |X^PL − X^PL(newton)| | max |U^PL − U^PL(newton)| | PL step max |X^PL − X^TO| |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    setups = []
    if args.run is not None:
        setups.append(_run_setup(args.run, args.variant))
        methods = [*METHODS, *(f"gauss_newton@{c}" for c in args.caps.split(","))]
    else:
        methods = list(METHODS)
    for name in [] if args.run is not None else args.tasks.split(","):
        task = make_task(name, horizon=args.horizon, position_weight=100.0)
        solver = BoxDDP(
            task.dynamics, QuadraticCost(task.Q, task.R, task.Qf), args.horizon, tolerance=1e-6
        )
        teacher = ADMMTeacher(task, solver, rho_x=10.0, rho_u=1.0, pl_tolerance=1e-5)
        teacher.reset(task.sample(args.n, generator=torch.Generator().manual_seed(0)))
        teacher.primal_to_update()
        kind, hidden = NETWORKS.get(name, ("mlp", [64, 64]))
        policy = _fitted_policy(task, teacher.demonstrations(), kind, hidden, args.epochs)
        setups.append((name, teacher, policy))
    for name, teacher, policy in setups:
        start = teacher.variables.clone()
        cap_default = teacher.pl_max_iterations
        times, outs, sols = {}, {}, {}
        for _ in range(args.repeats):
            for method in methods:
                base, _, cap = method.partition("@")
                teacher.pl_method = base
                teacher.pl_max_iterations = int(cap) if cap else cap_default
                teacher.variables = start.clone()
                t = time.perf_counter()
                outs[method] = teacher.primal_pl_update(policy)
                times.setdefault(method, []).append(time.perf_counter() - t)
                sols[method] = teacher.variables.clone()
        step = (sols["newton"]["state_pl"] - start["state_to"]).abs().max()
        samples = start["action_pl"].shape[0] * start["action_pl"].shape[1]
        for method in methods:
            dx = (sols[method]["state_pl"] - sols["newton"]["state_pl"]).abs().max()
            du = (sols[method]["action_pl"] - sols["newton"]["action_pl"]).abs().max()
            wall = statistics.median(times[method])
            o = outs[method]
            ratio = statistics.median(times["newton"]) / wall
            print(
                f"| {name} | {method} | {wall:.3f} ({ratio:.1f}× faster than newton) | "
                f"{wall / samples * 1e6:.0f} | {o['iterations']} | {o['max_grad_norm']:.2e} | "
                f"{float(dx):.2e} | {float(du):.2e} | {float(step):.2e} |"
            )


if __name__ == "__main__":
    main()
