"""Policy-update cost of each VERONICA variant in µs per sample-epoch, vs minibatch size.

What it measures: the wall time of ``PolicyLearner.fit`` (AdamW, model averaging, the loss's
follower, the ``DemonstrationBuffer`` sampling: everything one ADMM policy update does) over a
buffer of M synthetic demonstration samples, divided by M × timed epochs, for every variant
(none, gaussian, adversarial, stackelberg, jacobian) and minibatch size. The network is the
paper's kuka3 one, built as the pipeline builds it: ``build_policy`` (2×64 tanh MLP, 9-d
observation, 3-d action, ``make_policy(..., normalize=True)`` with the demonstrations' mean/std)
and ``make_loss`` (ε = η = 5e-3, σ = 1e-3, K = 1, α = 1, SGD follower; the policy's observation
scale passed to the loss), with AdamW lr/weight decay and the storage of
``recipes/kuka3_reach.yaml``. The first epoch of every fit (which also pays the fit's setup) is
a warm-up, reported apart. Configurations are measured round-robin, ``--repeats`` times, and the
median is reported, so that load on a shared machine hits all of them alike. From the SAR row it
extrapolates paper-scale kuka3 training: 1.5 M samples × 300 epochs × 5 ADMM iterations.

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/training_throughput.py \
        [--batch-sizes 256,1024,4096] [--samples 65536] [--epochs 2] [--repeats 3] \
        [--threads 1] [--storage disk|memory] [--device cpu|cuda] [--quick]

``--device cuda`` trains on the GPU (the buffer's memory storage there too; disk storage moves
each minibatch), as ``device: cuda`` in a recipe does.

Measured (shared 2-core CPU VM with other jobs running, torch 2.13 CPU, 1 thread, defaults, disk
storage, 2026-12-15): µs/sample-epoch at B=256/1024/4096: none 5.97/2.16/1.11, SAR 14.4/5.61/4.34
(2.4x/2.6x/3.9x none); paper-scale SAR policy updates 9.0 h / 3.5 h / 2.7 h.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import torch
from tensordict import TensorDict

from torchrl_veronica.config import load_config
from torchrl_veronica.data import DemonstrationBuffer
from torchrl_veronica.pipeline import build_policy, make_loss, normalization_stats
from torchrl_veronica.training import PolicyLearner

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "kuka3_reach.yaml"
#: The paper's kuka3 settings (Appendix C.1), pinned here whatever the recipe says.
PAPER = [
    "policy.kind=mlp",
    "policy.hidden=[64, 64]",
    "policy.activation=tanh",
    "policy.normalize=true",
    "policy.bound_actions=false",
    "loss.alpha=1.0",
    "loss.epsilon=5.0e-3",
    "loss.step_size=5.0e-3",
    "loss.init_std=1.0e-3",
    "loss.num_steps=1",
    "loss.follower=sgd",
]
VARIANTS = ("none", "gaussian", "adversarial", "stackelberg", "jacobian")
LABELS = {
    "none": "none (BC)",
    "gaussian": "gaussian",
    "adversarial": "AR K=1",
    "stackelberg": "SAR K=1",
    "jacobian": "jacobian",
}
OBS_DIM, ACTION_DIM, GOAL_DIM, HORIZON = 9, 3, 3, 300
#: Paper-scale kuka3 SAR training: N=5000 trajectories × T=300 steps, 300 epochs, 5 ADMM its.
PAPER_SAMPLES, PAPER_EPOCHS, PAPER_ADMM_ITERATIONS = 1_500_000, 300, 5


def synthetic_demonstrations(m: int, seed: int = 0) -> TensorDict:
    """``m`` per-step samples ``[m]`` with the kuka3 layout (q, q̇, goal → 3 torques), float32.

    Observations have unequal, non-unit scales so that the normalized policy's statistics and
    the loss's ``observation_scale`` are not trivial; actions are a smooth function of them.
    """
    g = torch.Generator().manual_seed(seed)
    scale = torch.tensor([0.8, 0.8, 0.8, 2.0, 2.0, 2.0, 0.3, 0.3, 0.3])
    obs = torch.randn(m, OBS_DIM, generator=g) * scale
    mix = torch.randn(OBS_DIM, ACTION_DIM, generator=g)
    action = 20.0 * torch.tanh(obs @ mix) + 0.1 * torch.randn(m, ACTION_DIM, generator=g)
    steps = torch.arange(m)
    return TensorDict(
        observation=obs,
        action=action,
        goal=obs[:, OBS_DIM - GOAL_DIM :].clone(),
        trajectory_id=steps // HORIZON,
        time_index=steps % HORIZON,
        cost=torch.zeros(m),
        batch_size=[m],
    )


class _EpochClock:
    """A logger for ``PolicyLearner``: notes the clock when each epoch's metrics arrive."""

    def __init__(self) -> None:
        self.ends: dict[int, float] = {}

    def log_scalar(self, name: str, value: float, step: int | None = None) -> None:
        if step not in self.ends:
            self.ends[step] = time.perf_counter()


def time_fit(
    cfg, normalization, buffer, variant: str, epochs: int, device: str = "cpu"
) -> tuple[float, float]:
    """One fresh ``PolicyLearner.fit``; (first-epoch s, s per later epoch)."""
    task = SimpleNamespace(
        obs_dim=OBS_DIM, control_dim=ACTION_DIM, dtype=torch.float32, device=torch.device(device)
    )
    policy = build_policy(cfg, task, normalization)  # same seeded init for every variant
    loss = make_loss(cfg, policy, variant)
    clock = _EpochClock()
    learner = PolicyLearner(
        policy,
        loss,
        epochs=epochs,
        lr=cfg.learner.lr,
        weight_decay=cfg.learner.weight_decay,
        grad_clip=cfg.learner.grad_clip,
        averaging_fraction=cfg.learner.averaging_fraction,
        logger=clock,
        seed=0,
    )
    t0 = time.perf_counter()
    learner.fit(buffer, tag="bench")
    ends = [clock.ends[e] for e in range(epochs)]
    return ends[0] - t0, (ends[-1] - ends[0]) / (epochs - 1)


def _table(title, batch_sizes, rows, fmt, ref=None) -> None:
    """Print ``rows[variant][b]`` (plus ``x ref`` columns when ``ref`` is a variant)."""
    print(f"\n{title}")
    head = f"{'variant':<12}"
    for b in batch_sizes:
        head += f"{'B=' + str(b):>10}" + (f"{'x ' + ref:>8}" if ref else "")
    print(head)
    for v, cells in rows.items():
        line = f"{LABELS[v]:<12}"
        for b in batch_sizes:
            line += f"{cells[b]:>10{fmt}}"
            if ref:
                line += f"{cells[b] / rows[ref][b]:>8.2f}"
        print(line)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-sizes", default="256,1024,4096")
    parser.add_argument("--samples", type=int, default=65536, help="M, samples in the buffer")
    parser.add_argument("--epochs", type=int, default=2, help="epochs per fit, first is warm-up")
    parser.add_argument("--repeats", type=int, default=3, help="round-robin rounds (median)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument(
        "--storage", choices=("disk", "memory"), default=None, help="default: the recipe's"
    )
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:<k>")
    parser.add_argument("--quick", action="store_true", help="M=8192, 1 repeat (~20 s)")
    args = parser.parse_args()
    if args.quick:
        args.samples, args.repeats = 8192, 1
    if args.epochs < 2:
        parser.error("--epochs must be >= 2 (the first epoch is the warm-up)")
    torch.set_num_threads(args.threads)
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # storage-init chatter
    batch_sizes = [int(b) for b in args.batch_sizes.split(",")]
    variants = [v.strip() for v in args.variants.split(",")]
    if unknown := set(variants) - set(VARIANTS):
        parser.error(f"unknown variants {sorted(unknown)}; valid: {list(VARIANTS)}")

    cfg = load_config(RECIPE, PAPER)
    storage = args.storage or cfg.learner.storage
    demos = synthetic_demonstrations(args.samples)
    normalization = normalization_stats(demos)
    m, timed = args.samples, args.epochs - 1
    print(
        f"kuka3 policy update: 2x64 tanh MLP 9->3 (normalized), eps=eta={cfg.loss.epsilon:g}, "
        f"sigma={cfg.loss.init_std:g}, K={cfg.loss.num_steps}, AdamW lr={cfg.learner.lr:g}; "
        f"M={m}, {args.epochs} epochs per fit ({timed} timed), {args.repeats} round(s), "
        f"{args.threads} thread(s), {storage} storage, {args.device}, torch {torch.__version__}"
    )

    warm: dict[str, dict[int, list[float]]] = {v: {b: [] for b in batch_sizes} for v in variants}
    steady: dict[str, dict[int, list[float]]] = {v: {b: [] for b in batch_sizes} for v in variants}
    with tempfile.TemporaryDirectory(prefix="training-throughput-") as scratch:
        buffers = {}
        for b in batch_sizes:
            buffers[b] = DemonstrationBuffer(
                storage=storage, path=Path(scratch) / str(b), batch_size=b, device=args.device
            )
            buffers[b].extend(demos)
        t_start = time.perf_counter()
        for r in range(args.repeats):
            for v in variants:
                for b in batch_sizes:
                    first, later = time_fit(
                        cfg, normalization, buffers[b], v, args.epochs, args.device
                    )
                    warm[v][b].append(1e6 * first / m)
                    steady[v][b].append(1e6 * later / m)
            print(f"  round {r + 1}/{args.repeats} done ({time.perf_counter() - t_start:.0f} s)")
        del buffers

    med = {v: {b: statistics.median(steady[v][b]) for b in batch_sizes} for v in variants}
    ref = "none" if "none" in variants else None
    _table(
        f"µs per sample-epoch (median of {args.repeats}, wall clock, epochs 2..{args.epochs})",
        batch_sizes,
        med,
        ".2f",
        ref,
    )
    if args.repeats > 1:
        spread = max(
            (max(steady[v][b]) - min(steady[v][b])) / med[v][b]
            for v in variants
            for b in batch_sizes
        )
        print(f"largest (max - min) / median over the rounds: {100 * spread:.0f}%")
    base = 256 if 256 in batch_sizes else batch_sizes[0]
    speedup = {v: {b: med[v][base] / med[v][b] for b in batch_sizes} for v in variants}
    _table(f"speed-up over B={base} (same variant)", batch_sizes, speedup, ".2f")
    first = {v: {b: statistics.median(warm[v][b]) for b in batch_sizes} for v in variants}
    _table(
        "warm-up (first) epoch incl. fit setup, µs per sample (median)", batch_sizes, first, ".2f"
    )

    total = PAPER_SAMPLES * PAPER_EPOCHS * PAPER_ADMM_ITERATIONS
    print(
        f"\nextrapolated paper-scale kuka3 training ({PAPER_SAMPLES / 1e6:g} M samples x "
        f"{PAPER_EPOCHS} epochs x {PAPER_ADMM_ITERATIONS} ADMM iterations = {total:.2e} "
        f"sample-epochs, policy updates only, {args.threads} thread(s)):"
    )
    for v in [v for v in ("stackelberg", "none") if v in variants]:
        cells = ", ".join(f"B={b}: {med[v][b] * total / 1e6 / 3600:.1f} h" for b in batch_sizes)
        print(f"  {LABELS[v]:<10} {cells}")


if __name__ == "__main__":
    main()
