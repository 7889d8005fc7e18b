"""evaluate_policies_sharded: the disturbed-rollout evaluation split over Ray workers gives the
in-process evaluation's metrics and traces (same noise draws per rollout, same baseline rows),
whichever share holds the plotted start."""

from __future__ import annotations

import pytest
import torch

from torchrl_veronica.collectors import evaluate_policies, evaluate_policies_sharded, solve_baseline
from torchrl_veronica.config import EvaluationConfig, TeacherConfig
from torchrl_veronica.modules import make_policy
from torchrl_veronica.tasks import make_task

B = 5  # 2 workers: starts 0-2 and 3-4


def _nest_close(a, b, path=""):
    if isinstance(b, dict):
        assert set(a) == set(b), path
        for k in b:
            _nest_close(a[k], b[k], f"{path}/{k}")
    else:
        assert a.shape == b.shape and a.dtype == b.dtype, path
        # float round-off only: the batched policy and float64 cost see other batch sizes
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=path)


@pytest.fixture(scope="module")
def setup():
    task = make_task("kuka_pick_place", horizon=30)
    initial = task.sample(B, generator=torch.Generator().manual_seed(4))
    torch.manual_seed(1)
    policies = {
        name: make_policy("mlp", task.obs_dim, task.control_dim, hidden=(16, 16)).to(task.dtype)
        for name in ("a", "b")
    }
    baseline = solve_baseline(task, initial, TeacherConfig(max_iterations=10))
    return task, initial, policies, baseline


@pytest.mark.slow  # starts Ray workers: CI (VERONICA_SLOW=1)
@pytest.mark.parametrize("plot_index", [1, 4])
def test_sharded_evaluation_equals_in_process(setup, ray_session, plot_index):
    task, initial, policies, baseline = setup
    cfg = EvaluationConfig(
        num_initial_conditions=B, seed=3, sensor_noise_zeta=0.05, transition_noise_zeta=0.02,
        plot_index=plot_index,
    )  # fmt: skip
    ref = evaluate_policies(task, policies, initial, cfg, baseline=baseline)
    out = evaluate_policies_sharded(task, policies, initial, cfg, baseline=baseline, num_workers=2)
    assert set(out) == set(ref)
    assert {"rollouts", "traces", "baseline", "grasp_traces", "baseline_mode"} <= set(ref)
    assert out["baseline_mode"] == ref["baseline_mode"]
    _nest_close(
        {k: v for k, v in out.items() if k != "baseline_mode"},
        {k: v for k, v in ref.items() if k != "baseline_mode"},
    )
    # the noise conditions really changed the rollouts (so equal noise draws were needed)
    clean = ref["rollouts"]["undisturbed"]["a"]["cost"]
    for condition in ("sensor_noise", "transition_noise", "model_mismatch"):
        assert float((ref["rollouts"][condition]["a"]["cost"] - clean).abs().max()) > 1e-3


def test_bad_arguments(setup):
    task, initial, policies, baseline = setup
    cfg = EvaluationConfig(num_initial_conditions=B)
    with pytest.raises(ValueError, match="num_workers must be an integer >= 1, got 0"):
        evaluate_policies_sharded(task, policies, initial, cfg, baseline=baseline, num_workers=0)
    with pytest.raises(ValueError, match=r"baseline must be a TensorDict\[5\]"):
        evaluate_policies_sharded(
            task, policies, initial, cfg, baseline=baseline[:3], num_workers=2
        )
