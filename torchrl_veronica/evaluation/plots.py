"""PNG plots of an evaluation (paper Figures: cost percentiles, control smoothness, Q_BC/ADMM).

Uses matplotlib's non-interactive ``Agg`` backend; every function writes one PNG and returns
its path.
"""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch

from .metrics import percentile_curve
from .report import baseline_threshold_cost, variant_label

__all__ = [
    "make_plots",
    "plot_controls",
    "plot_cost_percentiles",
    "plot_gait",
    "plot_grasp_torques",
    "plot_ppo_training",
    "plot_qbc",
]


def save_figure(fig, path: str | os.PathLike) -> Path:
    """Write ``fig`` to ``path`` (its folder created) at 100 dpi and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_cost_percentiles(
    results: dict, path: str | os.PathLike, *, unstable_factor: float = 2.0
) -> Path:
    """Cost-percentile curves per condition, all variants + TO baseline, capped at the cap."""
    conditions = list(results["rollouts"])
    base = torch.as_tensor(results["baseline"]["cost"]).double()
    cap = unstable_factor * baseline_threshold_cost(results["baseline"])[0]
    fig, axes = plt.subplots(1, len(conditions), figsize=(4 * len(conditions), 3.5), squeeze=False)
    for ax, cond in zip(axes[0], conditions, strict=True):
        pct, val = percentile_curve(base)
        ax.plot(pct, val.clamp(max=cap), "k--", label="TO baseline")
        for variant, m in results["rollouts"][cond].items():
            c = torch.as_tensor(m["cost"]).double().nan_to_num(nan=cap, posinf=cap)
            pct, val = percentile_curve(c)
            ax.plot(pct, val.clamp(max=cap), label=variant_label(variant))
        ax.set_ylim(0, cap * 1.05)
        ax.set_title(cond)
        ax.set_xlabel("percentile (%)")
        ax.set_ylabel("cumulative cost")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_controls(traces: dict, path: str | os.PathLike, *, joint_index: int = 0) -> Path:
    """Control vs time and control vs joint angle for one initial condition (undisturbed)."""
    first = next(iter(traces.values()))
    nu = torch.as_tensor(first["action"]).shape[-1]
    fig, axes = plt.subplots(nu, 2, figsize=(9, 3 * nu), squeeze=False)
    for name, tr in traces.items():
        u = torch.as_tensor(tr["action"]).double()
        x = torch.as_tensor(tr["state"]).double()[: u.shape[0]]
        style = "k--" if name == "baseline" else "-"
        label = "TO baseline" if name == "baseline" else variant_label(name)
        for j in range(nu):
            axes[j][0].plot(u[:, j], style, label=label)
            axes[j][1].plot(x[:, joint_index], u[:, j], style, label=label)
    for j in range(nu):
        axes[j][0].set_xlabel("time step")
        axes[j][0].set_ylabel(f"u[{j}]")
        axes[j][1].set_xlabel(f"state[{joint_index}]")
        axes[j][1].set_ylabel(f"u[{j}]")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_grasp_torques(grasp_traces: dict, path: str | os.PathLike) -> Path:
    """Each policy's torques vs time from one start, without and with the grasped object
    (solid: free arm, dashed: holding it), one row per joint (paper Fig. pick_and_place)."""
    first = next(iter(grasp_traces.values()))
    nu = torch.as_tensor(first["free"]["action"]).shape[-1]
    fig, axes = plt.subplots(nu, 1, figsize=(6, 2.6 * nu), squeeze=False, sharex=True)
    for k, (variant, tr) in enumerate(grasp_traces.items()):
        color = f"C{k}"
        for name, style in (("free", "-"), ("loaded", "--")):
            u = torch.as_tensor(tr[name]["action"]).double()
            for j in range(nu):
                lab = f"{variant_label(variant)}, {'no object' if name == 'free' else 'object'}"
                axes[j][0].plot(u[:, j], style, color=color, label=lab)
    for j in range(nu):
        axes[j][0].set_ylabel(f"torque u[{j}] (N m)")
    axes[-1][0].set_xlabel("time step")
    axes[0][0].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_rollout(traces: dict, path: str | os.PathLike, *, height_index: int = 1) -> Path:
    """One undisturbed rollout per policy (and the TO baseline): base height vs time step and
    the contact phases (heel and toe touching the ground: contact gap < 0), for tasks whose
    traces carry ``contact_gap [T+1, contacts]`` (the hopper)."""
    names = [n for n, tr in traces.items() if "contact_gap" in tr]
    fig, (ax_z, ax_c) = plt.subplots(
        2, 1, figsize=(8, 3 + 0.45 * len(names)), sharex=True, height_ratios=[2, 1]
    )
    for row, name in enumerate(names):
        tr = traces[name]
        x = torch.as_tensor(tr["state"]).double()
        style = "k--" if name == "baseline" else "-"
        label = "TO baseline" if name == "baseline" else variant_label(name)
        (line,) = ax_z.plot(x[:, height_index], style, label=label)
        gaps = torch.as_tensor(tr["contact_gap"]).double()
        for c, offset in zip(range(gaps.shape[-1]), (-0.15, 0.15), strict=False):
            steps = torch.nonzero(gaps[:, c] < 0).flatten()
            ax_c.scatter(
                steps, torch.full_like(steps, row, dtype=torch.float64) + offset,
                marker="|" if c == 0 else "_", color=line.get_color(), s=25,
            )  # fmt: skip
    ax_z.set_ylabel("base height (m)")
    ax_z.legend(fontsize=7)
    ax_c.set_yticks(range(len(names)))
    ax_c.set_yticklabels(["TO baseline" if n == "baseline" else variant_label(n) for n in names])
    ax_c.set_xlabel("time step")
    ax_c.set_title("contact phases (| heel, _ toe in contact)", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_gait(results: dict, path: str | os.PathLike, *, tolerance: float = 0.05) -> Path:
    """Gait over the held-out starts (the hopper), undisturbed: per policy and for the TO
    baseline (and its plan in the torch model), the share of rollouts that hopped (a flight
    phase, then upright within ``tolerance`` of the target), and each rollout's final distance
    to the target against its number of flight phases."""
    base = results["baseline"]
    plan = {k.removeprefix("plan_"): v for k, v in base.items() if k.startswith("plan_")}
    rows = {"TO plan (model)": plan, "TO baseline": base}
    rows.update(
        {variant_label(v): m for v, m in results["rollouts"].get("undisturbed", {}).items()}
    )
    rows = {n: m for n, m in rows.items() if "hopped" in m and "flight_phases" in m}
    fig, (ax_b, ax_s) = plt.subplots(1, 2, figsize=(10, 3.8))
    names = list(rows)
    shares = [100.0 * torch.as_tensor(rows[n]["hopped"]).double().mean().item() for n in names]
    ax_b.bar(range(len(names)), shares, color=[f"C{i}" for i in range(len(names))])
    ax_b.set_xticks(range(len(names)))
    ax_b.set_xticklabels(names, rotation=25, ha="right", fontsize=7)
    ax_b.set_ylabel("hopped (%)")
    ax_b.set_ylim(0, 100)
    for i, name in enumerate(names):
        m = rows[name]
        if "task_error" not in m:  # the plan: its final distance is not measured in the sim
            continue
        phases = torch.as_tensor(m["flight_phases"]).double()
        jitter = (torch.arange(phases.numel(), dtype=torch.float64) % 7 - 3) * 0.03
        ax_s.scatter(
            phases + jitter + 0.1 * (i - len(names) / 2),
            torch.as_tensor(m["task_error"]).double(), s=8, color=f"C{i}", label=name,
        )  # fmt: skip
    ax_s.axhline(tolerance, color="k", lw=0.8, ls="--")
    ax_s.set_yscale("log")
    ax_s.set_xlabel("flight phases per rollout")
    ax_s.set_ylabel("final distance to the target (m)")
    ax_s.legend(fontsize=6)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_qbc(admm_history: dict, path: str | os.PathLike) -> Path:
    """Q_BC vs ADMM iteration, one line per variant (paper Appendix D)."""
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for variant, hist in admm_history.items():
        ax.plot(
            [h["iteration"] for h in hist],
            [h["q_bc"] for h in hist],
            "o-",
            label=variant_label(variant),
        )
    ax.set_xlabel("ADMM iteration")
    ax.set_ylabel("Q_BC")
    ax.set_yscale("log")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_ppo_training(history: list[dict], path: str | os.PathLike) -> Path:
    """PPO's mean training-episode cost (stochastic policy, torch model) vs env steps."""
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot([h["frames"] for h in history], [h["episode_cost"] for h in history], "-")
    ax.set_xlabel("env steps")
    ax.set_ylabel("mean episode cost (training)")
    ax.set_yscale("log")
    ax.set_title(variant_label("ppo"))
    fig.tight_layout()
    return save_figure(fig, path)


def make_plots(
    results: dict,
    plot_dir: str | os.PathLike,
    *,
    admm_history: dict | None = None,
    unstable_factor: float = 2.0,
    joint_index: int = 0,
    ppo_history: list[dict] | None = None,
) -> list[Path]:
    """Write every plot into ``plot_dir``; return their paths (``ppo_history``: PPO's
    per-batch records, for ``ppo_training.png``)."""
    plot_dir = Path(plot_dir)
    paths = [
        plot_cost_percentiles(
            results, plot_dir / "cost_percentiles.png", unstable_factor=unstable_factor
        )
    ]
    if results.get("traces"):
        paths.append(
            plot_controls(results["traces"], plot_dir / "controls.png", joint_index=joint_index)
        )
        if any("contact_gap" in tr for tr in results["traces"].values()):
            paths.append(plot_rollout(results["traces"], plot_dir / "rollout.png"))
    if "hopped" in results.get("baseline", {}):
        paths.append(plot_gait(results, plot_dir / "gait.png"))
    if admm_history:
        paths.append(plot_qbc(admm_history, plot_dir / "q_bc.png"))
    if results.get("grasp_traces"):
        paths.append(plot_grasp_torques(results["grasp_traces"], plot_dir / "grasp_torques.png"))
    if ppo_history:
        paths.append(plot_ppo_training(ppo_history, plot_dir / "ppo_training.png"))
    return paths
