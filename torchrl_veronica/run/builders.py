"""What a run builds from its recipe: the task, the policy, each variant's loss, the ADMM
teacher, the demonstration buffer, the logger; and the measures the chain reads off a policy
(Q_BC, the per-action RMSE, the normalization statistics and scales)."""

from __future__ import annotations

import os

import torch
from tensordict import TensorDict

from .._utils import derive_seed
from ..config import PPO, RecipeConfig
from ..keys import ACTION, OBSERVATION
from .folder import RunFolder, log

__all__ = [
    "LOSS_KEYS",
    "ModelSteps",
    "action_scale",
    "add_steps",
    "bc_rmse_per_action",
    "build_policy",
    "converged_demonstrations",
    "is_admm",
    "loss_action_scale",
    "make_buffer",
    "make_logger",
    "make_loss",
    "make_task",
    "make_teacher",
    "normalization_stats",
    "observation_scale",
    "q_bc",
    "sample_bytes",
    "variant_teacher",
]


def is_admm(variant: str) -> bool:
    """Whether a method trains by the ADMM chain (every variant but PPO)."""
    return variant != PPO


class ModelSteps:
    """Counts transitions of the task's torch model (``dynamics.step`` calls, per sample;
    derivatives are not steps) for the report's training cost; :meth:`lap` gives the count
    since the previous lap."""

    def __init__(self, task) -> None:
        self.total, self._last, dynamics = 0, 0, task.dynamics
        inner = dynamics.step

        def step(x, u):
            self.total += x[..., 0].numel()
            return inner(x, u)

        dynamics.step = step

    def lap(self) -> int:
        out, self._last = self.total - self._last, self.total
        return out


def add_steps(record: dict, steps: ModelSteps | None) -> None:
    """Add the model steps since ``steps``' previous lap to ``record["model_steps"]``."""
    if steps is not None:
        record["model_steps"] = record.get("model_steps", 0) + steps.lap()


def make_task(cfg: RecipeConfig):
    """The recipe's ``Task``: ``make_task(cfg.task.name, **cfg.task.options)``.

    Examples:
        >>> from torchrl_veronica.config import load_config
        >>> make_task(load_config("recipes/quick.yaml")).name
        'kuka3_reach'
    """
    from ..tasks import TASKS, make_task

    if cfg.task.name not in TASKS:
        raise ValueError(f"task.name: unknown task {cfg.task.name!r}; valid names: {list(TASKS)}")
    return make_task(cfg.task.name, **cfg.task.options)


def build_policy(cfg: RecipeConfig, task, normalization: dict | None = None) -> torch.nn.Module:
    """``make_policy`` from the recipe in the task dtype and device; the same init for every
    variant.

    ``normalization`` (``obs_loc``, ``obs_scale``, ``action_loc``, ``action_scale``) is used
    when ``policy.normalize``; without it the statistics are placeholders that
    ``load_state_dict`` of a trained policy overwrites.
    """
    from ..modules import make_policy

    torch.manual_seed(derive_seed(cfg.seed, "policy_init"))
    extra: dict = {}
    if cfg.policy.bound_actions:
        extra = {"action_low": task.control_low, "action_high": task.control_high}
    if cfg.policy.normalize:
        extra["normalize"] = True
        extra.update(normalization or {})
    policy = make_policy(
        cfg.policy.kind,
        task.obs_dim,
        task.control_dim,
        hidden=tuple(cfg.policy.hidden),
        activation=cfg.policy.activation,
        **extra,
    )
    policy = policy.to(task.dtype)
    device = getattr(task, "device", None)  # initialised on the CPU: the same weights anywhere
    return policy if device is None else policy.to(device)


def normalization_stats(demos: TensorDict) -> dict:
    """Observation and action mean/std of demonstrations (``make_policy(normalize=True)``)."""
    from ..modules import standardization_stats

    obs_loc, obs_scale = standardization_stats(demos.get(OBSERVATION))
    action_loc, action_scale = standardization_stats(demos.get(ACTION))
    return {
        "obs_loc": obs_loc,
        "obs_scale": obs_scale,
        "action_loc": action_loc,
        "action_scale": action_scale,
    }


def observation_scale(policy) -> torch.Tensor | None:
    """The input scale of a normalized policy (its first ``Standardize``), else ``None``."""
    from ..modules import Standardize

    for module in policy.modules():
        if type(module) is Standardize:
            return module.scale.detach().clone()
    return None


def action_scale(policy) -> torch.Tensor | None:
    """The output scale of a normalized policy (its last ``Destandardize``), else ``None``."""
    from ..modules import Destandardize

    scale = None
    for module in policy.modules():
        if type(module) is Destandardize:
            scale = module.scale.detach().clone()
    return scale


def loss_action_scale(cfg: RecipeConfig, policy) -> torch.Tensor | None:
    """``action_scale`` of the losses (``loss.action_units``): the policy's output scale, or
    ``None`` for raw units (or a policy without one)."""
    return action_scale(policy) if cfg.loss.action_units == "standardized" else None


_ADVERSARIAL_KEYS = ("alpha", "epsilon", "num_steps", "step_size", "init_std", "follower")
#: The ``loss.*`` keys each variant's loss takes (the others do not change its training).
LOSS_KEYS = {
    "none": (),
    "gaussian": ("alpha", "init_std"),
    "jacobian": ("alpha",),
    "adversarial": _ADVERSARIAL_KEYS,
    "stackelberg": _ADVERSARIAL_KEYS,
}


def make_loss(cfg: RecipeConfig, policy, variant: str):
    """``VeronicaLoss`` for one variant, with only the hyper-parameters that variant takes."""
    from ..objectives import VeronicaLoss

    kwargs = {k: getattr(cfg.loss, k) for k in LOSS_KEYS[variant]}
    scale = observation_scale(policy)
    if variant != "none" and scale is not None:
        kwargs["observation_scale"] = scale  # ε, σ in the policy's standardized input units
    a_scale = loss_action_scale(cfg, policy)
    if a_scale is not None:  # Q_BC and the output distance in standardized action units
        kwargs["action_scale"] = a_scale
    return VeronicaLoss(policy, regularizer=variant, **kwargs)


def q_bc(policy, demos: TensorDict, *, chunk: int = 65536) -> float:
    """Q_BC = mean over samples of ``||π(o) − u||²`` (summed over action dims)."""
    flat = demos.reshape(-1)
    total, n = 0.0, flat.batch_size[0]
    policy.eval()
    with torch.no_grad():
        for i in range(0, n, chunk):
            part = flat[i : i + chunk]
            obs = part.get(OBSERVATION)
            dtype = next(iter(policy.parameters())).dtype
            td = TensorDict({OBSERVATION: obs.to(dtype)}, batch_size=part.batch_size)
            pred = policy(td).get(ACTION)
            total += float(((pred - part.get(ACTION).to(pred)) ** 2).sum())
    policy.train()
    return total / max(n, 1)


def bc_rmse_per_action(policy, demos: TensorDict, *, chunk: int = 65536) -> list[float]:
    """Per action dimension, ``sqrt(mean over samples (π_k(o) − u_k)²)`` in the task's units."""
    flat = demos.reshape(-1)
    total, n = None, flat.batch_size[0]
    policy.eval()
    with torch.no_grad():
        for i in range(0, n, chunk):
            part = flat[i : i + chunk]
            dtype = next(iter(policy.parameters())).dtype
            td = TensorDict({OBSERVATION: part.get(OBSERVATION).to(dtype)}, part.batch_size)
            pred = policy(td).get(ACTION)
            sq = ((pred - part.get(ACTION).to(pred)) ** 2).sum(0).double()
            total = sq if total is None else total + sq
    policy.train()
    return [] if total is None else (total / max(n, 1)).sqrt().tolist()


def make_logger(cfg: RecipeConfig, run_dir: str | os.PathLike, variant: str):
    """TorchRL's logger of ``learner.logger`` writing under ``RUN/logs/`` (wandb: offline, no
    account, the run in ``RUN/logs/wandb/``)."""
    kind, logs = cfg.learner.logger, RunFolder(run_dir).logs
    if kind == "none":
        return None
    if kind == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(variant, log_dir=str(logs))
    if kind == "wandb":
        from torchrl.record.loggers import WandbLogger

        save_dir = logs / "wandb"
        save_dir.mkdir(parents=True, exist_ok=True)
        return WandbLogger(
            variant, offline=True, save_dir=str(save_dir), project="torchrl_veronica",
            log_env_packages=False, reinit="create_new",
        )  # fmt: skip
    from torchrl.record.loggers import CSVLogger

    return CSVLogger(variant, log_dir=str(logs))


def make_teacher(cfg: RecipeConfig, task):
    """The recipe's ADMM teacher (``make_solver``'s box-DDP, ρ, the PL update's settings)."""
    from ..teacher import ADMMTeacher, make_solver  # the TO baseline uses the same factory

    solver = make_solver(task, cfg.teacher)
    return ADMMTeacher(
        task,
        solver,
        rho_x=cfg.admm.rho_x,
        rho_u=cfg.admm.rho_u,
        pl_tolerance=cfg.admm.pl_tolerance,
        pl_max_iterations=cfg.admm.pl_max_iterations,
        pl_method=cfg.admm.pl_method,
        chunk_size=cfg.teacher.chunk_size,
    )


def variant_teacher(cfg: RecipeConfig, task, policy):
    """The ADMM teacher of a variant's chain: the recipe's, with the PL update's BC term in
    the units the policy update's loss uses (``loss.action_units``: weights ``1/s²``)."""
    teacher = make_teacher(cfg, task)
    a_scale = loss_action_scale(cfg, policy)
    if a_scale is not None:
        teacher.action_weight = a_scale.double().square().reciprocal()
    return teacher


def make_buffer(cfg: RecipeConfig, demos: TensorDict, dtype: torch.dtype, transform=None):
    """A ``DemonstrationBuffer`` (memory or temporary disk storage) holding ``demos``; the
    memory storage on their device (moved once, not per batch); ``transform`` applied to every
    sampled minibatch."""
    from ..data import DemonstrationBuffer

    buffer = DemonstrationBuffer(
        storage=cfg.learner.storage,
        batch_size=cfg.learner.batch_size,
        device=demos.device,
        transform=transform,
    )
    buffer.extend(demos.apply(lambda t: t.to(dtype) if t.is_floating_point() else t))
    return buffer


def with_feedback_noise(cfg: RecipeConfig, task, demos: TensorDict):
    """``(demos, transform)`` for a policy update: with ``learner.feedback_noise > 0`` the
    demonstrations ``[N, T]`` gain the expert's local feedback gains along their own states
    and actions (``teacher.local_feedback_gains``, eq. TO's backward pass) and the transform
    is a :class:`~torchrl_veronica.data.FeedbackNoise` of σ × the demonstrations' state std on
    the joint entries; else ``(demos, None)``. Logs how many demonstrations' backward pass
    failed (their gains are zero, so their perturbed labels stay ``u``)."""
    sigma = float(cfg.learner.feedback_noise)
    if sigma == 0.0:
        return demos, None
    from ..data import FeedbackNoise, perturbed_state_mask
    from ..keys import ACTION, FEEDBACK_GAIN, GOAL, STATE
    from ..modules import standardization_stats
    from ..teacher import local_feedback_gains, make_solver

    states, goal = demos.get(STATE), demos.get(GOAL)[:, 0]
    x_goal = task.goal_state(goal.to(task.dtype))
    solver = make_solver(task, cfg.teacher)
    gains, ok = local_feedback_gains(solver, states, demos.get(ACTION), x_goal)
    if not bool(ok.all()):
        log(
            f"feedback noise: the backward pass failed on {int((~ok).sum())} of {ok.numel()} "
            "demonstrations; their perturbed labels stay u"
        )
    _, scale = standardization_stats(states.reshape(-1, states.shape[-1]))
    std = sigma * scale.to(task.dtype) * perturbed_state_mask(task).to(task.dtype)
    demos = demos.clone(False)
    demos.set(FEEDBACK_GAIN, gains)
    return demos, FeedbackNoise(task, std, fraction=cfg.learner.feedback_fraction)


def sample_bytes(task) -> int:
    """Bytes of one demonstration sample: state, observation, action, goal and cost in the
    task's dtype, ``trajectory_id`` and ``time_index`` (int64)."""
    item = torch.finfo(task.dtype).bits // 8
    dims = task.state_dim + task.obs_dim + task.control_dim + task.goal_dim + 1
    return item * dims + 16


def converged_demonstrations(cfg: RecipeConfig, teacher) -> tuple[TensorDict, int]:
    """The teacher's demonstrations ``[N', T]``, without the trajectories whose last DDP solve
    did not converge when ``teacher.drop_unconverged``; also returns how many were dropped."""
    from ..keys import CONVERGED

    demos = teacher.demonstrations()
    if not cfg.teacher.drop_unconverged or teacher.solution is None:
        return demos, 0
    ok = teacher.solution.get(CONVERGED).to("cpu")
    if bool(ok.all()) or not bool(ok.any()):  # keep everything rather than nothing
        return demos, 0
    return demos[ok], int((~ok).sum())
