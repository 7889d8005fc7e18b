"""Typed recipe schema for ``veronica train`` (paper Section 4, Appendix C).

A recipe is a YAML file with the sections ``task``, ``teacher``, ``admm``, ``policy``, ``loss``,
``learner``, ``evaluation`` and a top-level ``seed``. Every section is a dataclass; loading
checks every key and type and fails with a message naming the offending key and listing the valid
ones, then every value's range or choice (``loss.epsilon must be a finite number >= 0, got -1.0``),
including those that need the task (its options, ``evaluation.plot_joint`` < its state size), so
that a bad recipe fails before any teacher solve. A malformed YAML file is one error line naming
the file, line and column. ``key=value`` overrides (dotted keys, YAML-typed values) are applied on
top.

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
    "BASELINE_MODES",
    "CONDITIONS",
    "METHODS",
    "PPO",
    "VARIANTS",
    "AdmmConfig",
    "EvaluationConfig",
    "LearnerConfig",
    "LossConfig",
    "PolicyConfig",
    "PpoConfig",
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
#: How the TO baseline is played in the simulator (``evaluation.baseline``).
BASELINE_MODES = ("tracking", "open_loop")
#: The PPO baseline's name in ``loss.variants`` (trained by interaction: no teacher, no ADMM).
PPO = "ppo"
#: Everything ``loss.variants`` may name: the regularizers and the PPO baseline (no teacher).
METHODS = (*VARIANTS, PPO)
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


def _construct_mapping(loader: _Loader, node: yaml.MappingNode, deep: bool = False) -> dict:
    """A mapping that refuses a key given twice (PyYAML silently keeps the last one)."""
    seen: dict = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"key {key!r} is given twice (first at line {seen[key] + 1})",
                key_node.start_mark,
            )  # fmt: skip
        seen[key] = key_node.start_mark.line
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def parse_yaml_value(text: str) -> Any:
    """Parse one override value as YAML (``3`` → int, ``1e-3`` → float, ``[8, 8]`` → list).

    Raises:
        ValueError: ``text`` is not valid YAML (the message names the column).
    """
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.MarkedYAMLError as err:
        col = f" at column {err.problem_mark.column + 1}" if err.problem_mark else ""
        raise ValueError(f"invalid YAML value {text!r}{col}: {err.problem}") from None


@dataclass
class TaskConfig:
    """Which task and how many training initial conditions (Algorithm 2: N).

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
        backend: ``"local"`` (solve in this process) or ``"ray"``: every teacher solve (ADMM,
            TO baseline, DAgger) and the disturbed-rollout evaluation are split into
            ``num_workers`` contiguous shares solved by Ray workers
            (:class:`~torchrl_veronica.teacher.ShardedSolver`; same results).
        num_workers: Ray workers (shares) per solve with ``backend: ray``.
        ray_address: the Ray cluster to use when none is running in the process (``null``: a
            new local Ray; ``auto``: the cluster this machine is part of; ``ray://host:10001``).
        multiple_shooting: ``BoxDDP(multiple_shooting=True)`` (FDDP, Crocoddyl's BoxFDDP):
            after the first ADMM iteration the primal TO update starts from ADMM's ``X^PL``
            as an infeasible state trajectory (with ``U^TO``), not from the rollout of
            ``U^TO`` alone.
        neighbour_seeds: ``0`` (off) or the number of problems every cold solve (the first
            teacher solve, the TO baseline, DAgger relabels from the task's warm start) solves
            first; every other problem then starts from the best of
            ``neighbour_candidates`` nearest solved seeds' local policies (standardized
            ``(x0, x_goal)`` space) and the plain warm start
            (:class:`~torchrl_veronica.teacher.NeighbourWarmStart`).
        neighbour_candidates: nearest seeds tried per problem with ``neighbour_seeds``.
        chunk_size: ``null`` (all N problems in one batch) or the batch size in which the ADMM
            teacher solves its TO problems and its PL problems (``ADMMTeacher(chunk_size=)``):
            bounds the memory of large N (kuka7 at T = 200 peaked at about 5 GB for a batch of
            4096); with ``neighbour_seeds`` each chunk solves its own seeds.
        max_batch: ``null`` or ``BoxDDP(max_batch=)``: at most this many problems of a solve
            iterate at once, a finished problem's place going to the next waiting one
            (continuous batching). It bounds the memory as ``chunk_size`` does for the TO
            solves, but the whole set pays one straggler tail instead of one per chunk; the
            solutions are those of the unbatched solve.
    """

    max_iterations: int = 100
    tolerance: float = 1e-6
    mu_init: float = 1e-9
    regularization: str = "both"
    warm_start: bool = False
    box_gains: str = "after_full_step"
    drop_unconverged: bool = True
    backend: str = "local"
    num_workers: int = 2
    ray_address: str | None = None
    multiple_shooting: bool = False
    neighbour_seeds: int = 0
    neighbour_candidates: int = 4
    chunk_size: int | None = None
    max_batch: int | None = None


@dataclass
class AdmmConfig:
    """ADMM outer loop (Algorithm 2, Appendices B and C).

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
        pl_method: ``"gauss_newton"`` (default: the policy's Jacobian only; on a trained
            kuka7 policy, N = 256, T = 200, 19 s against exact Newton's 569 s, X^PL within
            0.06 % of the PL step; ``benchmarks/pl_update.py --run``), ``"auto"`` (then exact
            Newton for the samples Gauss–Newton has not converged after 10 iterations: robust
            where the BC residuals' curvature dominates, 2× Gauss–Newton's time on kuka7) or
            ``"newton"`` (the policy's second derivatives from the first iteration). The last
            ADMM iteration of a chain skips the PL and dual updates: they only feed the next
            primal TO update.
        relabel_states: DAgger with the DDP expert (beyond the paper; 0 = off): after each
            policy update, this many states per training trajectory that the policy visits in
            the torch model are solved by box-DDP and added to the demonstrations
            (:class:`~torchrl_veronica.training.DaggerRelabeler`).
        relabel_warm_start: ``"task"`` (the relabel solves start from the task's warm start),
            ``"policy"`` (from the policy's own continuation in the model) or
            ``"demonstration"`` (from the rest of the current demonstration ``U^PL`` of the same
            initial condition, padded with its last control) or ``"best"`` (all three, the
            lowest-cost solution kept per state).
        relabel_noise: ζ of uniform transition noise on the rollouts whose states are
            relabeled (0: noise-free), so the expert also labels the states a disturbance
            pushes the policy to.
        relabel_env: where those rollouts run: ``"model"`` (the teacher's torch model) or
            ``"pybullet"`` (the evaluation simulator, from the training starts: the expert labels
            the states the policy reaches across the model gap; beyond the paper).
        select: which policy a chain keeps: ``"q_bc"`` (the paper: the iteration of the lowest
            Q_BC, and ``patience`` stops the chain) or ``"last"`` (the last iteration's, the
            chain runs ``max_iterations``; for DAgger, whose aggregated data make Q_BC on the
            ADMM demonstrations no measure of progress) or ``"validation"`` (the chain runs
            ``max_iterations`` and keeps the iteration whose policy, rolled out in the torch
            model from ``validation_starts`` starts of the training distribution drawn with
            their own seed, has the lowest mean task cost;
            :mod:`~torchrl_veronica.collectors.model_validation`; beyond the paper).
        validation_starts: number of those starts (read by ``select: validation`` only).
        validation_env: where the validation rollouts run: ``"model"`` (the torch model) or
            ``"pybullet"`` (the evaluation simulator, on the same validation starts; the torch
            model's summary is then recorded beside it as ``model_validation_*``).
    """

    rho_x: float = 1.0
    rho_u: float = 1.0
    max_iterations: int = 10
    patience: int = 1
    pl_steps: int = 20
    pl_lr: float = 0.01
    pl_tolerance: float = 1e-5
    pl_max_iterations: int = 50
    pl_method: str = "gauss_newton"
    relabel_states: int = 0
    relabel_warm_start: str = "task"
    relabel_noise: float = 0.0
    relabel_env: str = "model"
    select: str = "q_bc"
    validation_starts: int = 256
    validation_env: str = "model"


#: ``admm.select`` values (:class:`AdmmConfig`).
ADMM_SELECT = ("q_bc", "last", "validation")


@dataclass
class PolicyConfig:
    """Network passed to ``make_policy`` (Appendix C: 2x8 cart-pole, 2x64 KUKA-3).

    Attributes:
        kind: ``"mlp"`` (:class:`~torchrl_veronica.modules.MLP`) or ``"residual_mlp"`` (the
            paper's 7-DOF KUKA network, :class:`~torchrl_veronica.modules.ResidualMLP`: its
            first and last hidden sizes equal, for the skip connection).
        hidden: the hidden layer widths.
        activation: the hidden layers' activation
            (``torchrl_veronica.modules.activations.ACTIVATIONS``).
        bound_actions: squash the output smoothly into the task's torque limits
            (``c + h·tanh(z)``); off: a linear output, the paper's setting (the simulator
            clips the torques).
        normalize: standardize observations and actions inside the policy with the mean and
            std of the first demonstrations (saved with the policy); the smoothness losses then
            measure ε and σ in the standardized observation units.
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
        variants: methods to train: regularizers (``VARIANTS``), each its own ADMM chain, and
            ``"ppo"``, the PPO baseline trained by interaction (settings in ``ppo:``).
        alpha: regularization weight α.
        epsilon: perturbation bound ε (ℓ2 ball).
        num_steps: follower ascent steps K.
        step_size: follower step size lr_adv.
        init_std: σ of the initial perturbation (and of the Gaussian regularizer).
        follower: follower optimizer, ``"sgd"`` or ``"adam"``.
        action_units: the units of Q_BC, of the regularizers' output distance
            ``‖π(x) − π(x + δ)‖²`` and of the BC term of the primal PL update: ``"raw"`` (the
            task's, N·m for the arms: the paper's ``‖π(x) − u‖²``) or ``"standardized"`` (each
            action dimension divided by the demonstrations' standard deviation, the
            normalized policy's output scale; i.e. the raw loss with weights ``1/s_k²``, so
            a light wrist weighs as much as a heavy shoulder). Needs ``policy.normalize``.
    """

    variants: tuple[str, ...] = ("none", "gaussian", "adversarial", "stackelberg")
    alpha: float = 1.0
    epsilon: float = 5e-3
    num_steps: int = 1
    step_size: float = 5e-3
    init_std: float = 1e-3
    follower: str = "sgd"
    action_units: str = "raw"


#: ``loss.action_units`` values (:class:`LossConfig`).
ACTION_UNITS = ("raw", "standardized")


@dataclass
class LearnerConfig:
    """One policy update (eq. admm_pl): AdamW, clipping, epochs, model averaging.

    Attributes:
        epochs: passes over the demonstrations per policy update.
        batch_size: minibatch size.
        lr, weight_decay: AdamW's learning rate and weight decay.
        grad_clip: the largest gradient norm (``null``: no clipping).
        averaging_fraction: the fraction of the final epochs whose weights are averaged into
            the policy the update returns (0: the last epoch's weights).
        logger: where the training curves go (``RUN/logs/<variant>/``, TorchRL's loggers):
            ``"csv"``, ``"tensorboard"``, ``"wandb"`` (offline, no account) or ``"none"``.
        storage: where the demonstrations' replay buffer lives: ``"memory"``
            (``LazyTensorStorage``, on the device) or ``"disk"`` (``LazyMemmapStorage`` in a
            temporary folder, for demonstrations larger than memory).
        progress: progress bars (tqdm) while training.
    """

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
class PpoConfig:
    """The PPO baseline (``"ppo"`` in ``loss.variants``; :class:`~torchrl_veronica.training.
    PPOTrainer`): TorchRL's Collector, GAE and ClipPPOLoss on ``TorchTaskEnv``, a policy of
    ``policy.kind`` / ``policy.hidden`` (plus a critic of the same hidden sizes).

    Attributes:
        frames: environment-step budget (``frames // frames_per_batch`` batches are run).
        num_envs: environments stepped together.
        frames_per_batch: a multiple of ``num_envs × task horizon``; ``null``: one episode per
            environment per batch.
        minibatch_size, epochs: Adam steps per batch (``epochs`` passes over shuffled
            minibatches).
        lr, max_grad_norm: Adam's learning rate and the gradient-norm clip.
        clip_epsilon, entropy_coef, critic_coef, loss_critic_type: ``ClipPPOLoss``.
        gamma, gae_lambda: ``GAE``.
        init_std: initial (state-independent) pre-tanh std of the ``TanhNormal`` actor.
        reward_scale: reward multiplier (``null``: 1 / std of the first batch's discounted
            returns-to-go).
        terminal_cost: add ``−ℓ_f(x_T)`` at the horizon (the return is then ``−J``).
        divergence_cost, divergence_bound: a step whose next state is non-finite or beyond the
            bound ends its episode with reward ``−divergence_cost``.
        normalize_observations: standardize inputs with running statistics (fixed per batch).
    """

    frames: int = 1_000_000
    num_envs: int = 64
    frames_per_batch: int | None = None
    minibatch_size: int = 512
    epochs: int = 10
    lr: float = 3e-4
    max_grad_norm: float = 0.5
    clip_epsilon: float = 0.2
    entropy_coef: float = 0.0
    critic_coef: float = 0.5
    loss_critic_type: str = "l2"
    gamma: float = 0.99
    gae_lambda: float = 0.95
    init_std: float = 0.05
    reward_scale: float | None = None
    terminal_cost: bool = True
    divergence_cost: float = 1e7
    divergence_bound: float = 1e3
    normalize_observations: bool = True


@dataclass
class EvaluationConfig:
    """Disturbed PyBullet rollouts (Section 4) and plots.

    Attributes:
        num_initial_conditions: rollouts per condition (paper: 100).
        split: which held-out starts a run is evaluated on: ``"test"`` (default: drawn with
            ``seed``, for the numbers one reports, evaluated once at the end) or
            ``"validation"`` (drawn with ``validation_seed``, for choosing settings while
            developing a recipe; ``veronica train ... evaluation.split=validation``).
        seed: the test starts' seed (initial conditions and noise).
        validation_seed: the validation starts' seed; must differ from ``seed``. 10000 is the
            seed every evaluation of this project used up to session 7, so choices made then
            were made on it: it serves as the validation seed since.
        conditions: subset of ``CONDITIONS``.
        sensor_noise_zeta, transition_noise_zeta: ζ of the uniform ℓ∞ noise.
        mass_offset: per-link mass change for ``model_mismatch`` (kg); every link must keep
            a positive mass (checked against the task's URDF before a run trains).
        mass_floor: ``null`` (default) or a floor (kg, > 0) of the offset link masses, for an
            offset that would leave a light link without mass (``max(m + offset, floor)``);
            the report states which links it floors. Before issue 25 the simulator floored
            every link at 0.001 kg silently; ``recipes/hopper.yaml`` and
            ``recipes/custom_arm.yaml`` keep that as ``mass_floor: 0.001``.
        unstable_factor: a rollout is unstable when its cost exceeds this × the baseline max.
        plot_index: which initial condition the control plots show.
        plot_joint: state index used as the "joint angle" axis of the control plot.
        baseline: how the TO baseline is played in the simulator: ``"tracking"`` (the DDP
            solution with its feedback gains, ``TrackingPolicy``) or ``"open_loop"`` (its
            controls replayed alone, as the paper's hopper experiment does).
    """

    num_initial_conditions: int = 100
    split: str = "test"
    seed: int = 20_000
    validation_seed: int = 10_000
    conditions: tuple[str, ...] = CONDITIONS
    sensor_noise_zeta: float = 0.01
    transition_noise_zeta: float = 0.01
    mass_offset: float = -0.25
    mass_floor: float | None = None
    unstable_factor: float = 2.0
    plot_index: int = 0
    plot_joint: int = 0
    baseline: str = "tracking"

    @property
    def starts_seed(self) -> int:
        """The seed of the starts (and noise) this evaluation uses: ``seed`` for the test
        split, ``validation_seed`` for the validation split."""
        return self.seed if self.split == "test" else self.validation_seed

    def resolved(self) -> EvaluationConfig:
        """This config with ``seed`` set to :attr:`starts_seed` (what the collectors read)."""
        return dataclasses.replace(self, seed=self.starts_seed)


#: ``evaluation.split`` values (:class:`EvaluationConfig`).
EVALUATION_SPLITS = ("test", "validation")


@dataclass
class RecipeConfig:
    """A full recipe: everything ``run_recipe`` needs.

    Attributes:
        seed: the run's base seed; every random stream (training starts, policy
            initialisation, minibatches, perturbations) is derived from it.
        seeds: when non-empty, one full training + evaluation per seed (``RUN/seed<k>/``, each
            with ``seed = k``) and a report across seeds (mean ± sample std); ``seed`` is then
            unused.
        task, teacher, admm, policy, loss, learner, ppo, evaluation: the sections.
        device: where the teacher (box-DDP), the policy update and the primal PL update run:
            ``cpu`` (default), ``cuda``, ``cuda:<k>`` or ``auto`` (``cuda`` when torch sees a
            GPU); the evaluation stays in PyBullet on the CPU.
    """

    seed: int = 0
    seeds: tuple[int, ...] = ()
    task: TaskConfig = field(default_factory=TaskConfig)
    teacher: TeacherConfig = field(default_factory=TeacherConfig)
    admm: AdmmConfig = field(default_factory=AdmmConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    ppo: PpoConfig = field(default_factory=PpoConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    device: str = "cpu"

    def __post_init__(self) -> None:
        _validate(self)


def __getattr__(name: str) -> Any:
    """``VARIANT_LABELS``: the reports' column names (``evaluation.report``'s), read lazily so
    that loading a recipe does not import the plotting stack."""
    if name == "VARIANT_LABELS":
        from .evaluation.report import VARIANT_LABELS

        return VARIANT_LABELS
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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


#: Seeds go to ``random``, numpy (mod 2**32) and torch generators (int64).
_SEED_RANGE = "an integer in [0, 2**63)"
_TEACHER_REGULARIZATION = ("both", "state", "control")
_BOX_GAINS = ("after_full_step", "always")
_BACKENDS = ("local", "ray")
_POLICY_KINDS = ("mlp", "residual_mlp")
_FOLLOWERS = ("sgd", "adam")
_LOGGERS = ("csv", "tensorboard", "wandb", "none")
_STORAGES = ("memory", "disk")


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


def _validate(cfg: RecipeConfig) -> None:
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
    _choice(te, "teacher", "regularization", _TEACHER_REGULARIZATION)
    _choice(te, "teacher", "box_gains", _BOX_GAINS)
    _choice(te, "teacher", "backend", _BACKENDS)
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
    from .collectors import ROLLOUT_ENVS
    from .training.dagger import WARM_STARTS

    _choice(a, "admm", "relabel_warm_start", WARM_STARTS)
    _number(a, "admm", "relabel_noise", low=0)
    _choice(a, "admm", "relabel_env", ROLLOUT_ENVS)
    _choice(a, "admm", "select", ADMM_SELECT)
    from .teacher.admm_teacher import PL_METHODS

    _choice(a, "admm", "pl_method", PL_METHODS)
    _choice(a, "admm", "validation_env", ROLLOUT_ENVS)

    p = cfg.policy
    _choice(p, "policy", "kind", _POLICY_KINDS)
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
    from .modules.activations import ACTIVATIONS

    _choice(p, "policy", "activation", sorted(ACTIVATIONS))

    lo = cfg.loss
    _entries("loss.variants", lo.variants, METHODS)
    for name in ("alpha", "epsilon", "step_size", "init_std"):
        _number(lo, "loss", name, low=0, strict=False)
    _count(lo, "loss", "num_steps")
    _choice(lo, "loss", "follower", _FOLLOWERS)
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
    _choice(le, "learner", "logger", _LOGGERS)
    _choice(le, "learner", "storage", _STORAGES)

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


def _validate_task(cfg: RecipeConfig) -> None:
    """The checks that need the task itself (its name, options and state size): the task is
    built (``make_task``, milliseconds) and thrown away."""
    from .tasks import TASKS, make_task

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


def _validate_ppo(pp: PpoConfig) -> None:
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
    _choice(pp, "ppo", "loss_critic_type", ("l2", "l1", "smooth_l1"))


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
        try:
            value = parse_yaml_value(text)
        except ValueError as err:
            raise ValueError(f"override {item!r}: {err}") from None
        _set_dotted(data, key, value)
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
        data = _resolve_recipe_urdf(_read_yaml(path), path)
    data = apply_overrides(data, overrides)
    cfg = _build(RecipeConfig, data, "")
    _validate(cfg)
    _validate_task(cfg)
    return cfg


def _resolve_recipe_urdf(data: dict, path: Path) -> dict:
    """A relative ``task.options.urdf`` that names a file beside the recipe, as an absolute
    path (so the resolved ``config.yaml`` of a run folder still finds it); other relative
    paths are left to the task (current directory, then pybullet_data)."""
    task = data.get("task")
    options = task.get("options") if isinstance(task, dict) else None
    urdf = options.get("urdf") if isinstance(options, dict) else None
    if isinstance(urdf, str) and urdf and not os.path.isabs(os.path.expanduser(urdf)):
        beside = path.resolve().parent / urdf
        if beside.is_file():
            options["urdf"] = str(beside)
    return data


def _yaml_problem(err: yaml.MarkedYAMLError) -> str:
    """``line L, column C: invalid YAML: <problem> (<context> at line l, column c)``."""

    def at(mark) -> str:
        return f"line {mark.line + 1}, column {mark.column + 1}"

    mark = err.problem_mark or err.context_mark
    text = (f"{at(mark)}: " if mark else "") + f"invalid YAML: {err.problem or err.context}"
    if err.problem and err.context:
        where = f" at {at(err.context_mark)}" if err.context_mark else ""
        text += f" ({err.context}{where})"
    return text


def _read_yaml(path: Path) -> dict:
    """The mapping in a recipe file; a malformed file is one ``ValueError`` line naming the
    file, line and column (1-based, as editors count) instead of PyYAML's traceback."""
    try:
        with open(path) as f:
            data = yaml.load(f, Loader=_Loader)
    except yaml.MarkedYAMLError as err:
        raise ValueError(f"recipe {str(path)!r}, {_yaml_problem(err)}") from None
    except yaml.YAMLError as err:
        raise ValueError(f"recipe {str(path)!r}: invalid YAML: {err}") from None
    if data is None:  # an empty file (or only comments) would silently train the defaults
        raise ValueError(
            f"recipe {str(path)!r} is empty: give at least task.name (see recipes/quick.yaml)"
        )
    if not isinstance(data, dict):
        raise ValueError(
            f"recipe {str(path)!r} must be a YAML mapping of sections, got a "
            f"{type(data).__name__}: {data!r}"
        )
    return data


def dump_config(cfg: RecipeConfig, path: str | os.PathLike) -> Path:
    """Write the resolved recipe as YAML (atomically)."""
    from ._utils import atomic_write

    text = yaml.safe_dump(config_to_dict(cfg), sort_keys=False)
    return atomic_write(path, lambda p: p.write_text(text))
