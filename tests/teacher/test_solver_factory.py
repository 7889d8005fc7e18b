"""``make_solver``: the recipe's options reach the box-DDP (against a hand-built ``BoxDDP``), and
the teacher layer imports nothing from the layers below it."""

import ast
import pathlib

import torch

import torchrl_veronica
from torchrl_veronica.config import TeacherConfig
from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import BoxDDP, QuadraticCost, make_solver

ROOT = pathlib.Path(torchrl_veronica.__file__).parent


def _by_hand(task, warm_start, **options):
    return BoxDDP(
        task.dynamics, QuadraticCost(task.Q, task.R, task.Qf), task.horizon,
        control_low=task.control_low, control_high=task.control_high,
        warm_start=warm_start, **options,
    )  # fmt: skip


def test_make_solver_solves_as_a_hand_built_box_ddp():
    task = make_task("cartpole_swingup", horizon=12)
    init = task.sample(4, generator=torch.Generator().manual_seed(0))
    x0, goal = init["state"], task.goal_state(init["goal"])
    options = dict(max_iterations=4, tolerance=1e-9, mu_init=1e-2, regularization="state",
                   box_gains="always")  # fmt: skip
    for warm in (True, False):
        got = make_solver(task, TeacherConfig(warm_start=warm, **options)).solve(x0, x_goal=goal)
        ref = _by_hand(task, None, **options).solve(
            x0, u_init=task.initial_actions(x0, goal) if warm else None, x_goal=goal
        )
        for key in ("state", "action", "cost", "iterations"):
            torch.testing.assert_close(got[key], ref[key], rtol=0, atol=0)
    # the options are the recipe's, not BoxDDP's defaults
    assert not torch.equal(
        make_solver(task, TeacherConfig(warm_start=True)).solve(x0, x_goal=goal)["action"],
        got["action"],
    )


def test_max_batch_reaches_the_box_ddp():
    """``teacher.max_batch``: the solver iterates at most that many problems at once, with the
    final costs of the one-batch solve (float32 dynamics: batch-size-dependent round-off moves
    the controls by up to ~1e-3 and the costs by ~1e-6 relative, even between two batch sizes
    of the plain solver; the exact equality is checked in float64 in test_box_ddp_max_batch)."""
    task = make_task("kuka3_reach", horizon=10)
    init = task.sample(5, generator=torch.Generator().manual_seed(1))
    x0, goal = init["state"], task.goal_state(init["goal"])
    assert make_solver(task, TeacherConfig()).max_batch is None
    solver = make_solver(task, TeacherConfig(max_batch=2, max_iterations=6, tolerance=1e-9))
    assert solver.max_batch == 2
    sizes = []
    lin = task.dynamics.linearize
    task.dynamics.linearize = lambda x, u: (sizes.append(x.shape[0]), lin(x, u))[1]
    try:
        got = solver.solve(x0, x_goal=goal)
    finally:
        del task.dynamics.linearize
    assert max(sizes) == 2 and sum(sizes) == int(got["iterations"].sum())
    ref = make_solver(task, TeacherConfig(max_iterations=6, tolerance=1e-9)).solve(x0, x_goal=goal)
    torch.testing.assert_close(got["cost"], ref["cost"], rtol=1e-5, atol=0)


def _imported_modules(path: pathlib.Path) -> set[str]:
    """Absolute names of the torchrl_veronica modules ``path`` imports (lazy imports included)."""
    package = ["torchrl_veronica", *path.parent.relative_to(ROOT).parts]
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            mod = ".".join([*base, *([node.module] if node.module else [])])
            names |= {mod} | {f"{mod}.{alias.name}" for alias in node.names}
    return {n for n in names if n.startswith("torchrl_veronica.")}


def test_teacher_imports_no_lower_layer():
    lower = {"data", "envs", "modules", "learner", "collectors", "evaluation", "dagger",
             "ensemble_learner", "config", "pipeline", "cli"}  # fmt: skip
    files = sorted((ROOT / "teacher").glob("*.py"))
    assert any(f.name == "solver_factory.py" for f in files)
    bad = {
        f.name: sorted(m for m in _imported_modules(f) if m.split(".")[1] in lower) for f in files
    }
    assert not any(bad.values()), bad
    # the parser resolves relative imports (``from .box_ddp import BoxDDP``)
    assert "torchrl_veronica.teacher.box_ddp.BoxDDP" in _imported_modules(
        ROOT / "teacher" / "solver_factory.py"
    )
