"""Recipe validation: the value checks that types alone do not catch, each error naming the key
(``section.key``), the value and what is allowed; the allowed values are the components'
vocabularies (:mod:`.vocabulary`)."""

from __future__ import annotations

import re
import typing
from typing import Any

from ..tasks import make_task
from .vocabulary import (
    ACTION_UNITS,
    ACTIVATIONS,
    ADMM_SELECT,
    BACKENDS,
    BASELINE_MODES,
    BOX_GAINS,
    CONDITIONS,
    CRITIC_LOSSES,
    EVALUATION_SPLITS,
    FOLLOWERS,
    LOGGERS,
    METHODS,
    PL_METHODS,
    POLICY_KINDS,
    RELABEL_STARTS,
    ROLLOUT_ENVS,
    STORAGES,
    TASKS,
    TEACHER_REGULARIZATION,
    WARM_STARTS,
)

__all__ = ["validate_recipe", "validate_task"]


def _check(cond: bool, key: str, msg: str, value: Any) -> None:
    if not cond:
        raise ValueError(f"{key} {msg}, got {value!r}")


#: Seeds go to ``random``, numpy (mod 2**32) and torch generators (int64).
_SEED_RANGE = "an integer in [0, 2**63)"


def _choices(names: typing.Iterable[str]) -> str:
    names = [repr(n) for n in names]
    return ", ".join(names[:-1]) + f" or {names[-1]}" if len(names) > 1 else names[0]


def _number(section: Any, prefix: str, name: str, *, low=None, strict=False, high=None) -> None:
    """``section.name`` must be a finite number, ``> low`` (``strict``) or ``>= low`` when
    ``low`` is given, and ``<= high`` when ``high`` is given."""
    value = getattr(section, name)
    ok = value == value and abs(value) != float("inf")  # not NaN, not ±inf
    if low is not None:
        ok = ok and (value > low if strict else value >= low)
    ok = ok and (high is None or value <= high)
    if high is not None:
        allowed = f" in {'(' if strict else '['}{low}, {high}]"
    elif low is not None:
        allowed = f" {'>' if strict else '>='} {low}"
    else:
        allowed = ""
    _check(ok, f"{prefix}.{name}", f"must be a finite number{allowed}", value)


def _count(section: Any, prefix: str, name: str, low: int = 1) -> None:
    _check(
        getattr(section, name) >= low,
        f"{prefix}.{name}",
        f"must be >= {low}",
        getattr(section, name),
    )


def _choice(section: Any, prefix: str, name: str, allowed: typing.Iterable[str]) -> None:
    value = getattr(section, name)
    _check(value in allowed, f"{prefix}.{name}", f"must be {_choices(allowed)}", value)


def _entries(key: str, values: tuple, allowed: typing.Iterable[str]) -> None:
    _check(len(values) >= 1, key, f"must list at least one of {list(allowed)}", values)
    for i, v in enumerate(values):
        _check(v in allowed, f"{key}[{i}]", f"must be one of {list(allowed)}", v)
    dup = sorted({v for v in values if values.count(v) > 1})
    _check(not dup, key, f"lists {dup} more than once", values)


def _seed(key: str, value: int) -> None:
    _check(0 <= value < 2**63, key, f"must be {_SEED_RANGE}", value)


def validate_recipe(cfg) -> None:
    """Value checks that types alone do not catch, section by section; every error names the
    key (``section.key``), the value and what is allowed."""
    _seed("seed", cfg.seed)
    for i, s in enumerate(cfg.seeds):
        _seed(f"seeds[{i}]", s)
    dup = sorted({s for s in cfg.seeds if cfg.seeds.count(s) > 1})
    _check(not dup, "seeds", f"lists {dup} more than once", cfg.seeds)

    _check(
        isinstance(cfg.device, str) and re.fullmatch(r"auto|cpu|cuda(:\d+)?", cfg.device),
        "device",
        "must be 'auto', 'cpu', 'cuda' or 'cuda:<k>'",
        cfg.device,
    )
    _count(cfg.task, "task", "num_initial_conditions")

    te = cfg.teacher
    _count(te, "teacher", "max_iterations")
    _number(te, "teacher", "tolerance", low=0, strict=False)
    _number(te, "teacher", "mu_init", low=0, strict=False)
    _choice(te, "teacher", "regularization", TEACHER_REGULARIZATION)
    _choice(te, "teacher", "box_gains", BOX_GAINS)
    _choice(te, "teacher", "backend", BACKENDS)
    _count(te, "teacher", "num_workers")
    _check(
        te.neighbour_seeds >= 0,
        "teacher.neighbour_seeds",
        "must be 0 (off) or a number of seed problems >= 1",
        te.neighbour_seeds,
    )
    _count(te, "teacher", "neighbour_candidates")
    if te.chunk_size is not None:
        _check(
            te.chunk_size >= 1,
            "teacher.chunk_size",
            "must be null (one batch) or a batch size >= 1",
            te.chunk_size,
        )
    if te.max_batch is not None:
        _check(
            te.max_batch >= 1,
            "teacher.max_batch",
            "must be null (every active problem) or a number of problems >= 1",
            te.max_batch,
        )
    if te.ray_address is not None:
        _check(
            te.ray_address.strip() != "",
            "teacher.ray_address",
            "must be null or a Ray address",
            te.ray_address,
        )
    if te.backend == "ray":
        import importlib.util

        _check(
            importlib.util.find_spec("ray") is not None,
            "teacher.backend",
            "'ray' needs the ray package (pip install 'torchrl_veronica[ray]')",
            te.backend,
        )

    a = cfg.admm
    for name in ("rho_x", "rho_u", "pl_lr", "pl_tolerance"):
        _number(a, "admm", name, low=0, strict=True)
    _count(a, "admm", "max_iterations")
    _count(a, "admm", "patience")
    for name in ("pl_steps", "pl_max_iterations", "relabel_states"):
        _count(a, "admm", name, low=0)
    _count(a, "admm", "validation_starts")
    _choice(a, "admm", "relabel_warm_start", WARM_STARTS)
    _number(a, "admm", "relabel_noise", low=0)
    _choice(a, "admm", "relabel_env", ROLLOUT_ENVS)
    _choice(a, "admm", "relabel_starts", RELABEL_STARTS)
    _check(
        a.relabel_starts == "training" or a.relabel_warm_start in ("task", "policy"),
        "admm.relabel_starts",
        f"'fresh' needs admm.relabel_warm_start 'task' or 'policy' (a fresh start has no "
        f"demonstration), not {a.relabel_warm_start!r}",
        a.relabel_starts,
    )
    _choice(a, "admm", "select", ADMM_SELECT)
    _choice(a, "admm", "pl_method", PL_METHODS)
    _choice(a, "admm", "validation_env", ROLLOUT_ENVS)

    p = cfg.policy
    _choice(p, "policy", "kind", POLICY_KINDS)
    for i, h in enumerate(p.hidden):
        _check(h >= 1, f"policy.hidden[{i}]", "must be a layer size >= 1", h)
    if p.kind == "residual_mlp":
        _check(
            len(p.hidden) >= 2 and p.hidden[0] == p.hidden[-1],
            "policy.hidden",
            "must list >= 2 sizes with hidden[0] == hidden[-1] for policy.kind 'residual_mlp' "
            "(the skip connection)",
            list(p.hidden),
        )
    _choice(p, "policy", "activation", ACTIVATIONS)

    lo = cfg.loss
    _entries("loss.variants", lo.variants, METHODS)
    for name in ("alpha", "epsilon", "step_size", "init_std"):
        _number(lo, "loss", name, low=0, strict=False)
    _count(lo, "loss", "num_steps")
    _choice(lo, "loss", "follower", FOLLOWERS)
    _choice(lo, "loss", "action_units", ACTION_UNITS)
    _check(
        lo.action_units == "raw" or p.normalize,
        "loss.action_units",
        "'standardized' needs policy.normalize: true (the scales are the normalized policy's)",
        lo.action_units,
    )

    le = cfg.learner
    _count(le, "learner", "epochs")
    _count(le, "learner", "batch_size")
    _number(le, "learner", "lr", low=0, strict=True)
    _number(le, "learner", "weight_decay", low=0, strict=False)
    if le.grad_clip is not None:
        _number(le, "learner", "grad_clip", low=0, strict=True)
    _number(le, "learner", "averaging_fraction", low=0, strict=False, high=1)
    _choice(le, "learner", "logger", LOGGERS)
    _choice(le, "learner", "storage", STORAGES)
    _number(le, "learner", "feedback_noise", low=0, strict=False)
    _number(le, "learner", "feedback_fraction", low=0, strict=True, high=1)

    _validate_ppo(cfg.ppo)

    ev = cfg.evaluation
    _count(ev, "evaluation", "num_initial_conditions")
    _seed("evaluation.seed", ev.seed)
    _seed("evaluation.validation_seed", ev.validation_seed)
    _choice(ev, "evaluation", "split", EVALUATION_SPLITS)
    _check(  # (checked where it matters: run folders from before the split had seed 10000)
        ev.split == "test" or ev.validation_seed != ev.seed,
        "evaluation.validation_seed",
        f"must differ from evaluation.seed ({ev.seed}: the test starts) to evaluate on the "
        "validation split",
        ev.validation_seed,
    )
    _entries("evaluation.conditions", ev.conditions, CONDITIONS)
    for name in ("sensor_noise_zeta", "transition_noise_zeta"):
        _number(ev, "evaluation", name, low=0, strict=False)
    _number(ev, "evaluation", "mass_offset")
    if ev.mass_floor is not None:
        _number(ev, "evaluation", "mass_floor", low=0, strict=True)
    _number(ev, "evaluation", "unstable_factor", low=0, strict=True)
    _check(
        0 <= ev.plot_index < ev.num_initial_conditions,
        "evaluation.plot_index",
        f"must be in [0, evaluation.num_initial_conditions = {ev.num_initial_conditions})",
        ev.plot_index,
    )
    _check(ev.plot_joint >= 0, "evaluation.plot_joint", "must be a state index >= 0", ev.plot_joint)
    _choice(ev, "evaluation", "baseline", BASELINE_MODES)


def validate_task(cfg) -> None:
    """The checks that need the task itself (its name, options and state size): the task is
    built (``make_task``, milliseconds) and thrown away."""
    name = cfg.task.name
    _check(name in TASKS, "task.name", f"must be one of {list(TASKS)}", name)
    try:
        task = make_task(name, **cfg.task.options)
    except (TypeError, ValueError) as err:
        raise ValueError(f"task.options {cfg.task.options!r} for task {name!r}: {err}") from None
    nx = task.state_dim
    _check(
        cfg.evaluation.plot_joint < nx,
        "evaluation.plot_joint",
        f"must be a state index in [0, {nx}) for task {name!r}",
        cfg.evaluation.plot_joint,
    )


def _validate_ppo(pp) -> None:
    """Ranges of the ``ppo:`` settings (the multiple-of-the-horizon rule of ``frames_per_batch``
    needs the task and is checked by ``PPOTrainer``)."""
    for name in ("frames", "num_envs", "minibatch_size", "epochs"):
        _count(pp, "ppo", name)
    if pp.frames_per_batch is not None:
        _count(pp, "ppo", "frames_per_batch")
    for name in ("lr", "max_grad_norm", "critic_coef", "init_std", "divergence_cost"):
        _number(pp, "ppo", name, low=0, strict=True)
    _number(pp, "ppo", "divergence_bound", low=0, strict=True)
    _number(pp, "ppo", "entropy_coef", low=0)
    _number(pp, "ppo", "gae_lambda", low=0, high=1)
    _number(pp, "ppo", "gamma", low=0, strict=True, high=1)
    _check(0 < pp.clip_epsilon < 1, "ppo.clip_epsilon", "must be in (0, 1)", pp.clip_epsilon)
    if pp.reward_scale is not None:
        _number(pp, "ppo", "reward_scale", low=0, strict=True)
    _choice(pp, "ppo", "loss_critic_type", CRITIC_LOSSES)
