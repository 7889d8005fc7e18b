"""Time per optimizer step of the VERONICA losses, as ratios to plain behaviour cloning.

Part 1 (issue 13): against TorchRL's own behaviour-cloning step on the 2×64 MLP 9→3, batch 4096,
with two actors of the same weights: ``make_policy("mlp", 9, 3)`` and what a TorchRL user brings,
a ``TensorDictModule(nn.Sequential(Linear, Tanh, Linear, Tanh, Linear))``. Per actor: TorchRL's
``BCLoss``, the fused ``VeronicaLoss`` (AR, SAR with K=1) and the composed path, TorchRL's
``BCLoss`` plus ``AdversarialSmoothness`` / ``StackelbergSmoothness`` summed by ``loss_*`` key,
once as in the README (each loss evaluates π(x)) and once sharing π(x) through the regularizer's
``clean_action`` key. Ratios are to the faster of the two TorchRL BC steps.
Targets: AR <= 2.3×, SAR <= 3.5× that BC step; composed (shared) / fused <= 1.1.

Part 2 (issue 2 §4): BC, Gaussian, AR (K=1,3), SAR (K=1,3) and Jacobian on the paper's networks
(2×64 MLP 9→3 and the 256-wide ResidualMLP 21→7, batch 4096), plus the peak tensor memory of
one SAR step as K grows (CUDA: ``torch.cuda.max_memory_allocated``; CPU: the profiler's memory
events). Targets: AR(K=1) <= 2.5×, SAR(K=1) <= 4.0× BC. If the ``higher`` package is importable,
a ``higher``-based SAR (the paper's toolchain) is timed on the same network too.

Every table is measured side by side in one process, configs interleaved round-robin; the clock
is wall time (``--clock wall``, default) or this process's CPU time (``--clock process``, which
other load on a shared machine inflates less); medians (and bests) over rounds.

Usage::

    .venv/bin/python benchmarks/loss_overhead.py [--batch 4096] [--rounds 8] [--threads 1]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torch.profiler import ProfilerActivity
from torchrl.objectives import BCLoss

from torchrl_veronica.modules import make_policy
from torchrl_veronica.objectives import (
    AdversarialSmoothness,
    BehaviorCloningLoss,
    StackelbergSmoothness,
    VeronicaLoss,
)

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


def _time_interleaved(steps: dict, args, device) -> dict[str, list[float]]:
    """Seconds per call of every step, ``args.rounds`` interleaved rounds of ``args.steps``."""
    for fn in steps.values():  # warm-up
        fn()
        fn()
    if args.clock == "process" and device.type != "cuda":
        clock = time.process_time
    else:
        clock = time.perf_counter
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
    return times


def _plain_actor(in_dim: int, out_dim: int, hidden=(64, 64)) -> TensorDictModule:
    """What a TorchRL user brings: ``TensorDictModule(nn.Sequential(...))`` obs -> action."""
    layers, width = [], in_dim
    for h in hidden:
        layers += [nn.Linear(width, h), nn.Tanh()]
        width = h
    layers.append(nn.Linear(width, out_dim))
    return TensorDictModule(nn.Sequential(*layers), in_keys=["observation"], out_keys=["action"])


def _composed_step(bc, reg, optimizer, batch):
    optimizer.zero_grad(set_to_none=True)
    out = bc(batch).update(reg(batch))
    sum(v for k, v in out.items() if k.startswith("loss_")).backward()
    optimizer.step()


def _shared_step(actor, bc, reg, optimizer, batch):
    """π(x) once (on the graph) at ``"clean_action"``, read by both losses."""
    optimizer.zero_grad(set_to_none=True)
    td = batch.copy()
    td.set("clean_action", actor(batch.select(*actor.in_keys))["action"])
    out = bc(td).update(reg(td))
    sum(v for k, v in out.items() if k.startswith("loss_")).backward()
    optimizer.step()


def bench_torchrl_bc(args, device) -> None:
    """Part 1: fused and composed AR / SAR against TorchRL's BCLoss step, two actors."""
    torch.manual_seed(0)
    actors = {"make_policy": make_policy("mlp", 9, 3).to(device)}
    actors["nn.Sequential"] = _plain_actor(9, 3).to(device)
    actors["nn.Sequential"].module.load_state_dict(actors["make_policy"].module.state_dict())
    batch = TensorDict(
        observation=torch.randn(args.batch, 9, device=device),
        action=torch.randn(args.batch, 3, device=device),
        batch_size=[args.batch],
    )
    passthrough = TensorDictModule(nn.Identity(), in_keys=["clean_action"], out_keys=["action"])
    steps = {}
    for tag, actor in actors.items():
        opt = torch.optim.Adam(actor.parameters(), lr=1e-4)
        bc = BCLoss(actor)
        bc_shared = BCLoss(passthrough)
        steps[f"{tag}: BC (TorchRL BCLoss)"] = lambda m=bc, o=opt: _step(m, o, batch)
        for name, cls, reg in (
            ("AR", AdversarialSmoothness, "adversarial"),
            ("SAR", StackelbergSmoothness, "stackelberg"),
        ):
            fused = VeronicaLoss(actor, regularizer=reg, num_steps=1, **PAPER)
            composed = cls(actor, num_steps=1, **PAPER)
            shared = cls(actor, num_steps=1, **PAPER)
            shared.set_keys(clean_action="clean_action")
            steps[f"{tag}: {name} fused"] = lambda m=fused, o=opt: _step(m, o, batch)
            steps[f"{tag}: {name} composed"] = lambda r=composed, b=bc, o=opt: _composed_step(
                b, r, o, batch
            )
            steps[f"{tag}: {name} composed, shared"] = (
                lambda a=actor, r=shared, b=bc_shared, o=opt: _shared_step(a, b, r, o, batch)
            )
    times = _time_interleaved(steps, args, device)
    med = {name: statistics.median(ts) for name, ts in times.items()}
    ref_name = min((f"{tag}: BC (TorchRL BCLoss)" for tag in actors), key=med.get)
    ref = med[ref_name]
    print(
        f"\nAgainst TorchRL's BC step: MLP 2x64 9->3, batch {args.batch}, {args.threads} "
        f"thread(s), {device}, {args.clock} clock, median of {args.rounds} rounds; "
        f"x BC = / {ref_name} ({1e3 * ref:.2f} ms)"
    )
    print(f"{'step':<36}{'median ms':>10}{'best ms':>9}{'x BC':>7}{'/ fused':>9}")
    for name, ts in times.items():
        tag, _, what = name.partition(": ")
        kind = what.split(" ")[0]
        fused = med.get(f"{tag}: {kind} fused")
        rel = f"{med[name] / fused:>9.2f}" if fused and "composed" in what else ""
        print(
            f"{name:<36}{1e3 * med[name]:>10.2f}{1e3 * min(ts):>9.2f}{med[name] / ref:>7.2f}{rel}"
        )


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
    times = _time_interleaved(steps, args, device)
    best = {name: min(ts) for name, ts in times.items()}
    med = {name: statistics.median(ts) for name, ts in times.items()}
    print(
        f"\n{net_name}, batch {args.batch}, {args.threads} thread(s), {device}, {args.clock} clock"
    )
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
    parser.add_argument("--clock", choices=("wall", "process"), default="wall")
    parser.add_argument(
        "--part", choices=("all", "torchrl-bc", "networks"), default="all", help="what to run"
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    higher_problem = _higher_problem()
    has_higher = higher_problem is None
    if not has_higher and args.part != "torchrl-bc":
        print(f"higher-based SAR: skipped ({higher_problem})")

    if args.part in ("all", "torchrl-bc"):
        bench_torchrl_bc(args, device)
    if args.part in ("all", "networks"):
        for net_name, spec in NETWORKS.items():
            bench_network(net_name, spec, args, device, has_higher)


if __name__ == "__main__":
    main()
