"""Time per optimizer step of the VERONICA losses, as ratios to plain behaviour cloning.

Issue 2 §4: BC, Gaussian, AR (K=1,3), SAR (K=1,3) and Jacobian on the paper's networks (2×64 MLP
9→3 and the 256-wide ResidualMLP 21→7, batch 4096), measured side by side in one process
(configs interleaved round-robin, median over rounds), plus the autograd memory SAR keeps for
the backward pass as K grows (CUDA: ``torch.cuda.max_memory_allocated``; CPU: the process's
peak-RSS high-water mark with K ascending). Targets: AR(K=1) <= 2.5×, SAR(K=1) <= 4.0× BC.

If the ``higher`` package is importable, a ``higher``-based SAR (the paper's toolchain) is timed
on the same network too; otherwise that row is skipped and says so.

Usage::

    .venv/bin/python benchmarks/loss_overhead.py [--batch 4096] [--rounds 5] [--threads 1]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time

import torch
from tensordict import TensorDict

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


def _higher_sar_step(actor, optimizer, batch, num_steps):
    """SAR step with ``higher`` (differentiable SGD on δ), mirroring the paper's code path."""
    import higher  # noqa: PLC0415 - optional

    net = actor.module
    obs, expert = batch["observation"], batch["action"]
    optimizer.zero_grad(set_to_none=True)
    clean = net(obs)
    delta = (torch.randn_like(obs) * PAPER["init_std"]).requires_grad_()
    holder = torch.nn.Module()
    holder.delta = torch.nn.Parameter(delta)
    inner = torch.optim.SGD(holder.parameters(), lr=PAPER["step_size"])
    with higher.innerloop_ctx(holder, inner, copy_initial_weights=True) as (fholder, diffopt):
        for _ in range(num_steps):
            r = (clean - net(obs + fholder.delta)).pow(2).sum()
            diffopt.step(-r)  # ascent (projection omitted: higher has no projected step)
        d = fholder.delta
        loss = (clean - expert).pow(2).sum(-1).mean() + (clean - net(obs + d)).pow(2).sum(-1).mean()
        loss.backward()
    optimizer.step()


def _step(loss_module, optimizer, batch):
    optimizer.zero_grad(set_to_none=True)
    out = loss_module(batch)
    total = sum(v for k, v in out.items() if k.startswith("loss_"))
    total.backward()
    optimizer.step()


def _peak_rss_mib() -> float:
    """High-water mark of this process's resident memory (Linux: ru_maxrss is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--rounds", type=int, default=5, help="timed rounds per config")
    parser.add_argument("--steps", type=int, default=3, help="optimizer steps per round")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    try:
        import higher  # noqa: F401, PLC0415

        has_higher = True
    except ImportError:
        has_higher = False

    for net_name, spec in NETWORKS.items():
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
        times: dict[str, list[float]] = {name: [] for name in steps}
        for _ in range(args.rounds):
            for name, fn in steps.items():
                if device.type == "cuda":
                    torch.cuda.synchronize()
                t0 = time.perf_counter()
                for _ in range(args.steps):
                    fn()
                if device.type == "cuda":
                    torch.cuda.synchronize()
                times[name].append((time.perf_counter() - t0) / args.steps)
        med = {name: statistics.median(ts) for name, ts in times.items()}
        print(f"\n{net_name}, batch {args.batch}, {args.threads} thread(s), {device}")
        print(f"{'loss':<18}{'ms/step':>10}{'x BC':>8}")
        for name, t in med.items():
            print(f"{name:<18}{1e3 * t:>10.2f}{t / med['BC']:>8.2f}")
        if not has_higher:
            print("higher-based SAR: skipped (the `higher` package is not installed)")

        # torch.func transforms refuse saved-tensor hooks, so on CPU we report the process's
        # peak-RSS high-water mark, K ascending (each K can only raise it).
        print("SAR peak memory vs K (CPU: process peak RSS so far; CUDA: max allocated):")
        for k in (0, 1, 3, 5):
            sar = VeronicaLoss(
                actor, regularizer="stackelberg", num_steps=k, **PAPER, check_finite=False
            )
            if device.type == "cuda":
                torch.cuda.reset_peak_memory_stats(device)
            _step(sar, optimizer, batch)
            if device.type == "cuda":
                mem = torch.cuda.max_memory_allocated(device) / 2**20
            else:
                mem = _peak_rss_mib()
            print(f"  K={k}: {mem:8.1f} MiB")

if __name__ == "__main__":
    main()
