"""Typed recipe schema for ``veronica train`` (paper Section 4, Appendix C).

A recipe is a YAML file with the sections ``task``, ``teacher``, ``admm``, ``policy``, ``loss``,
``learner``, ``evaluation`` and a top-level ``seed``. Every section is a dataclass; loading
checks every key and type and fails with a message naming the offending key and listing the valid
ones. ``key=value`` overrides (dotted keys, YAML-typed values) are applied on top.

Examples:
    >>> cfg = load_config({"task": {"name": "cartpole_swingup"}}, overrides=["learner.epochs=3"])
    >>> cfg.learner.epochs
    3
"""

from __future__ import annotations

import dataclasses
import difflib
import os
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "CONDITIONS",
    "VARIANTS",
    "VARIANT_LABELS",
    "AdmmConfig",
    "EvaluationConfig",
    "LearnerConfig",
    "LossConfig",
    "PolicyConfig",
    "RecipeConfig",
    "TaskConfig",
    "TeacherConfig",
    "apply_overrides",
    "config_to_dict",
    "dump_config",
    "load_config",
    "parse_yaml_value",
]

#: Regularizers a recipe may compare (``VeronicaLoss(regularizer=...)``).
VARIANTS = ("none", "gaussian", "adversarial", "stackelberg", "jacobian")
#: Column names used in reports (the paper's naming).
VARIANT_LABELS = {
    "none": "No perturbation",
    "gaussian": "Gaussian",
    "adversarial": "VERONICA-AR",
    "stackelberg": "VERONICA-SAR",
    "jacobian": "Jacobian",
}
#: Evaluation conditions (paper Section 4, "Policy Robustness").
CONDITIONS = ("undisturbed", "sensor_noise", "transition_noise", "model_mismatch")


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e-3`` (no dot) as a float, as YAML 1.2 does."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def parse_yaml_value(text: str) -> Any:
    """Parse one override value as YAML (``3`` → int, ``1e-3`` → float, ``[8, 8]`` → list)."""
    return yaml.load(text, Loader=_Loader)


@dataclass
class TaskConfig:
    """Which task and how many training initial conditions (Algorithm 1: N).

    Attributes:
        name: a name from ``torchrl_veronica.tasks.TASKS``.
        num_initial_conditions: N, the number of trajectories the teacher solves.
        options: keyword overrides forwarded to ``make_task(name, **options)``.
    """

    name: str = "cartpole_swingup"
    num_initial_conditions: int = 64
    options: dict = field(default_factory=dict)


@dataclass
class TeacherConfig:
    """Box-DDP settings for the primal TO update (eq. admm_to) and the TO baseline.

    Attributes:
        max_iterations, tolerance: ``BoxDDP`` stopping rule.
        mu_init, regularization: ``BoxDDP``'s initial Levenberg–Marquardt ``μ`` and where it
            acts (``"both"``, ``"state"`` or ``"control"``).
        warm_start: seed the first solve with the task's ``initial_actions`` heuristic when the
            task has one (cart-pole: energy-pumping swing-up); DDP then optimizes as usual.
        box_gains: ``BoxDDP``'s ``box_gains``: ``"after_full_step"`` (Crocoddyl's rule, for
            poor initial guesses) or ``"always"`` (box-QP gains from the first iteration; better
            from a good warm start: on 64 cart-pole swing-ups from the heuristic, mean cost 1112
            against 1372).
        drop_unconverged: leave the trajectories whose DDP solve did not converge out of the
            demonstrations (they are counted in ``metrics.jsonl`` as ``unconverged``).
    """

    max_iterations: int = 100
    tolerance: float = 1e-6
    mu_init: float = 1e-9
    regularization: str = "both"
    warm_start: bool = False
    box_gains: str = "after_full_step"
    drop_unconverged: bool = True


@dataclass
class AdmmConfig:
    """ADMM outer loop (Algorithm 1, Appendix C).

    Attributes:
        rho_x, rho_u: penalties ρx, ρu.
        max_iterations: P, the most ADMM iterations per variant.
        patience: stop once Q_BC has not decreased for this many iterations.
        pl_steps, pl_lr: unused since the primal PL update is solved to ``pl_tolerance``
            (kept so that older recipes load).
        pl_tolerance, pl_max_iterations: stopping rule of the primal PL update's batched
            Newton solve (eq. xr_update_main with the paper's 1/N in Q_BC): every sample's
            gradient norm below ``pl_tolerance·(1 + its initial norm)``. 1e-5 is what a float32
            policy reaches (kuka3, N = 64, T = 300: 35 iterations; 1e-6 stalls at the
            50-iteration cap); float64 policies reach 1e-8.
        relabel_states: DAgger with the DDP expert (beyond the paper; 0 = off): after each
            policy update, this many states per training trajectory that the policy visits in
            the torch model are solved by box-DDP and added to the demonstrations
            (:class:`~torchrl_veronica.dagger.DaggerRelabeler`).
    """

    rho_x: float = 1.0
    rho_u: float = 1.0
    max_iterations: int = 10
    patience: int = 1
    pl_steps: int = 20
    pl_lr: float = 0.01
    pl_tolerance: float = 1e-5
    pl_max_iterations: int = 50
    relabel_states: int = 0


@dataclass
class PolicyConfig:
    """Network passed to ``make_policy`` (Appendix C: 2x8 cart-pole, 2x64 KUKA-3).

    ``normalize``: standardize observations and actions inside the policy with the mean and
    std of the first demonstrations (saved with the policy); the smoothness losses then measure
    ε and σ in the standardized observation units.
    """

    kind: str = "mlp"
    hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    bound_actions: bool = False
    normalize: bool = True


@dataclass
class LossConfig:
    """Smoothness regularizers compared in one run (eq. minmax-pl).

    Attributes:
        variants: regularizers to train, each its own ADMM chain (see ``VARIANTS``).
        alpha: regularization weight α.
        epsilon: perturbation bound ε (ℓ2 ball).
        num_steps: follower ascent steps K.
        step_size: follower step size lr_adv.
        init_std: σ of the initial perturbation (and of the Gaussian regularizer).
        follower: follower optimizer, ``"sgd"`` or ``"adam"``.
    """

    variants: tuple[str, ...] = ("none", "gaussian", "adversarial", "stackelberg")
    alpha: float = 1.0
    epsilon: float = 5e-3
    num_steps: int = 1
    step_size: float = 5e-3
    init_std: float = 1e-3
    follower: str = "sgd"


@dataclass
class LearnerConfig:
    """One policy update (eq. admm_pl): AdamW, clipping, epochs, model averaging."""

    epochs: int = 300
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-2
    grad_clip: float | None = None
    averaging_fraction: float = 0.25
    logger: str = "csv"
    storage: str = "memory"
    progress: bool = True


@dataclass
class EvaluationConfig:
    """Disturbed PyBullet rollouts (Section 4) and plots.

    Attributes:
        num_initial_conditions: rollouts per condition (paper: 100).
        seed: held-out seed for the evaluation initial conditions and noise.
        conditions: subset of ``CONDITIONS``.
        sensor_noise_zeta, transition_noise_zeta: ζ of the uniform ℓ∞ noise.
        mass_offset: per-link mass change for ``model_mismatch`` (kg).
        unstable_factor: a rollout is unstable when its cost exceeds this × the baseline max.
        plot_index: which initial condition the control plots show.
        plot_joint: state index used as the "joint angle" axis of the control plot.
    """

    num_initial_conditions: int = 100
    seed: int = 10_000
    conditions: tuple[str, ...] = CONDITIONS
    sensor_noise_zeta: float = 0.01
    transition_noise_zeta: float = 0.01
    mass_offset: float = -0.25
    unstable_factor: float = 2.0
    plot_index: int = 0
    plot_joint: int = 0


@dataclass
class RecipeConfig:
    """A full recipe: everything ``run_recipe`` needs.

    ``seeds``: when non-empty, one full training + evaluation per seed (``RUN/seed<k>/``, each
    with ``seed = k``) and a report across seeds (mean ± sample std); ``seed`` is then unused.
    """

    seed: int = 0
    seeds: tuple[int, ...] = ()
    task: TaskConfig = field(default_factory=TaskConfig)
    teacher: TeacherConfig = field(default_factory=TeacherConfig)
    admm: AdmmConfig = field(default_factory=AdmmConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)

    def __post_init__(self) -> None:
        _validate(self)


def _type_name(tp: Any) -> str:
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("typing.", "")


def _convert(value: Any, tp: Any, key: str) -> Any:
    """Check/convert ``value`` to the annotated type ``tp``; raise naming ``key``."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None

        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, key)
            except ValueError:
                pass
        raise ValueError(f"{key} must be {_type_name(tp)}, got {value!r}")
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{key} must be a list of {_type_name(args[0])}, got {value!r}")
        return tuple(_convert(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
    if tp is dict or origin is dict:
        if not isinstance(value, dict):
            raise ValueError(f"{key} must be a mapping, got {value!r}")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{key} must be a bool (true/false), got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{key} must be an int, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{key} must be a float, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ValueError(f"{key} must be a str, got {value!r}")
        return value
    raise TypeError(f"unsupported annotation {tp!r} for {key}")  # pragma: no cover


def _unknown_key(key: str, valid: list[str], where: str) -> ValueError:
    close = difflib.get_close_matches(key.rsplit(".", 1)[-1], valid, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return ValueError(f"unknown key {key!r} in {where}{hint}; valid keys: {', '.join(valid)}")


def _build(cls: type, data: Any, prefix: str) -> Any:
    where = prefix or "recipe"
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ValueError(f"{where} must be a mapping of keys to values, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    valid = list(fields)
    kwargs = {}
    for key, value in data.items():
        full = f"{prefix}.{key}" if prefix else str(key)
        if key not in fields:
            raise _unknown_key(full, valid, where)
        tp = hints[key]
        if dataclasses.is_dataclass(tp):
            kwargs[key] = _build(tp, value, full)
        else:
            kwargs[key] = _convert(value, tp, full)
    obj = cls.__new__(cls)
    for name, f in fields.items():
        if name in kwargs:
            val = kwargs[name]
        elif f.default_factory is not dataclasses.MISSING:
            val = f.default_factory()
        else:
            val = f.default
        object.__setattr__(obj, name, val)
    return obj


def _check(cond: bool, key: str, msg: str, value: Any) -> None:
    if not cond:
        raise ValueError(f"{key} {msg}, got {value!r}")


def _validate(cfg: RecipeConfig) -> None:
    """Value checks that types alone do not catch."""
    t, a, p, lo, le, ev = cfg.task, cfg.admm, cfg.policy, cfg.loss, cfg.learner, cfg.evaluation
    _check(t.num_initial_conditions >= 1, "task.num_initial_conditions", "must be >= 1", t)
    _check(cfg.teacher.max_iterations >= 1, "teacher.max_iterations", "must be >= 1", cfg.teacher)
    _check(cfg.teacher.mu_init >= 0, "teacher.mu_init", "must be >= 0", cfg.teacher.mu_init)
    _check(
        cfg.teacher.regularization in ("both", "state", "control"),
        "teacher.regularization",
        "must be 'both', 'state' or 'control'",
        cfg.teacher.regularization,
    )
    _check(
        cfg.teacher.box_gains in ("after_full_step", "always"),
        "teacher.box_gains",
        "must be 'after_full_step' or 'always'",
        cfg.teacher.box_gains,
    )
    for k in ("rho_x", "rho_u"):
        _check(getattr(a, k) > 0, f"admm.{k}", "must be > 0", getattr(a, k))
    _check(a.max_iterations >= 1, "admm.max_iterations", "must be >= 1", a.max_iterations)
    _check(a.patience >= 1, "admm.patience", "must be >= 1", a.patience)
    _check(a.pl_steps >= 0, "admm.pl_steps", "must be >= 0", a.pl_steps)
    _check(a.pl_tolerance > 0, "admm.pl_tolerance", "must be > 0", a.pl_tolerance)
    _check(a.pl_max_iterations >= 0, "admm.pl_max_iterations", "must be >= 0", a.pl_max_iterations)
    _check(a.relabel_states >= 0, "admm.relabel_states", "must be >= 0", a.relabel_states)
    _check(len(set(cfg.seeds)) == len(cfg.seeds), "seeds", "has duplicates", cfg.seeds)
    _check(p.kind in ("mlp", "residual_mlp"), "policy.kind", "must be 'mlp' or 'residual_mlp'", p)
    _check(all(h >= 1 for h in p.hidden), "policy.hidden", "must hold sizes >= 1", p.hidden)
    _check(len(lo.variants) >= 1, "loss.variants", "must name at least one variant", lo.variants)
    for v in lo.variants:
        _check(v in VARIANTS, "loss.variants", f"entries must be among {list(VARIANTS)}", v)
    _check(
        len(set(lo.variants)) == len(lo.variants), "loss.variants", "has duplicates", lo.variants
    )
    _check(lo.follower in ("sgd", "adam"), "loss.follower", "must be 'sgd' or 'adam'", lo.follower)
    _check(lo.num_steps >= 1, "loss.num_steps", "must be >= 1", lo.num_steps)
    _check(le.epochs >= 1, "learner.epochs", "must be >= 1", le.epochs)
    _check(le.batch_size >= 1, "learner.batch_size", "must be >= 1", le.batch_size)
    _check(le.lr > 0, "learner.lr", "must be > 0", le.lr)
    _check(le.grad_clip is None or le.grad_clip > 0, "learner.grad_clip", "must be > 0", le)
    _check(
        0 <= le.averaging_fraction <= 1,
        "learner.averaging_fraction",
        "must be in [0, 1]",
        le.averaging_fraction,
    )
    _check(
        le.logger in ("csv", "tensorboard", "none"),
        "learner.logger",
        "must be 'csv', 'tensorboard' or 'none'",
        le.logger,
    )
    _check(le.storage in ("memory", "disk"), "learner.storage", "must be 'memory' or 'disk'", le)
    _check(ev.num_initial_conditions >= 1, "evaluation.num_initial_conditions", "must be >= 1", ev)
    for c in ev.conditions:
        _check(c in CONDITIONS, "evaluation.conditions", f"entries must be among {CONDITIONS}", c)
    _check(ev.unstable_factor > 0, "evaluation.unstable_factor", "must be > 0", ev.unstable_factor)
    _check(
        0 <= ev.plot_index < ev.num_initial_conditions,
        "evaluation.plot_index",
        "must be in [0, num_initial_conditions)",
        ev.plot_index,
    )


def config_to_dict(cfg: RecipeConfig) -> dict:
    """Plain nested dict (tuples as lists) suitable for YAML/JSON."""

    def plain(v: Any) -> Any:
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return {k: plain(v) for k, v in dataclasses.asdict(cfg).items()}


def _set_dotted(data: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    node = data
    cls: Any = RecipeConfig
    for i, part in enumerate(parts[:-1]):
        prefix = ".".join(parts[: i + 1])
        if cls is not None:
            names = [f.name for f in dataclasses.fields(cls)]
            if part not in names:
                raise _unknown_key(prefix, names, ".".join(parts[:i]) or "recipe")
            tp = typing.get_type_hints(cls)[part]
            cls = tp if dataclasses.is_dataclass(tp) else None
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        if not isinstance(child, dict):
            raise ValueError(f"cannot override {key!r}: {prefix!r} is not a section")
        node = child
    if cls is not None:
        names = [f.name for f in dataclasses.fields(cls)]
        if parts[-1] not in names:
            raise _unknown_key(key, names, ".".join(parts[:-1]) or "recipe")
    node[parts[-1]] = value


def apply_overrides(data: dict, overrides: typing.Iterable[str]) -> dict:
    """Apply ``section.key=value`` strings (value parsed as YAML) to a nested dict copy."""
    import copy

    data = copy.deepcopy(data) if data else {}
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} must look like section.key=value")
        key, text = item.split("=", 1)
        key = key.strip()
        if not key:
            raise ValueError(f"override {item!r} has an empty key")
        _set_dotted(data, key, parse_yaml_value(text))
    return data


def load_config(
    source: str | os.PathLike | dict | RecipeConfig | None = None,
    overrides: typing.Iterable[str] = (),
) -> RecipeConfig:
    """Load a recipe from a YAML path, a dict or a config, then apply ``key=value`` overrides.

    Raises:
        FileNotFoundError: the recipe path does not exist.
        ValueError: an unknown key (the message lists the valid ones), a wrong type or an
            out-of-range value (the message names the key).
    """
    if isinstance(source, RecipeConfig):
        data = config_to_dict(source)
    elif isinstance(source, dict):
        data = source
    elif source is None:
        data = {}
    else:
        path = Path(source)
        if not path.is_file():
            raise FileNotFoundError(f"recipe file not found: {str(path)!r}")
        with open(path) as f:
            data = yaml.load(f, Loader=_Loader) or {}
        if not isinstance(data, dict):
            raise ValueError(f"recipe {str(path)!r} must be a YAML mapping, got {type(data)}")
    data = apply_overrides(data, overrides)
    cfg = _build(RecipeConfig, data, "")
    _validate(cfg)
    return cfg


def dump_config(cfg: RecipeConfig, path: str | os.PathLike) -> Path:
    """Write the resolved recipe as YAML (atomically)."""
    from ._utils import atomic_write

    text = yaml.safe_dump(config_to_dict(cfg), sort_keys=False)
    return atomic_write(path, lambda p: p.write_text(text))
