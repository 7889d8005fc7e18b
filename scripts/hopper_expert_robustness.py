"""How robust are the hopper's DDP demonstrations? (evidence for ``hopper_hop``'s ``R``)

Solves ``--n`` held-out hops of ``hopper_hop`` (task options from ``--options``, e.g.
``'{"R": 1e-4}'``) with the recipe's box-DDP, then rolls out, batched over the hops:

* the DDP controls open loop in the torch model (the solution itself) and in PyBullet (the
  paper's TO baseline);
* the DDP's own local policy ``u = clip(U_t + K_t (x − X_t))`` (``TrackingPolicy``) in the torch
  model under uniform transition noise ζ = ``--noise`` and undisturbed in PyBullet: if even the
  expert's own feedback falls, a policy cloned from it cannot be expected to stand;
* the designed hop of the warm start as a closed-loop joint PD (``DesignedHopController``),
  for scale;
* with ``--demos N`` (issue 22): a *time-invariant* law built from ``N`` training hops of their
  own seed (``--demo-seed``), ``u = clip(U_j + K_j (x − X_j))`` at the demonstration point
  ``j`` (any hop, any time) nearest to the goal-relative state (``NearestDemonstrationPolicy``),
  and the same law restricted to the points of the current time step: can a state-feedback
  policy, which has no clock, reproduce the hops at all?

Prints the median cost, the shares ending upright and upright at the target, the mean task
error and the gait (``HopperHopTask.gait_metrics``: hopped, flight phases, apex) of each, the
median over hops of the largest feedback gain, and the median sliding speed
of loaded contacts (``f_n > 5`` N) along the DDP solutions.

    python scripts/hopper_expert_robustness.py --options '{"R": 1e-4}' --n 32 --seed 77
    python scripts/hopper_expert_robustness.py --n 64 --demos 256
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from torchrl.envs import TransformedEnv

from torchrl_veronica.collectors import (
    OpenLoopPolicy,
    TrackingPolicy,
    make_condition_env,
    rollout,
    rollout_metrics,
    solve_baseline,
)
from torchrl_veronica.config import load_config
from torchrl_veronica.envs import TorchTaskEnv, TransitionNoise
from torchrl_veronica.keys import ACTION, GOAL, STATE
from torchrl_veronica.run import run_task
from torchrl_veronica.tasks.hopper_hop import DesignedHopController


class NearestDemonstrationPolicy:
    """``u = clip(U_j + K_j (x − X_j))`` at the demonstration point ``j`` nearest to ``x`` (in
    goal-relative coordinates, base ``x`` minus the target, each entry over its std), batched.

    ``per_step=False``: ``j`` ranges over every hop and time step (a law without a clock, as a
    policy is); ``True``: over the points of the current step only (the time-varying analogue).
    """

    def __init__(self, sol, goals, goal, low, high, *, per_step: bool) -> None:
        rel = sol["state"][:, :-1].double().clone()
        rel[..., 0] -= goals.double()
        self.points, self.actions = rel, sol["action"].double()
        self.gains = sol["feedback_gain"].double()
        self.scale = rel.reshape(-1, rel.shape[-1]).std(0).clamp(min=1e-9)
        self.goal, self.low, self.high = goal.double(), low.double(), high.double()
        self.per_step, self.t = per_step, 0

    def __call__(self, td):
        x = td.get(STATE).double().clone()
        x[:, 0] -= self.goal[:, 0]
        t = min(self.t, self.points.shape[1] - 1)
        self.t += 1
        nx, nu = self.points.shape[-1], self.actions.shape[-1]
        if self.per_step:
            pts, us, ks = self.points[:, t], self.actions[:, t], self.gains[:, t]
        else:
            pts = self.points.reshape(-1, nx)
            us, ks = self.actions.reshape(-1, nu), self.gains.reshape(-1, nu, nx)
        j = torch.cdist(x / self.scale, pts / self.scale).argmin(1)
        u = us[j] + (ks[j] @ (x - pts[j]).unsqueeze(-1)).squeeze(-1)
        td.set(ACTION, torch.maximum(torch.minimum(u, self.high), self.low).to(td.get(STATE)))
        return td


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recipe", default="recipes/hopper.yaml")
    ap.add_argument("--options", default="{}", help="hopper_hop options as JSON")
    ap.add_argument("--n", type=int, default=32, help="held-out hops")
    ap.add_argument("--seed", type=int, default=77, help="seed of their starts")
    ap.add_argument("--noise", type=float, default=0.003, help="ζ of the torch-model noise")
    ap.add_argument("--demos", type=int, default=0, help="training hops of the nearest-point law")
    ap.add_argument("--demo-seed", type=int, default=1, help="seed of the training hops")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    opts = json.loads(args.options)
    cfg = load_config(args.recipe, [f"task.options={json.dumps(opts)}"])
    task = run_task(cfg)
    start = task.sample(args.n, generator=torch.Generator().manual_seed(args.seed))
    T, n = task.horizon, args.n

    began = time.perf_counter()
    sol = solve_baseline(task, start, cfg.teacher)
    print(
        f"task options {opts}: DDP of {n} hops {time.perf_counter() - began:.0f} s, "
        f"{int(sol['converged'].sum())} within tolerance, median model cost "
        f"{float(sol['task_cost'].median()):.3g}; largest |K| (median over hops) "
        f"{float(sol['feedback_gain'].abs().amax(dim=(1, 2, 3)).median()):.3g}"
    )

    def show(name: str, env, policy) -> None:
        m = rollout_metrics(task, rollout(env, policy, start, T))
        print(
            f"  {name:38s} median cost {float(m['cost'].median()):9.3g}   upright "
            f"{100 * float(m['upright'].mean()):3.0f} %   at the target "
            f"{100 * float(m['reached'].mean()):3.0f} %   task error "
            f"{float(m['task_error'].mean()):.3f} m   hopped "
            f"{100 * float(m['hopped'].mean()):3.0f} %"
            f"   flights {float(m['flight_phases'].mean()):.2f}   apex "
            f"{100 * float(m['apex_height'].median()):.1f} cm"
        )

    def tracking():
        return TrackingPolicy(
            sol["action"], sol["state"], sol["feedback_gain"], task.control_low,
            task.control_high,
        )  # fmt: skip

    def bullet():
        return make_condition_env(task, n, "undisturbed", cfg.evaluation)

    def noisy_model():
        return TransformedEnv(TorchTaskEnv(task, batch_size=n), TransitionNoise(args.noise))

    show(
        "DDP open loop, torch model",
        TorchTaskEnv(task, batch_size=n),
        OpenLoopPolicy(sol["action"]),
    )
    show("DDP open loop, PyBullet (TO baseline)", bullet(), OpenLoopPolicy(sol["action"]))
    torch.manual_seed(0)
    show(f"DDP local policy, torch model, ζ={args.noise:g}", noisy_model(), tracking())
    show("DDP local policy, PyBullet", bullet(), tracking())
    show(
        "designed hop PD, torch model",
        TorchTaskEnv(task, batch_size=n),
        DesignedHopController(task),
    )
    show("designed hop PD, PyBullet", bullet(), DesignedHopController(task))
    if args.demos:
        train = task.sample(args.demos, generator=torch.Generator().manual_seed(args.demo_seed))
        began = time.perf_counter()
        demo = solve_baseline(task, train, cfg.teacher)
        print(f"  {args.demos} training hops solved in {time.perf_counter() - began:.0f} s")
        for per_step, label in ((False, "time-invariant"), (True, "per time step")):

            def nearest(per_step=per_step):
                return NearestDemonstrationPolicy(
                    demo, train.get(GOAL), start.get(GOAL), task.control_low, task.control_high,
                    per_step=per_step,
                )  # fmt: skip

            show(
                f"nearest demo law, {label}, torch model",
                TorchTaskEnv(task, batch_size=n),
                nearest(),
            )
            show(f"nearest demo law, {label}, PyBullet", bullet(), nearest())
    X = sol["state"].to(task.dtype)
    _, vt, _, _, _ = task.dynamics._contact_state(X)
    fn, _ = task.dynamics.contact_forces(X)
    loaded = fn > 5.0
    print(f"  median sliding speed of loaded contacts: {float(vt.abs()[loaded].median()):.3f} m/s")


if __name__ == "__main__":
    main()
