"""NeighbourWarmStart: a problem that is its own neighbour gets the neighbour's solution as its
guess; the nearest warm start reaches the plain solve's costs (the plain solve of the same
problems is the reference); the factory, ADMMTeacher and config wire it; bad values fail."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from torchrl_veronica import keys
from torchrl_veronica.collectors import solve_baseline
from torchrl_veronica.config import TeacherConfig, load_config
from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import (
    ADMMTeacher,
    BoxDDP,
    NeighbourWarmStart,
    QuadraticCost,
    make_solver,
)
from torchrl_veronica.teacher.neighbour_warm_start import nearest_seeds, seed_indices

N, SEEDS = 24, 6


@pytest.fixture(scope="module")
def kuka3():
    task = make_task("kuka3_reach", horizon=40)
    task.dynamics.double()
    initial = task.sample(N, generator=torch.Generator().manual_seed(5))
    x0 = initial["state"].double()
    goal = task.goal_state(initial["goal"].double())
    return task, initial.apply(lambda t: t.double()), x0, goal


def _ddp(task, **kw):
    cost = QuadraticCost(task.Q.double(), task.R.double(), task.Qf.double())
    return BoxDDP(
        task.dynamics, cost, task.horizon, max_iterations=100, tolerance=1e-8,
        warm_start=task.initial_actions, **kw,
    )  # fmt: skip


@pytest.fixture(scope="module")
def plain(kuka3):
    task, _, x0, goal = kuka3
    return _ddp(task).solve(x0, x_goal=goal)


def test_a_problem_that_is_its_own_neighbour_gets_its_solution(kuka3, plain):
    task, _, x0, goal = kuka3
    nn = NeighbourWarmStart(_ddp(task), SEEDS, candidates=3)
    u, src = nn.guesses(x0[:5], goal[:5], x0, goal, plain)
    assert src.tolist() == [0, 1, 2, 3, 4]  # distance 0: itself, and its cost beats the others
    torch.testing.assert_close(u, plain[keys.ACTION][:5], rtol=0, atol=1e-10)
    # the same DDP from that guess stops at once, where the neighbour's solve stopped
    again = _ddp(task).solve(x0[:5], u_init=u, x_goal=goal[:5])
    assert (again[keys.ITERATIONS] <= 1).all()
    torch.testing.assert_close(again[keys.COST], plain[keys.COST][:5], rtol=1e-9, atol=0)


def test_nearest_warm_start_reaches_the_plain_costs(kuka3, plain):
    task, _, x0, goal = kuka3
    nn = NeighbourWarmStart(_ddp(task), SEEDS, candidates=3)
    out = nn.solve(x0, x_goal=goal)
    src = nn.last_sources
    seeds = seed_indices(N, SEEDS)
    assert src[seeds].eq(-1).all() and (src == -1).sum() == SEEDS
    rest = src != -1
    # the guesses of the other problems come from neighbours (the path under test), seeds only
    assert (src[rest] >= 0).sum() >= 3 and torch.isin(src[src >= 0], seeds).all()
    assert out[keys.CONVERGED].all() and plain[keys.CONVERGED].all()
    rel = (out[keys.COST] - plain[keys.COST]) / (1 + plain[keys.COST].abs())
    assert rel.abs().max() < 1e-6, rel
    # the seeds are solved exactly as the plain solve solves them (same problems, same solver)
    ref = _ddp(task).solve(x0[seeds], x_goal=goal[seeds])
    torch.testing.assert_close(out[keys.ACTION][seeds], ref[keys.ACTION], rtol=1e-9, atol=1e-9)
    # deterministic
    again = NeighbourWarmStart(_ddp(task), SEEDS, candidates=3).solve(x0, x_goal=goal)
    assert torch.equal(again[keys.ACTION], out[keys.ACTION])
    assert torch.equal(nn.last_sources, src)


def test_nearest_seeds_and_seed_indices_by_hand():
    seeds = torch.tensor([[0.0, 0.0], [3.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    query = torch.tensor([[0.9, 0.9], [2.0, 0.0], [0.0, 0.5]])
    # distances row 2: to seeds 0 and 2 both 0.5 (tie → lower index first)
    assert nearest_seeds(query, seeds, 2, chunk=2).tolist() == [[3, 2], [1, 3], [0, 2]]
    assert nearest_seeds(query, seeds, 9).shape == (3, 4)
    assert seed_indices(7, 3).tolist() == [0, 3, 6]
    assert seed_indices(3, 10).tolist() == [0, 1, 2]


def test_factory_and_admm_teacher_use_it_for_cold_solves_only(kuka3):
    task, initial, _, _ = kuka3
    base = dict(
        max_iterations=30, tolerance=1e-6, mu_init=1e-9, regularization="both",
        box_gains="after_full_step", warm_start=True,
    )  # fmt: skip
    assert isinstance(make_solver(task, SimpleNamespace(**base)), BoxDDP)
    off = make_solver(task, SimpleNamespace(**base, neighbour_seeds=0))
    assert isinstance(off, BoxDDP)
    solver = make_solver(task, SimpleNamespace(**base, neighbour_seeds=4, neighbour_candidates=2))
    assert isinstance(solver, NeighbourWarmStart)
    assert (solver.num_seeds, solver.candidates, solver.solver.max_iterations) == (4, 2, 30)
    teacher = ADMMTeacher(task, solver, rho_x=1.0, rho_u=1.0)
    teacher.reset(initial[:10])
    first = teacher.primal_to_update()
    assert solver.last_sources is not None and (solver.last_sources == -1).sum() == 4
    assert first[keys.CONVERGED].all()
    teacher.dual_update()
    teacher.primal_to_update()  # with ADMM targets and U^TO: the wrapped solver's own solve
    assert solver.last_sources is None
    # the TO baseline solve: the same costs as its plain solve; off by default
    on = solve_baseline(task, initial[:10], TeacherConfig(warm_start=True, neighbour_seeds=3))
    off = solve_baseline(task, initial[:10], TeacherConfig(warm_start=True))
    assert isinstance(make_solver(task, TeacherConfig()), BoxDDP)
    assert on[keys.CONVERGED].all() and off[keys.CONVERGED].all()
    torch.testing.assert_close(on[keys.COST], off[keys.COST], rtol=1e-6, atol=0)


def test_bad_arguments_raise_clear_errors(kuka3):
    task = kuka3[0]
    ddp = _ddp(task)
    with pytest.raises(ValueError, match=r"^num_seeds must be an integer >= 1, got 0$"):
        NeighbourWarmStart(ddp, 0)
    with pytest.raises(ValueError, match=r"^candidates must be an integer >= 1, got True$"):
        NeighbourWarmStart(ddp, 4, candidates=True)
    with pytest.raises(ValueError, match="already a NeighbourWarmStart"):
        NeighbourWarmStart(NeighbourWarmStart(ddp, 4), 4)
    with pytest.raises(ValueError, match="must be a BoxDDP or a ShardedSolver, got str"):
        NeighbourWarmStart("ddp", 4)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        (
            "teacher.neighbour_seeds=-1",
            "teacher.neighbour_seeds must be 0 (off) or a number of seed problems >= 1, got -1",
        ),
        ("teacher.neighbour_candidates=0", "teacher.neighbour_candidates must be >= 1, got 0"),
    ],
)
def test_bad_config_values_raise_clear_errors(override, message):
    with pytest.raises(ValueError) as err:
        load_config(None, [override])
    assert str(err.value) == message
    with pytest.raises(ValueError, match=r"teacher\.neighbour_seeds"):
        load_config(None, ["teacher.neighbour_seeds=many"])
    assert load_config(None, ["teacher.neighbour_seeds=512"]).teacher.neighbour_seeds == 512
    assert load_config(None, []).teacher.neighbour_seeds == 0
