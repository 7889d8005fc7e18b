"""Where and why a run's hopper policies fail in PyBullet (evidence for ``docs/reproduction.md``
section 11).

Rolls each variant of a finished ``hopper_hop`` run out from the run's held-out starts
(``evaluation.seed``), undisturbed, in PyBullet and in the torch model, and prints per variant:

* the shares ending upright and upright at the target;
* how many rollouts left the ground (≥ 3 steps with both heel and toe 5 mm above it) and, of
  those that fell, how many fell before their first lift-off (in the push) or after it;
* the torch model's one-step prediction error on the PyBullet transitions of upright states, by
  contact mode (flight, double support, heel only, toe only): RMS per state entry of
  ``f(x_t, u_t) − x_{t+1}``. Flight agrees to round-off; contact is where the model gap is.

    python scripts/hopper_failure_modes.py runs/hopper [--variants none stackelberg]
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

import torch

from torchrl_veronica import load_policy
from torchrl_veronica.collectors import rollout, rollout_metrics
from torchrl_veronica.config import load_config
from torchrl_veronica.envs import BulletTaskEnv, TorchTaskEnv
from torchrl_veronica.run import run_task

#: Gap (m) above which a contact point counts as off the ground.
AIR_GAP = 0.005
STATE_NAMES = ("x", "z", "θ", "hip", "knee", "ẋ", "ż", "θ̇", "q̇hip", "q̇knee")


def fall_breakdown(task, states: torch.Tensor, min_air_steps: int = 3) -> dict[str, int]:
    """Counts over rollouts ``states [B, T+1, 10]``: ``flew`` (≥ ``min_air_steps`` steps with
    both contacts above :data:`AIR_GAP`), ``fell`` (not upright at some step), and of those
    ``fell_before_liftoff`` (the first non-upright step comes before the first airborne one,
    or the rollout never left the ground) and ``fell_after_liftoff``."""
    b = states.shape[0]
    gaps = task.dynamics.contact_gaps(states.reshape(-1, states.shape[-1])).reshape(b, -1, 2)
    air = gaps.min(-1).values > AIR_GAP
    up = task.upright(states)
    fell = ~up.all(1)
    t_fall = torch.where(fell, (~up).float().argmax(1), torch.full((b,), -1))
    t_air = torch.where(air.any(1), air.float().argmax(1), torch.full((b,), -1))
    before = fell & ((t_air < 0) | (t_fall < t_air))
    return {
        "rollouts": b,
        "flew": int((air.sum(1) >= min_air_steps).sum()),
        "fell": int(fell.sum()),
        "fell_before_liftoff": int(before.sum()),
        "fell_after_liftoff": int((fell & ~before).sum()),
    }


def one_step_errors(task, states: torch.Tensor, actions: torch.Tensor) -> dict[str, tuple]:
    """``{mode: (count, rms [10])}``: RMS of ``f(x_t, u_t) − x_{t+1}`` (the task's torch model,
    in float64) over the upright transitions of each contact mode, for PyBullet rollouts
    ``states [B, T+1, 10]``, ``actions [B, T, 2]``. Modes hold for both ends of the step."""
    dyn = copy.deepcopy(task.dynamics).double()
    x = states[:, :-1].reshape(-1, states.shape[-1]).double()
    y = states[:, 1:].reshape(-1, states.shape[-1]).double()
    u = actions.reshape(-1, actions.shape[-1]).double()
    err = dyn.step(x, u) - y
    g0, g1 = dyn.contact_gaps(x), dyn.contact_gaps(y)
    up = task.upright(x)
    modes = {
        "flight": (g0.min(-1).values > 2 * AIR_GAP) & (g1.min(-1).values > 2 * AIR_GAP),
        "double support": (g0.max(-1).values < 0) & (g1.max(-1).values < 0),
        "heel only": (g0[:, 0] < 0) & (g0[:, 1] > AIR_GAP) & (g1[:, 1] > AIR_GAP),
        "toe only": (g0[:, 1] < 0) & (g0[:, 0] > AIR_GAP) & (g1[:, 0] > AIR_GAP),
    }
    out = {}
    for name, sel in modes.items():
        sel = sel & up
        rms = (
            err[sel].pow(2).mean(0).sqrt() if bool(sel.any()) else err.new_full((10,), float("nan"))
        )
        out[name] = (int(sel.sum()), rms)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--variants", nargs="*", default=None, help="default: every trained one")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = load_config(args.run_dir / "config.yaml")
    task = run_task(cfg)
    if not hasattr(task, "upright"):
        raise SystemExit(f"{args.run_dir}: task {task.name!r} has no upright test (not a hopper)")
    ev = cfg.evaluation
    n = ev.num_initial_conditions
    starts = task.sample(n, generator=torch.Generator().manual_seed(ev.seed))
    for variant in args.variants or list(cfg.loss.variants):
        policy = load_policy(args.run_dir, variant)
        print(f"{variant}:")
        for name, env in (
            ("PyBullet", BulletTaskEnv(task, n, dtype=task.dtype)),
            ("torch model", TorchTaskEnv(task, batch_size=n)),
        ):
            m = rollout_metrics(task, rollout(env, policy, starts, task.horizon))
            f = fall_breakdown(task, m["states"].double())
            print(
                f"  {name:11s} upright {100 * float(m['upright'].mean()):3.0f} %, at the target "
                f"{100 * float(m['reached'].mean()):3.0f} %; left the ground {f['flew']}/{n}, "
                f"fell {f['fell']} ({f['fell_before_liftoff']} before lift-off, "
                f"{f['fell_after_liftoff']} after)"
            )
            if name == "PyBullet":
                errors = one_step_errors(task, m["states"], m["actions"])
            env.close()
        print("  torch model one-step error on PyBullet's upright transitions (RMS):")
        for mode, (count, rms) in errors.items():
            cells = " ".join(f"{s} {v:.1e}" for s, v in zip(STATE_NAMES, rms.tolist(), strict=True))
            print(f"    {mode:14s} n={count:5d}  {cells}")


if __name__ == "__main__":
    main()
