"""``torch.compile`` (Inductor) on the kuka7 dynamics: compile time and speed-up, side by side.

Compiles ``RigidBodyDynamics._linearize_flat`` and ``step`` (``dynamic=True``: the DDP's active
batch shrinks as problems converge) and times eager against compiled at several numbers of
samples per call, reporting the first-call (compile) time apart and the largest difference of
the results. Run it twice to see the effect of Inductor's on-disk cache.

Usage:
    python benchmarks/dynamics_compile.py [--samples 300 2560 25600] [--dtype float64]
"""

from __future__ import annotations

import argparse
import time

import torch

from torchrl_veronica.tasks import make_task


def _mean_time(f, *args, repeats: int = 5):
    f(*args)
    t = time.perf_counter()
    for _ in range(repeats):
        out = f(*args)
    return (time.perf_counter() - t) / repeats, out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--samples", type=int, nargs="+", default=[300, 2560, 25600])
    p.add_argument("--dtype", choices=["float32", "float64"], default="float64")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    dyn = make_task("kuka7_reach", joint_damping=0.0).dynamics.to(dtype=dtype)
    lin_c = torch.compile(dyn._linearize_flat, dynamic=True)
    step_c = torch.compile(dyn.step, dynamic=True)
    task = make_task("kuka7_reach", joint_damping=0.0)
    for n in args.samples:
        x = task.sample(n, generator=torch.Generator().manual_seed(0))["state"].to(dtype)
        u = torch.randn(n, dyn.control_dim, dtype=dtype, generator=torch.Generator().manual_seed(1))
        t = time.perf_counter()
        lin_c(x, u)
        step_c(x, u)
        first = time.perf_counter() - t
        te, (fx, _) = _mean_time(dyn._linearize_flat, x, u)
        ts, xn = _mean_time(dyn.step, x, u)
        tc, (fx_c, _) = _mean_time(lin_c, x, u)
        tsc, xn_c = _mean_time(step_c, x, u)
        print(
            f"{n} samples: first compiled call {first:.1f} s; linearize {te * 1e3:.2f} -> "
            f"{tc * 1e3:.2f} ms ({te / tc:.2f}x), step {ts * 1e3:.2f} -> {tsc * 1e3:.2f} ms "
            f"({ts / tsc:.2f}x); max |diff| f_x {float((fx - fx_c).abs().max()):.1e}, "
            f"x' {float((xn - xn_c).abs().max()):.1e}",
            flush=True,
        )


if __name__ == "__main__":
    main()
