"""The hopper's gait metrics (issue 22): flight phases, apex, forward distance and "hopped" on
hand-built state sequences (raising the base by h raises heel and toe by h), their report and
seed-aggregate tables, the gait plot, and the metrics of the designed hop in PyBullet."""

from __future__ import annotations

import pytest
import torch

from torchrl_veronica.evaluation.plots import make_plots
from torchrl_veronica.evaluation.report import build_report, render_markdown
from torchrl_veronica.tasks import make_task


@pytest.fixture(scope="module")
def task():
    t = make_task("hopper_hop", horizon=20)
    t.dynamics.double()
    return t


def _standing(task, heights, x_end=0.0):
    """States ``[1, T+1, 10]``: the rest posture with the base raised by ``heights [T+1]`` (m)
    and the base x moving linearly from 0 to ``x_end``."""
    h = torch.as_tensor(heights, dtype=torch.float64)
    s = task.rest_state.expand(h.numel(), 10).clone()
    s[:, 1] += h
    s[:, 0] = torch.linspace(0.0, x_end, h.numel(), dtype=torch.float64)
    return s.unsqueeze(0)


def test_flight_phases_apex_and_distance_by_hand(task):
    rest = float(task.dynamics.contact_gaps(task.rest_state).min())  # about -1.4 mm
    assert rest < 0  # standing: the soft contact penetrates
    up = task.flight_clearance - rest  # a raise that puts both contacts exactly at the clearance
    h = [0.0] * 21
    h[3:6] = [up + 0.01, up + 0.05, up + 0.02]  # one flight of 3 states, apex 5 cm over clearance
    h[9] = up + 0.2  # one airborne state: below flight_steps = 2, not a flight
    h[12:14] = [up + 0.001, up + 0.003]  # a second flight of 2 states
    h[16:18] = [up - 1e-4, up + 0.01]  # one state not clear enough: no flight
    states = _standing(task, h, x_end=0.3)
    goal = torch.tensor([[0.31]], dtype=torch.float64)
    g = task.gait_metrics(states, goal)
    assert g["flight_phases"].tolist() == [2.0]
    # the lower contact's clearance at the apex state: rest gap + raise
    assert g["apex_height"].item() == pytest.approx(rest + up + 0.05, abs=1e-12)
    assert g["forward_distance"].item() == pytest.approx(0.3, abs=1e-12)
    assert g["hopped"].tolist() == [1.0]  # upright, 1 cm from the target, two flights
    far = task.gait_metrics(states, torch.tensor([[0.36]], dtype=torch.float64))
    assert far["hopped"].tolist() == [0.0]  # 6 cm > target_tolerance
    flat = task.gait_metrics(_standing(task, [0.0] * 21, x_end=0.3), goal)
    assert flat["flight_phases"].tolist() == [0.0] and flat["apex_height"].tolist() == [0.0]
    assert flat["hopped"].tolist() == [0.0]  # at the target, but it slid there
    fallen = states.clone()
    fallen[0, 3:6, 2] = 1.2  # the same heights, but pitched over: lying, not flying
    assert task.gait_metrics(fallen, goal)["flight_phases"].tolist() == [1.0]
    with pytest.raises(ValueError, match=r"\[B, T\+1, 10\]"):
        task.gait_metrics(states[0], goal)


def _fake_results(n=4):
    ones, zeros = torch.ones(n, dtype=torch.float64), torch.zeros(n, dtype=torch.float64)
    hopped = torch.tensor([1.0, 1.0, 0.0, 1.0], dtype=torch.float64)
    m = {
        "cost": ones * 10, "task_error": torch.tensor([0.01, 0.02, 0.3, 0.04]),
        "total_variation": ones, "lipschitz": ones, "upright": ones, "reached": hopped,
        "flight_phases": torch.tensor([1.0, 2.0, 0.0, 1.0]),
        "apex_height": torch.tensor([0.05, 0.03, 0.0, 0.04]),
        "forward_distance": torch.tensor([0.2, 0.25, 0.0, 0.3]), "hopped": hopped,
    }  # fmt: skip
    base = {**m, "plan_hopped": ones, "plan_flight_phases": ones,
            "plan_apex_height": ones * 0.06, "plan_forward_distance": ones * 0.25}  # fmt: skip
    base["hopped"] = zeros
    return {"baseline": base, "rollouts": {"undisturbed": {"none": m}}}


def test_report_tables_the_gait(tmp_path):
    results = _fake_results()
    report = build_report(results)
    b, e = report["baseline"], report["results"]["undisturbed"]["none"]
    assert b["hopped_percent"] == 0.0 and b["plan_hopped_percent"] == 100.0
    assert e["hopped_percent"] == 75.0
    assert e["flight_phases"]["mean"] == pytest.approx(1.0)
    assert e["apex_height"]["median"] == pytest.approx(0.035)
    md = render_markdown(report)
    assert "## Gait" in md
    assert "| undisturbed | 75 % · 1.00 · 3.5 cm · 0.188 m |" in md
    assert "TO baseline in the simulator: 0 % · 1.00 · 3.5 cm · 0.188 m" in md
    assert "the TO plan in the torch model: 100 % · 1.00 · 6.0 cm · 0.250 m" in md
    assert "biased upward" not in md  # no transition noise evaluated: no caveat
    noisy = {
        **results,
        "rollouts": {**results["rollouts"], "transition_noise": results["rollouts"]["undisturbed"]},
    }
    assert "Under transition_noise the state noise moves the base height" in render_markdown(
        build_report(noisy)
    )
    paths = make_plots(results, tmp_path)
    assert tmp_path / "gait.png" in paths and (tmp_path / "gait.png").stat().st_size > 1000


def test_seed_aggregate_keeps_the_gait():
    from torchrl_veronica.evaluation import aggregate_seed_reports

    reports = {0: build_report(_fake_results()), 1: build_report(_fake_results())}
    agg = aggregate_seed_reports(reports)
    cell = agg["results"]["undisturbed"]["none"]
    assert cell["hopped_percent"]["mean"] == 75.0 and cell["hopped_percent"]["std"] == 0.0
    assert agg["baseline"]["plan_hopped_percent"]["mean"] == 100.0
