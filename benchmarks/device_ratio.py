"""GPU against CPU, side by side in one process: the teacher's box-DDP solve and a policy update.

What it measures, on each device in turn (``cpu`` and ``--device``, default ``cuda``), the same
problems and data:

* teacher: wall time of one ``make_solver(task, teacher settings).solve`` of B kuka7_reach
  problems (T = ``--horizon``, the PD warm start, ``--max-iterations``), float64 and float32,
  for each B of ``--batch-sizes``; trajectories per second and the GPU/CPU speed-up; the final
  costs' largest relative difference between the devices (float round-off, not a bug, when
  small);
* policy update: µs per sample-epoch of ``PolicyLearner.fit`` (2×64 tanh MLP, the SAR loss of
  the quick recipe) over M synthetic samples, buffer in memory on the device.

Each configuration runs once as a warm-up (CUDA context, kernels) before it is timed.

Usage::

    .venv/bin/python benchmarks/device_ratio.py [--device cuda] [--batch-sizes 256 4096]
        [--horizon 100] [--max-iterations 30] [--samples 65536] [--threads 16]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from types import SimpleNamespace

import torch
from tensordict import TensorDict

from torchrl_veronica.config import load_config
from torchrl_veronica.data import DemonstrationBuffer
from torchrl_veronica.pipeline import build_policy, make_loss, normalization_stats
from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import make_solver
from torchrl_veronica.training import PolicyLearner

ROOT = Path(__file__).resolve().parents[1]


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def teacher_time(device, dtype, b: int, args) -> tuple[float, torch.Tensor]:
    """(seconds, final costs) of one solve of ``b`` kuka7 problems on ``device``."""
    task = make_task("kuka7_reach", horizon=args.horizon)
    task.dynamics.to(dtype=dtype).to(device)
    cfg = load_config(ROOT / "recipes" / "quick.yaml")
    settings = cfg.teacher
    settings.max_iterations = args.max_iterations
    solver = make_solver(task, settings)
    init = task.sample(b, generator=torch.Generator().manual_seed(0))
    x_goal = task.goal_state(init["goal"])
    solver.solve(init["state"][:8], x_goal=x_goal[:8])  # warm-up
    _sync(device)
    t0 = time.perf_counter()
    out = solver.solve(init["state"], x_goal=x_goal)
    _sync(device)
    return time.perf_counter() - t0, out.get("cost").double().cpu()


def update_time(device, args) -> float:
    """µs per sample-epoch of the SAR policy update on ``device`` (second epoch)."""
    cfg = load_config(ROOT / "recipes" / "quick.yaml")
    g = torch.Generator().manual_seed(0)
    m = args.samples
    obs = torch.randn(m, 9, generator=g)
    action = 20 * torch.tanh(obs @ torch.randn(9, 3, generator=g))
    steps = torch.arange(m)
    demos = TensorDict(
        observation=obs, action=action, goal=obs[:, 6:].clone(), trajectory_id=steps // 150,
        time_index=steps % 150, cost=torch.zeros(m), batch_size=[m],
    )  # fmt: skip
    task = SimpleNamespace(obs_dim=9, control_dim=3, dtype=torch.float32, device=device)
    policy = build_policy(cfg, task, normalization_stats(demos))
    buffer = DemonstrationBuffer(batch_size=cfg.learner.batch_size, device=device)
    buffer.extend(demos)
    ends = []

    class Clock:
        def log_scalar(self, name, value, step=None):
            if len(ends) <= step:
                ends.append(time.perf_counter())

    learner = PolicyLearner(
        policy, make_loss(cfg, policy, "stackelberg"), epochs=2, logger=Clock(), seed=0
    )
    learner.fit(buffer, tag="bench")
    return 1e6 * (ends[1] - ends[0]) / m


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda")
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[256, 4096])
    p.add_argument("--horizon", type=int, default=100)
    p.add_argument("--max-iterations", type=int, default=30)
    p.add_argument("--samples", type=int, default=65536)
    p.add_argument("--threads", type=int, default=torch.get_num_threads())
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    gpu, cpu = torch.device(args.device), torch.device("cpu")
    print(f"torch {torch.__version__}, {args.threads} CPU thread(s), {gpu}: ", end="")
    print(torch.cuda.get_device_name(gpu) if gpu.type == "cuda" else "-")
    print(f"\nteacher: kuka7_reach, T={args.horizon}, <= {args.max_iterations} iterations")
    print(
        f"{'dtype':<8}{'B':>6}{'CPU s':>9}{'GPU s':>9}{'GPU/CPU speed-up':>18}{'cost rel diff':>15}"
    )
    for dtype in (torch.float64, torch.float32):
        for b in args.batch_sizes:
            tc, cc = teacher_time(cpu, dtype, b, args)
            tg, cg = teacher_time(gpu, dtype, b, args)
            diff = float(((cg - cc).abs() / cc.abs().clamp_min(1e-12)).max())
            name = str(dtype).split(".")[-1]
            print(f"{name:<8}{b:>6}{tc:>9.2f}{tg:>9.2f}{tc / tg:>18.2f}{diff:>15.2e}")
    uc, ug = update_time(cpu, args), update_time(gpu, args)
    print(f"\npolicy update (SAR, B=512, M={args.samples}): µs per sample-epoch")
    print(f"CPU {uc:.2f}, GPU {ug:.2f}, GPU/CPU speed-up {uc / ug:.2f}")


if __name__ == "__main__":
    main()
