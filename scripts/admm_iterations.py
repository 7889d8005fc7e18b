"""Every ADMM iteration's policy of a run, in PyBullet and on the run's own selection records.

A run's ``final.pt`` keeps the policy of every ADMM iteration (``iteration_policies``) beside the
one its ``admm.select`` rule kept. This rolls each of them out, undisturbed, in PyBullet from
the run's held-out starts (``evaluation.seed``) and prints per variant and iteration: Q_BC, the
torch-model validation record (``admm.select: validation`` runs), the PyBullet median and mean
cost, the shares ending upright and upright at the target (tasks with those tests), and which
iteration each selection rule keeps: ``q_bc`` (lowest Q_BC), ``last``, ``validation`` (lowest
validation mean cost) and, for validation runs, ``validation@K`` (the validation rule over the
first K iterations: what a shorter chain would have kept). The rules are fixed beforehand; the
PyBullet columns show what each choice gives, they do not choose. A multi-seed run is read
seed folder by seed folder; ``--json OUT`` writes the table.

    python scripts/admm_iterations.py runs/hopper [--variants stackelberg none] [--json t.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import torch

from torchrl_veronica import pipeline
from torchrl_veronica.collectors import evaluate_policies
from torchrl_veronica.config import load_config
from torchrl_veronica.run import SELECT_SCORE, final_checkpoint, run_task


def selections(history: list[dict]) -> dict[str, int]:
    """The iteration each rule of the pipeline keeps from a chain's ``history`` records (ties:
    the earlier), ``validation@K`` over the first K records."""
    score = SELECT_SCORE
    out = {rule: min(history, key=score[rule])["iteration"] for rule in ("q_bc", "last")}
    if all("validation_cost_mean" in h for h in history):
        for k in range(1, len(history) + 1):
            best = min(history[:k], key=score["validation"])["iteration"]
            out["validation" if k == len(history) else f"validation@{k}"] = best
    return out


def iteration_table(run_dir: Path, variants: list[str] | None = None) -> dict:
    """``{variant: {"selections": {rule: iteration}, "iterations": [row, ...]}}``, one row per
    ADMM iteration: ``iteration``, ``q_bc``, ``validation_*`` (when recorded) and the PyBullet
    ``pybullet_cost_median``, ``pybullet_cost_mean`` [, ``pybullet_upright_percent``,
    ``pybullet_reached_percent``]."""
    cfg = load_config(run_dir / "config.yaml")
    task = run_task(cfg)
    ev = cfg.evaluation
    initial = task.sample(
        ev.num_initial_conditions, generator=torch.Generator().manual_seed(ev.seed)
    )
    baseline = pipeline.load_baseline(run_dir / "checkpoints" / "baseline.pt")
    finals, policies = {}, {}
    for variant in variants or [v for v in cfg.loss.variants if v != "ppo"]:
        final = torch.load(final_checkpoint(run_dir, variant), weights_only=True)
        if "iteration_policies" not in final:
            raise ValueError(
                f"{run_dir}/checkpoints/{variant}/final.pt has no iteration_policies "
                "(runs from before they were kept)"
            )
        finals[variant] = final
        for p, state in sorted(final["iteration_policies"].items()):
            policy = pipeline.build_policy(cfg, task)
            policy.load_state_dict(state)
            policies[f"{variant}/{p}"] = policy
    # one condition with the run's noise seed, every policy in one call (one baseline replay)
    one = dataclasses.replace(ev, conditions=("undisturbed",))
    res = evaluate_policies(task, policies, initial, one, baseline=baseline)["rollouts"]
    out = {}
    for variant, final in finals.items():
        rows = []
        for h in final["history"]:
            m = res["undisturbed"].get(f"{variant}/{h['iteration']}")
            row = {
                k: v
                for k, v in h.items()
                if k in ("iteration", "q_bc") or k.startswith(("validation_", "model_validation_"))
            }
            if m is not None:
                row["pybullet_cost_median"] = float(m["cost"].median())
                row["pybullet_cost_mean"] = float(m["cost"].mean())
                for flag in ("upright", "reached"):
                    if flag in m:
                        row[f"pybullet_{flag}_percent"] = 100.0 * float(m[flag].mean())
            rows.append(row)
        out[variant] = {"selections": selections(final["history"]), "iterations": rows}
    return out


def _print(run: Path, table: dict) -> None:
    print(f"{run}: every ADMM iteration's policy, undisturbed PyBullet on the held-out starts")
    for variant, t in table.items():
        kept = {}
        for rule, p in t["selections"].items():
            kept.setdefault(p, []).append(rule)
        print(f"  {variant}")
        for row in t["iterations"]:
            cells = [f"it {row['iteration']}", f"Q_BC {row['q_bc']:.3g}"]
            # validation_* ran where admm.validation_env said; with PyBullet, the model's beside
            views = [("model_validation_", "model val."), ("validation_", "PyBullet val.")]
            if "model_validation_cost_mean" not in row:
                views = [("validation_", "model val.")]
            for prefix, name in views:
                if f"{prefix}cost_mean" in row:
                    cells.append(f"{name} mean {row[f'{prefix}cost_mean']:.3g}")
                    if f"{prefix}upright_percent" in row:
                        cells.append(f"up {row[f'{prefix}upright_percent']:.0f} %")
            if "pybullet_cost_median" in row:
                cells.append(
                    f"PyBullet median {row['pybullet_cost_median']:.3g} "
                    f"mean {row['pybullet_cost_mean']:.3g}"
                )
                for flag, name in (("upright", "upright"), ("reached", "at target")):
                    if f"pybullet_{flag}_percent" in row:
                        cells.append(f"{name} {row[f'pybullet_{flag}_percent']:.0f} %")
            rules = kept.get(row["iteration"])
            print("    " + ", ".join(cells) + (f"  <- {', '.join(rules)}" if rules else ""))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--variants", nargs="*", default=None)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    seeds = sorted(args.run_dir.glob("seed[0-9]*"))
    tables = {}
    for run in seeds or [args.run_dir]:
        tables[str(run)] = iteration_table(run, args.variants)
        _print(run, tables[str(run)])
    if args.json is not None:
        args.json.write_text(json.dumps(tables, indent=1))


if __name__ == "__main__":
    main()
