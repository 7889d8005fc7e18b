"""Behaviour-cloning learning curves: what more demonstrations and more epochs buy.

Measures, for nested training sets of ``N`` teacher trajectories and every requested loss
variant, the training and the HELD-OUT behaviour-cloning error after every epoch:

    Q_BC = mean over samples (o, u) of ||π(o) − u||²   (``torchrl_veronica.pipeline.q_bc``)

The teacher is the recipe's box-DDP (``make_solver(task, cfg.teacher)``, warm start as in the
recipe), solved once, batched, for ``--pool`` training initial conditions (generator seeded from
the recipe seed, the same stream as ``veronica train``'s training set) and for ``--validation``
held-out ones (a different seed); trajectories whose solve did not converge are dropped (when
``teacher.drop_unconverged``, the default) and counted. Each ``N`` in ``--sizes`` trains on the
first ``N`` kept training trajectories, exactly like the pipeline's first ADMM policy update:
``build_policy`` with the normalization statistics of that subset, ``make_loss`` for the variant,
a ``PolicyLearner`` with the recipe's learner settings (lr, weight decay, clipping, weight
averaging over the last epochs, batch size) but ``--epochs`` epochs. The per-epoch numbers are
those of the raw weights at the end of each epoch; the "final" numbers are those of the policy
the learner returns (weights averaged over the last ``learner.averaging_fraction`` of the
epochs), which is what the pipeline would keep.

Run (overrides as in ``veronica train``)::

    OMP_NUM_THREADS=1 python scripts/learning_curves.py recipes/quick.yaml --out /tmp/lc \\
        --sizes 16,32,64,128 --validation 64 --epochs 30 [--variants none,stackelberg] \\
        [--pool 160] [key=value ...]

Output in ``--out``:

* ``learning_curves.json``: settings, teacher statistics, and per variant and ``N``:
  ``train_q_bc`` / ``heldout_q_bc`` (one entry per epoch), ``final_train_q_bc`` /
  ``final_heldout_q_bc`` (the returned, averaged policy), ``wall_s`` (fit time without the
  Q_BC evaluations), ``eval_wall_s``;
* ``learning_curves.png``: held-out Q_BC vs epoch (one curve per N, log y) and final held-out
  (solid) and train (dashed) Q_BC vs N (log-log);
* ``learning_curves.pt``: the final policies' state dicts and the train / held-out
  demonstrations, to recompute or extend the numbers.

A table (N, final train Q_BC, final held-out Q_BC, held-out/train ratio, wall time) goes to
stdout; progress lines go to stderr.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import torch
from tensordict import TensorDict

from torchrl_veronica import keys
from torchrl_veronica._utils import atomic_torch_save, atomic_write, seed_everything
from torchrl_veronica.config import load_config
from torchrl_veronica.pipeline import (
    build_policy,
    make_loss,
    normalization_stats,
    q_bc,
)
from torchrl_veronica.run import run_task
from torchrl_veronica.run.builders import make_buffer
from torchrl_veronica.teacher import trajectory_demonstrations
from torchrl_veronica.training import PolicyLearner, derive_seed

__all__ = ["build_parser", "main"]

VARIANTS = ("none", "gaussian", "jacobian", "adversarial", "stackelberg")
_START = time.monotonic()


def _log(msg: str) -> None:
    print(f"[learning_curves {time.monotonic() - _START:7.1f}s] {msg}", file=sys.stderr, flush=True)


def _sizes(text: str) -> list[int]:
    try:
        sizes = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be comma-separated positive integers, got {text!r}"
        ) from None
    if not sizes:
        raise argparse.ArgumentTypeError(f"needs at least one size, got {text!r}")
    bad = [s for s in sizes if s < 1]
    if bad:
        raise argparse.ArgumentTypeError(f"sizes must be positive, got {bad} in {text!r}")
    return sorted(set(sizes))


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return value


def _variants(text: str) -> list[str]:
    names = [v.strip() for v in text.split(",") if v.strip()]
    bad = [v for v in names if v not in VARIANTS]
    if not names or bad:
        raise argparse.ArgumentTypeError(
            f"unknown variant(s) {bad or text!r}; valid names: {list(VARIANTS)}"
        )
    return list(dict.fromkeys(names))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="learning_curves.py",
        description="Train and held-out behaviour-cloning Q_BC vs number of teacher "
        "trajectories and epochs.",
    )
    parser.add_argument("recipe", help="recipe YAML (e.g. recipes/quick.yaml)")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="recipe overrides")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument(
        "--sizes",
        type=_sizes,
        default=[16, 32, 64, 128],
        help="comma-separated numbers of training trajectories (nested subsets; default "
        "16,32,64,128)",
    )
    parser.add_argument(
        "--validation", type=_positive, default=64, help="held-out initial conditions (64)"
    )
    parser.add_argument("--epochs", type=_positive, default=30, help="epochs per fit (30)")
    parser.add_argument(
        "--variants", type=_variants, default=["none"], help="comma-separated loss variants"
    )
    parser.add_argument(
        "--pool",
        type=_positive,
        default=None,
        help="training initial conditions to solve (default max(sizes)); raise it when "
        "unconverged solves leave fewer than max(sizes)",
    )
    return parser


def _solve(cfg, task, n: int, seed: int, name: str) -> tuple[TensorDict, int]:
    """Sample ``n`` initial conditions, solve them in one batched box-DDP; drop unconverged."""
    from torchrl_veronica.teacher import make_solver

    gen = torch.Generator().manual_seed(seed)
    initial = task.sample(n, generator=gen)
    torch.manual_seed(derive_seed(seed, "solve"))
    t0 = time.monotonic()
    solution = make_solver(task, cfg.teacher).solve(
        initial.get(keys.STATE), x_goal=task.goal_state(initial.get(keys.GOAL))
    )
    ok = solution.get(keys.CONVERGED).to("cpu").bool()
    demos = trajectory_demonstrations(
        task, solution.get(keys.STATE), solution.get(keys.ACTION), initial.get(keys.GOAL),
        solution.get("task_cost"),
    )  # fmt: skip
    dropped = int((~ok).sum())
    if cfg.teacher.drop_unconverged and dropped:
        demos = demos[ok]
        demos.set(
            keys.TRAJECTORY_ID,
            torch.arange(demos.batch_size[0]).view(-1, 1).expand(*demos.batch_size),
        )
    _log(
        f"{name}: box-DDP on {n} problems in {time.monotonic() - t0:.1f}s, {n - dropped}/{n} "
        "converged"
        + (
            f", {dropped} dropped"
            if cfg.teacher.drop_unconverged and dropped
            else (f", {dropped} unconverged kept" if dropped else "")
        )
    )
    return demos, dropped


class _QBCLogger:
    """``PolicyLearner`` logger: train and held-out Q_BC after every epoch (on ``*/loss``)."""

    def __init__(self, policy, train: TensorDict, heldout: TensorDict, label: str) -> None:
        self.policy, self.train, self.heldout, self.label = policy, train, heldout, label
        self.train_q: list[float] = []
        self.heldout_q: list[float] = []
        self.seconds = 0.0

    def log_scalar(self, name: str, value, step: int | None = None) -> None:
        if not name.endswith("/loss"):  # one call per metric; evaluate once per epoch
            return
        t0 = time.monotonic()
        self.train_q.append(q_bc(self.policy, self.train))
        self.heldout_q.append(q_bc(self.policy, self.heldout))
        self.seconds += time.monotonic() - t0
        _log(
            f"{self.label} epoch {step}: loss={float(value):.3e} "
            f"train Q_BC={self.train_q[-1]:.3e} held-out Q_BC={self.heldout_q[-1]:.3e}"
        )


def _fit(cfg, task, variant: str, train: TensorDict, heldout: TensorDict, epochs: int):
    n = train.batch_size[0]
    policy = build_policy(cfg, task, normalization_stats(train))
    loss = make_loss(cfg, policy, variant)
    logger = _QBCLogger(policy, train, heldout, f"{variant} N={n}")
    le = cfg.learner
    learner = PolicyLearner(
        policy,
        loss,
        epochs=epochs,
        lr=le.lr,
        weight_decay=le.weight_decay,
        grad_clip=le.grad_clip,
        averaging_fraction=le.averaging_fraction,
        logger=logger,
        progress=False,
        seed=derive_seed(cfg.seed, variant),
    )
    buffer = make_buffer(cfg, train, task.dtype)
    t0 = time.monotonic()
    history = learner.fit(buffer, tag="iteration1")  # the pipeline's first policy update
    wall = time.monotonic() - t0 - logger.seconds
    result = {
        "train_q_bc": logger.train_q,
        "heldout_q_bc": logger.heldout_q,
        "train_loss": [h["loss"] for h in history],
        "final_train_q_bc": q_bc(policy, train),
        "final_heldout_q_bc": q_bc(policy, heldout),
        "wall_s": wall,
        "eval_wall_s": logger.seconds,
        "samples": int(train.numel()),
    }
    return result, {k: v.detach().clone() for k, v in policy.state_dict().items()}


def _plot(path: Path, data: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    sizes, variants = data["sizes"], data["variants"]
    styles = ["-", "--", ":", "-."]
    cmap = plt.get_cmap("viridis")
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for vi, variant in enumerate(variants):
        res = data["results"][variant]
        for si, n in enumerate(sizes):
            r = res[str(n)]
            ep = range(1, len(r["heldout_q_bc"]) + 1)
            color = cmap(si / max(len(sizes) - 1, 1))
            label = f"N={n}" + (f" ({variant})" if len(variants) > 1 else "")
            ax1.plot(ep, r["heldout_q_bc"], styles[vi % 4], color=color, label=label)
        finals = [res[str(n)]["final_heldout_q_bc"] for n in sizes]
        trains = [res[str(n)]["final_train_q_bc"] for n in sizes]
        line = ax2.plot(sizes, finals, "o-", label=f"{variant} held-out")[0]
        ax2.plot(sizes, trains, "s--", color=line.get_color(), alpha=0.6, label=f"{variant} train")
    ax1.set(yscale="log", xlabel="epoch", ylabel="held-out Q_BC", title="held-out Q_BC vs epoch")
    ax1.legend(fontsize=8)
    ax1.grid(True, which="both", alpha=0.3)
    ax2.set(
        xscale="log",
        yscale="log",
        xlabel="N training trajectories",
        ylabel="final Q_BC",
        title=f"final Q_BC vs N ({data['epochs']} epochs)",
    )
    ax2.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
    ax2.set_xticks(sizes, [str(n) for n in sizes])
    ax2.legend(fontsize=8)
    ax2.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=120))
    plt.close(fig)


def _table(data: dict) -> str:
    head = f"{'variant':<12} {'N':>5} {'train Q_BC':>11} {'held-out Q_BC':>13} {'ratio':>7} "
    lines = [head + f"{'wall s':>7}"]
    for variant in data["variants"]:
        for n in data["sizes"]:
            r = data["results"][variant][str(n)]
            tr, ho = r["final_train_q_bc"], r["final_heldout_q_bc"]
            ratio = ho / tr if tr > 0 else math.inf
            lines.append(
                f"{variant:<12} {n:>5} {tr:>11.3e} {ho:>13.3e} {ratio:>7.2f} {r['wall_s']:>7.1f}"
            )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns 0 (argparse errors exit with status 2)."""
    import torchrl_veronica.data  # noqa: F401 - imports torchrl, which sets its logger's level

    logging.getLogger("torchrl").setLevel(logging.WARNING)  # storage-allocation chatter
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    flags = [x for x in extra if x.startswith("-")]
    if flags:
        parser.error(f"unrecognized arguments: {' '.join(flags)}")
    args.overrides = [*args.overrides, *extra]  # key=value given after the options
    bad = [o for o in args.overrides if "=" not in o]
    if bad:
        parser.error(f"overrides must look like section.key=value, got {bad}")
    pool = args.pool if args.pool is not None else max(args.sizes)
    if pool < max(args.sizes):
        parser.error(f"--pool {pool} is smaller than the largest size {max(args.sizes)}")
    try:
        cfg = load_config(args.recipe, args.overrides)
        task = run_task(cfg)
    except (FileNotFoundError, ValueError, KeyError) as err:
        parser.error(str(err.args[0] if isinstance(err, KeyError) and err.args else err))
    out = Path(args.out)
    seed_everything(cfg.seed)
    train_seed = derive_seed(cfg.seed, "train_initial_conditions")  # = veronica train's
    val_seed = derive_seed(cfg.seed, "learning_curves_validation")
    train_all, train_dropped = _solve(cfg, task, pool, train_seed, "train")
    heldout, val_dropped = _solve(cfg, task, args.validation, val_seed, "held-out")
    available = train_all.batch_size[0]
    too_big = [n for n in args.sizes if n > available]
    if too_big:
        parser.error(
            f"--sizes {too_big} larger than the {available} training trajectories left after "
            f"dropping {train_dropped} unconverged of {pool}; raise --pool or lower the sizes"
        )
    if heldout.batch_size[0] == 0:
        parser.error("no held-out trajectory converged; raise --validation or teacher settings")
    data = {
        "recipe": str(args.recipe),
        "overrides": list(args.overrides),
        "task": cfg.task.name,
        "task_options": dict(cfg.task.options or {}),
        "seed": cfg.seed,
        "sizes": args.sizes,
        "epochs": args.epochs,
        "variants": args.variants,
        "pool": pool,
        "validation": args.validation,
        "train_trajectories": available,
        "heldout_trajectories": int(heldout.batch_size[0]),
        "unconverged": {"train": train_dropped, "heldout": val_dropped},
        "dropped_unconverged": bool(cfg.teacher.drop_unconverged),
        "horizon": int(train_all.batch_size[1]),
        "learner": {
            "batch_size": cfg.learner.batch_size,
            "lr": cfg.learner.lr,
            "weight_decay": cfg.learner.weight_decay,
            "grad_clip": cfg.learner.grad_clip,
            "averaging_fraction": cfg.learner.averaging_fraction,
        },
        "results": {},
    }
    policies: dict = {}
    for variant in args.variants:
        data["results"][variant], policies[variant] = {}, {}
        for n in args.sizes:
            _log(f"{variant} N={n}: {args.epochs} epochs")
            res, state = _fit(cfg, task, variant, train_all[:n], heldout, args.epochs)
            data["results"][variant][str(n)] = res
            policies[variant][str(n)] = state
            _log(
                f"{variant} N={n}: final train Q_BC={res['final_train_q_bc']:.3e} held-out "
                f"Q_BC={res['final_heldout_q_bc']:.3e} ({res['wall_s']:.1f}s)"
            )
    text = json.dumps(data, indent=2) + "\n"
    atomic_write(out / "learning_curves.json", lambda p: p.write_text(text))
    atomic_torch_save(
        {"policies": policies, "train": train_all, "heldout": heldout, "settings": data},
        out / "learning_curves.pt",
    )
    _plot(out / "learning_curves.png", data)
    print(_table(data))
    _log(f"wrote {out / 'learning_curves.json'}, {out / 'learning_curves.png'}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
