"""Time per optimizer step of the VERONICA losses, as ratios to plain behaviour cloning.

Issue 2 §4: BC, Gaussian, AR (K=1,3), SAR (K=1,3) and Jacobian on the paper's networks (2×64 MLP
9→3 and the 256-wide ResidualMLP 21→7, batch 4096), measured side by side in one process
(configs interleaved round-robin; on CPU the clock is this process's CPU time, so other load on
a shared machine does not inflate it; best and median over rounds), plus the peak tensor
memory of one SAR step as K grows (CUDA: ``torch.cuda.max_memory_allocated``; CPU: the
profiler's memory events).
Targets: AR(K=1) <= 2.5×, SAR(K=1) <= 4.0× BC.

If the ``higher`` package is importable, a ``higher``-based SAR (the paper's toolchain) is timed
on the same network too; otherwise that row is skipped and says so.

Usage::

    .venv/bin/python benchmarks/loss_overhead.py [--batch 4096] [--rounds 5] [--threads 1]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from torch.profiler import ProfilerActivity

from torchrl_veronica.modules import make_policy
from torchrl_veronica.objectives import BehaviorCloningLoss, VeronicaLoss

PAPER = {"epsilon": 5e-3, "step_size": 5e-3, "init_std": 1e-3, "alpha": 1.0}

CONFIGS = {
    "BC": lambda a: BehaviorCloningLoss(a),
    "Gaussian": lambda a: VeronicaLoss(a, regularizer="gaussian", alpha=1.0, init_std=1e-3),
    "AR K=1": lambda a: VeronicaLoss(a, regularizer="adversarial", num_steps=1, **PAPER),
    "AR K=3": lambda a: VeronicaLoss(a, regularizer="adversarial", num_steps=3, **PAPER),
    "SAR K=1": lambda a: VeronicaLoss(a, regularizer="stackelberg", num_steps=1, **PAPER),
    "SAR K=3": lambda a: VeronicaLoss(a, regularizer="stackelberg", num_steps=3, **PAPER),
    "Jacobian": lambda a: VeronicaLoss(a, regularizer="jacobian", alpha=1.0),
}

NETWORKS = {
    "MLP 2x64 9->3": dict(kind="mlp", in_dim=9, out_dim=3, hidden=(64, 64)),
    "ResidualMLP 3x256 21->7": dict(kind="residual_mlp", in_dim=21, out_dim=7),
}


class _DeltaHolder(torch.nn.Module):
    """δ as the only parameter of a module, for ``higher``'s functional inner loop."""

    def __init__(self, delta: torch.Tensor) -> None:
        super().__init__()
        self.delta = torch.nn.Parameter(delta)


def _higher_sar_step(actor, optimizer, batch, num_steps):
    """SAR step with ``higher`` (differentiable SGD on δ), mirroring the paper's code path."""
    import higher

    net = actor.module
    obs, expert = batch["observation"], batch["action"]
    optimizer.zero_grad(set_to_none=True)
    clean = net(obs)
    delta = (torch.randn_like(obs) * PAPER["init_std"]).requires_grad_()
    holder = _DeltaHolder(delta)
    inner = torch.optim.SGD(holder.parameters(), lr=PAPER["step_size"])
    with higher.innerloop_ctx(holder, inner, copy_initial_weights=True) as (fholder, diffopt):
        for _ in range(num_steps):
            r = (clean - net(obs + fholder.delta)).pow(2).sum()
            diffopt.step(-r)  # ascent (projection omitted: higher has no projected step)
        d = fholder.delta
        loss = (clean - expert).pow(2).sum(-1).mean() + (clean - net(obs + d)).pow(2).sum(-1).mean()
        loss.backward()
    optimizer.step()


def _higher_problem() -> str | None:
    """``None`` if ``higher`` imports and runs one differentiable step here, else why not."""
    try:
        import higher
    except ImportError:
        return "the `higher` package is not installed"
    try:
        holder = torch.nn.Linear(1, 1)
        inner = torch.optim.SGD(holder.parameters(), lr=0.1)
        with higher.innerloop_ctx(holder, inner) as (fmodel, diffopt):
            diffopt.step(fmodel(torch.ones(1, 1)).sum())
    except Exception as err:
        version = getattr(higher, "__version__", "?")
        return f"higher {version} fails with torch {torch.__version__}: {err!r}"
    return None


def _step(loss_module, optimizer, batch):
    optimizer.zero_grad(set_to_none=True)
    out = loss_module(batch)
    total = sum(v for k, v in out.items() if k.startswith("loss_"))
    total.backward()
    optimizer.step()


def _peak_alloc_mib(fn) -> float:
    """Peak of tensor memory allocated while ``fn`` runs, from the profiler's memory events.

    Running sum of each op's net allocation in start order (op granularity), minus the start.
    Works on CPU, where torch keeps no allocator statistics.
    """
    with torch.profiler.profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        fn()
    current = peak = 0
    for event in sorted(prof.events(), key=lambda e: e.time_range.start):
        current += event.self_cpu_memory_usage
        peak = max(peak, current)
    return peak / 2**20


def bench_network(net_name, spec, args, device, has_higher) -> None:
    """Time every config on one network and print the table and SAR memory vs K."""
    torch.manual_seed(0)
    actor = make_policy(**spec).to(device)
    batch = TensorDict(
        observation=torch.randn(args.batch, spec["in_dim"], device=device),
        action=torch.randn(args.batch, spec["out_dim"], device=device),
        batch_size=[args.batch],
    )
    losses = {name: make(actor) for name, make in CONFIGS.items()}
    optimizer = torch.optim.Adam(actor.parameters(), lr=1e-4)
    steps = {name: (lambda m=m: _step(m, optimizer, batch)) for name, m in losses.items()}
    if has_higher:
        steps["SAR K=1 (higher)"] = lambda: _higher_sar_step(actor, optimizer, batch, 1)
    for fn in steps.values():  # warm-up
        fn()
    # CPU: process CPU time, which a shared machine's other load does not inflate (1 thread);
    # CUDA: wall-clock time around synchronized steps.
    clock = time.perf_counter if device.type == "cuda" else time.process_time
    times: dict[str, list[float]] = {name: [] for name in steps}
    for _ in range(args.rounds):
        for name, fn in steps.items():
            if device.type == "cuda":
                torch.cuda.synchronize()
            t0 = clock()
            for _ in range(args.steps):
                fn()
            if device.type == "cuda":
                torch.cuda.synchronize()
            times[name].append((clock() - t0) / args.steps)
    best = {name: min(ts) for name, ts in times.items()}
    med = {name: statistics.median(ts) for name, ts in times.items()}
    print(f"\n{net_name}, batch {args.batch}, {args.threads} thread(s), {device}")
    print(f"{'loss':<18}{'best ms':>9}{'x BC':>7}{'median ms':>11}{'x BC':>7}")
    for name in steps:
        print(
            f"{name:<18}{1e3 * best[name]:>9.2f}{best[name] / best['BC']:>7.2f}"
            f"{1e3 * med[name]:>11.2f}{med[name] / med['BC']:>7.2f}"
        )

    print("SAR peak tensor memory of one step vs K:")
    for k in (0, 1, 3, 5):
        sar = VeronicaLoss(
            actor, regularizer="stackelberg", num_steps=k, **PAPER, check_finite=False
        )
        if device.type == "cuda":
            torch.cuda.synchronize(device)
            torch.cuda.reset_peak_memory_stats(device)
            base = torch.cuda.memory_allocated(device)
            _step(sar, optimizer, batch)
            mem = (torch.cuda.max_memory_allocated(device) - base) / 2**20
        else:
            mem = _peak_alloc_mib(lambda s=sar: _step(s, optimizer, batch))
        print(f"  K={k}: {mem:8.1f} MiB")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--rounds", type=int, default=8, help="timed rounds per config")
    parser.add_argument("--steps", type=int, default=2, help="optimizer steps per round")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    higher_problem = _higher_problem()
    has_higher = higher_problem is None
    if not has_higher:
        print(f"higher-based SAR: skipped ({higher_problem})")

    for net_name, spec in NETWORKS.items():
        bench_network(net_name, spec, args, device, has_higher)


if __name__ == "__main__":
    main()
