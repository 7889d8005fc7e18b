"""S seeds of one variant: S separate ``PolicyLearner`` fits vs one vmapped ``EnsembleLearner``.

What it measures: the wall time of one training epoch (the second epoch of a 2-epoch fit: the
first also pays setup and is not timed) of S=3 members on the paper's kuka3 network, built as the
pipeline builds it (``build_policy``: 2×64 tanh MLP, 9-d observation, 3-d action, normalized with
the demonstrations' mean/std; ``make_loss`` hyper-parameters ε = η = 5e-3, σ = 1e-3, K = 1,
α = 1, SGD follower, the policy's observation scale; AdamW lr/weight decay, no clipping,
averaging over the last quarter of the epochs), on M synthetic samples at minibatch B:

* ``separate``: S fresh ``PolicyLearner(policy_k, make_loss(...), seed=k)`` fits, one after the
  other, each over a ``DemonstrationBuffer`` (memory storage by default), epoch times summed;
* ``ensemble``: one ``EnsembleLearner`` over the same S initial policies and seeds.

Both give the same weights (``tests/test_ensemble_learner.py``). Reported: µs per sample-epoch
*per member* (epoch time / (M · S)) and separate / ensemble. The configurations run interleaved
(round-robin over ``--repeats`` rounds) and the median is reported, so that load on a shared
machine hits all of them alike.

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/ensemble_throughput.py \
        [--variants none,stackelberg] [--members 3] [--samples 65536] [--batch-size 512] \
        [--repeats 3] [--threads 1] [--storage memory|disk] [--quick]

Measured (shared 2-core CPU VM with another job running, torch 2.13 CPU, 1 thread, S=3,
M=65536, B=512, 2026-12-15), µs per sample-epoch per member, separate / ensemble (ratio):
memory storage, 5 rounds: none 3.55 / 1.67 (2.12x), SAR K=1 8.28 / 5.17 (1.60x); disk storage,
3 rounds (noisier, 30-45 % spread): none 4.95 / 1.86 (2.66x), SAR 10.46 / 7.79 (1.34x).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import statistics
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import torch

from torchrl_veronica.config import load_config
from torchrl_veronica.data import DemonstrationBuffer
from torchrl_veronica.pipeline import (
    build_policy,
    make_loss,
    normalization_stats,
    observation_scale,
)
from torchrl_veronica.training import EnsembleLearner, PolicyLearner

# The paper's kuka3 settings, synthetic data and epoch clock of the single-learner benchmark.
sys.path.insert(0, str(Path(__file__).resolve().parent))
from training_throughput import (
    ACTION_DIM,
    LABELS,
    OBS_DIM,
    PAPER,
    RECIPE,
    VARIANTS,
    _EpochClock,
    synthetic_demonstrations,
)


def _members(cfg, normalization, s: int) -> list:
    task = SimpleNamespace(obs_dim=OBS_DIM, control_dim=ACTION_DIM, dtype=torch.float32)
    members = []
    for k in range(s):  # distinct initial weights per member, as different recipe seeds give
        members.append(build_policy(dataclasses.replace(cfg, seed=k), task, normalization))
    return members


def _learner_kwargs(cfg) -> dict:
    lc = cfg.learner
    return dict(
        epochs=2,
        lr=lc.lr,
        weight_decay=lc.weight_decay,
        grad_clip=lc.grad_clip,
        averaging_fraction=lc.averaging_fraction,
    )


def time_separate(cfg, normalization, buffer, variant: str, s: int) -> float:
    """Seconds of the second epoch, summed over S separate ``PolicyLearner`` fits."""
    total = 0.0
    for k, policy in enumerate(_members(cfg, normalization, s)):
        clock = _EpochClock()
        loss = make_loss(cfg, policy, variant)
        PolicyLearner(policy, loss, **_learner_kwargs(cfg), logger=clock, seed=k).fit(
            buffer, tag="bench"
        )
        total += clock.ends[1] - clock.ends[0]
    return total


def time_ensemble(cfg, normalization, demos, batch: int, variant: str, s: int) -> float:
    """Seconds of the second epoch of one ``EnsembleLearner`` fit over S members."""
    members = _members(cfg, normalization, s)
    lo = cfg.loss
    hyper = {
        "none": {},
        "gaussian": dict(alpha=lo.alpha, init_std=lo.init_std),
        "jacobian": dict(alpha=lo.alpha),
    }.get(
        variant,
        dict(
            alpha=lo.alpha,
            epsilon=lo.epsilon,
            num_steps=lo.num_steps,
            step_size=lo.step_size,
            init_std=lo.init_std,
            follower=lo.follower,
        ),
    )
    if variant != "none":
        hyper["observation_scale"] = observation_scale(members[0])
    clock = _EpochClock()
    learner = EnsembleLearner(
        members, variant, **hyper, **_learner_kwargs(cfg), seeds=list(range(s)), logger=clock
    )
    learner.fit(demos, batch_size=batch, tag="bench")
    return clock.ends[1] - clock.ends[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", default="none,stackelberg")
    parser.add_argument("--members", type=int, default=3, help="S, seeds trained together")
    parser.add_argument("--samples", type=int, default=65536, help="M, demonstration samples")
    parser.add_argument("--batch-size", type=int, default=512)
    parser.add_argument("--repeats", type=int, default=3, help="round-robin rounds (median)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--storage", choices=("disk", "memory"), default="memory")
    parser.add_argument("--quick", action="store_true", help="M=8192, 1 repeat")
    args = parser.parse_args()
    if args.quick:
        args.samples, args.repeats = 8192, 1
    variants = [v.strip() for v in args.variants.split(",")]
    if unknown := set(variants) - set(VARIANTS):
        parser.error(f"unknown variants {sorted(unknown)}; valid: {list(VARIANTS)}")
    torch.set_num_threads(args.threads)
    logging.getLogger("torchrl").setLevel(logging.WARNING)

    cfg = load_config(RECIPE, PAPER)
    demos = synthetic_demonstrations(args.samples)
    normalization = normalization_stats(demos)
    m, s, b = args.samples, args.members, args.batch_size
    print(
        f"kuka3 policy update, S={s} members: 2x64 tanh MLP 9->3 (normalized), "
        f"eps=eta={cfg.loss.epsilon:g}, sigma={cfg.loss.init_std:g}, K={cfg.loss.num_steps}, "
        f"AdamW lr={cfg.learner.lr:g}; M={m}, B={b}, one timed epoch per fit, "
        f"{args.repeats} round(s), {torch.get_num_threads()} thread(s), {args.storage} storage "
        f"(separate), torch {torch.__version__}"
    )
    times = {(v, mode): [] for v in variants for mode in ("separate", "ensemble")}
    with tempfile.TemporaryDirectory(prefix="ensemble-throughput-") as scratch:
        buffer = DemonstrationBuffer(storage=args.storage, path=Path(scratch), batch_size=b)
        buffer.extend(demos)
        t0 = time.perf_counter()
        for r in range(args.repeats):
            for v in variants:
                times[v, "separate"].append(time_separate(cfg, normalization, buffer, v, s))
                times[v, "ensemble"].append(time_ensemble(cfg, normalization, demos, b, v, s))
            print(f"  round {r + 1}/{args.repeats} done ({time.perf_counter() - t0:.0f} s)")
        del buffer

    print(f"\nµs per sample-epoch per member (median of {args.repeats}, wall clock)")
    print(f"{'variant':<12}{'separate':>10}{'ensemble':>10}{'sep/ens':>9}{'spread':>8}")
    for v in variants:
        sep = statistics.median(times[v, "separate"]) * 1e6 / (m * s)
        ens = statistics.median(times[v, "ensemble"]) * 1e6 / (m * s)
        spread = max(
            (max(times[v, mode]) - min(times[v, mode])) / statistics.median(times[v, mode])
            for mode in ("separate", "ensemble")
        )
        print(f"{LABELS[v]:<12}{sep:>10.2f}{ens:>10.2f}{sep / ens:>9.2f}{100 * spread:>7.0f}%")


if __name__ == "__main__":
    main()
