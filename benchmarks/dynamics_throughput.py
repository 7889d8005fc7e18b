"""Per-sample throughput of the batched rigid-body dynamics against Pinocchio (issue 3 §5).

Times ``RigidBodyModel.forward_dynamics``, ``RigidBodyDynamics.step`` (the call the DDP teacher's
rollouts make) and ``RigidBodyDynamics.linearize`` (analytic RNEA derivatives + Cholesky, and the
``torch.func`` ``vmap(jacrev)`` default at batch <= 1k) for ``KukaIiwa(3)`` and ``KukaIiwa(7)`` at
batch 1, 32, 1k and 100k, and Pinocchio's ``aba`` and
``computeABADerivatives`` called per sample from Python (when installed; 3-DOF via
``buildReducedModel``). Prints µs per sample and the ratio Pinocchio / ours (> 1: ours faster).
Single thread on both sides (``torch.set_num_threads(1)``); every time is the best of several
repeats. Run:
``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/dynamics_throughput.py [--dtype float64]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from torchrl_veronica.systems import KukaIiwa


def _per_sample(fn, batch: int, reps: int, repeats: int = 3) -> float:
    """Best of ``repeats`` timings of ``reps`` calls (the machine may be shared: min is robust)."""
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(reps):
            fn()
        best = min(best, (time.perf_counter() - start) / (reps * batch))
    return best


def _pinocchio(dof: int, n: int = 1000) -> tuple[float, float] | None:
    try:
        import pinocchio as pin
    except ImportError:
        return None
    kuka = KukaIiwa(dof)
    model = pin.buildModelFromUrdf(kuka.urdf_path)
    if kuka.locked_positions:
        locked = sorted(j + 1 for j in kuka.locked_positions)  # pinocchio joint ids: 1-based
        model = pin.buildReducedModel(model, locked, np.zeros(model.nq))
    data = model.createData()
    rng = np.random.default_rng(0)
    q, v, tau = (rng.uniform(-1, 1, (n, dof)) for _ in range(3))

    def loop(fn):
        return lambda: [fn(model, data, q[i], v[i], tau[i]) for i in range(n)]

    t_aba = _per_sample(loop(pin.aba), n, 1, repeats=5)
    t_der = _per_sample(loop(pin.computeABADerivatives), n, 1, repeats=5)
    return t_aba, t_der


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    parser.add_argument("--batches", default="1,32,1000,100000")
    args = parser.parse_args()
    torch.set_num_threads(1)
    dtype = getattr(torch, args.dtype)
    batches = [int(b) for b in args.batches.split(",")]
    print(f"torch {torch.__version__}, {args.dtype}, 1 thread; times in µs per sample")
    header = (
        f"{'dof':>3} {'batch':>7} | {'FD':>9} {'pin ABA':>8} {'ratio':>6} | {'step':>9} | "
        f"{'linearize':>9} {'pin dABA':>8} {'ratio':>6} | {'jacrev lin':>10}"
    )
    print(header)
    print("-" * len(header))
    for dof in (3, 7):
        dyn = KukaIiwa(dof).to(dtype)
        model = dyn.model
        pin_t = _pinocchio(dof)
        for batch in batches:
            g = torch.Generator().manual_seed(0)
            x = (torch.rand(batch, 2 * dof, generator=g, dtype=dtype) * 2 - 1).contiguous()
            u = (torch.rand(batch, dof, generator=g, dtype=dtype) * 2 - 1) * 20
            q, qd = x[:, :dof], x[:, dof:]
            reps = 20 if batch <= 32 else (5 if batch <= 1000 else 1)
            t_fd = _per_sample(
                lambda m=model, q=q, qd=qd, u=u: m.forward_dynamics(q, qd, u), batch, reps
            )
            t_step = _per_sample(lambda d=dyn, x=x, u=u: d.step(x, u), batch, reps)
            t_lin = _per_sample(lambda d=dyn, x=x, u=u: d.linearize(x, u), batch, reps)
            jac = ""
            if batch <= 1000:
                dyn.linearize_method = "autodiff"
                t_jac = _per_sample(
                    lambda d=dyn, x=x, u=u: d.linearize(x, u), batch, max(1, reps // 5)
                )
                dyn.linearize_method = "analytic"
                jac = f"{t_jac * 1e6:10.2f}"
            if pin_t is None:
                pa = pd = ra = rd = "   n/a"
            else:
                pa, pd = f"{pin_t[0] * 1e6:8.2f}", f"{pin_t[1] * 1e6:8.2f}"
                ra, rd = f"{pin_t[0] / t_fd:6.2f}", f"{pin_t[1] / t_lin:6.2f}"
            print(
                f"{dof:>3} {batch:>7} | {t_fd * 1e6:9.2f} {pa} {ra} | {t_step * 1e6:9.2f} | "
                f"{t_lin * 1e6:9.2f} {pd} {rd} | {jac:>10}",
                flush=True,
            )


if __name__ == "__main__":
    main()
