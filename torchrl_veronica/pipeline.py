"""The ADMM outer loop that wires every layer (paper Algorithm 2) and the run folder.

:func:`run_recipe` takes a recipe from nothing to trained, evaluated and compared policies:

1. N training initial conditions are sampled; the first primal TO update (box-DDP) is solved
   once and shared by every variant.
2. Each variant (``none``, ``gaussian``, ``adversarial``, ``stackelberg``, ``jacobian``) runs its
   own ADMM chain from that solve: policy update (eq. admm_pl, :class:`PolicyLearner`), primal PL
   update (eq. xr_update_main), dual update (eq. dual_updates), then primal TO (eq. admm_to,
   warm-started) for the next iteration, until Q_BC has not decreased for ``admm.patience``
   iterations or ``admm.max_iterations`` is reached. The policy of the best Q_BC is kept
   (``admm.select: last``: the chain runs ``max_iterations`` and keeps the last policy;
   ``validation``: it keeps the policy of the lowest mean cost on validation starts, rolled out
   in the torch model or PyBullet, :mod:`~torchrl_veronica.model_validation`). ``final.pt``
   holds every iteration's policy (``iteration_policies``) beside the kept one.
   The ``ppo`` method instead trains by interaction (:class:`~torchrl_veronica.ppo_baseline.
   PPOTrainer`, settings in ``ppo:``): no demonstrations, no ADMM.
3. Every variant and the TO baseline (DDP with its gains) are evaluated in PyBullet under the
   disturbance conditions; ``report.md``, ``report.json`` and ``plots/*.png`` are written.

Run folder: ``config.yaml`` (resolved recipe), ``checkpoints/`` (one atomic file per finished
stage plus the learner's per-epoch checkpoint), ``demonstrations/``, ``metrics.jsonl`` (one line per
ADMM iteration and variant: Q_BC, residuals), ``timings.json`` (wall seconds per stage,
:func:`stage_timings`), ``logs/`` (TorchRL CSV logs), ``evaluation.pt``,
``report.md``, ``report.json``, ``plots/``.

Resuming: every stage re-seeds torch's RNG from ``(seed, variant, iteration, stage)`` and every
epoch from ``(seed, variant, iteration, epoch)``, so a run killed at any point and resumed with
``resume=True`` redoes only the unfinished stage (or epoch) and ends with exactly the result of an
uninterrupted run.
"""

from __future__ import annotations

import contextlib
import copy
import json
import os
import sys
import time
from collections.abc import Iterable
from pathlib import Path

import torch
from tensordict import TensorDict

from ._utils import (
    atomic_torch_save,
    atomic_write,
    check_free_space,
    check_settings,
    clean_orphan_temp_files,
    load_checkpoint,
    make_run_folder,
    make_temp_dir,
    payload_bytes,
    resolve_device,
    run_folder_lock,
    seed_everything,
)
from .config import RecipeConfig, config_to_dict, dump_config, load_config
from .keys import ACTION, OBSERVATION
from .learner import DIAGNOSTICS, PolicyLearner, derive_seed
from .model_validation import rollout_summary, validation_starts

__all__ = [
    "LOSS_KEYS",
    "adopt_stages",
    "build_policy",
    "converged_demonstrations",
    "evaluate_run",
    "load_baseline",
    "load_policies",
    "make_loss",
    "normalization_stats",
    "observation_scale",
    "q_bc",
    "report_run",
    "report_settings",
    "run_recipe",
    "stage_timings",
    "training_cost",
    "variant_teacher",
]


_START = time.monotonic()


class _ModelSteps:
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


def _add_steps(record: dict, steps: _ModelSteps | None) -> None:
    if steps is not None:
        record["model_steps"] = record.get("model_steps", 0) + steps.lap()


def _log(msg: str) -> None:
    print(f"[veronica {time.monotonic() - _START:7.1f}s] {msg}", file=sys.stderr, flush=True)


def _load(path: Path):
    return load_checkpoint(path)  # tensors and plain data only: never runs code


def _make_task(cfg: RecipeConfig):
    from .tasks import TASKS, make_task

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
    from .modules import make_policy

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
    from .modules import standardization_stats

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
    from .modules import Standardize

    for module in policy.modules():
        if type(module) is Standardize:
            return module.scale.detach().clone()
    return None


def action_scale(policy) -> torch.Tensor | None:
    """The output scale of a normalized policy (its last ``Destandardize``), else ``None``."""
    from .modules import Destandardize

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
    from .objectives import VeronicaLoss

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


def _make_logger(cfg: RecipeConfig, run_dir: Path, variant: str):
    """TorchRL's logger of ``learner.logger`` writing under ``RUN/logs/`` (wandb: offline, no
    account, the run in ``RUN/logs/wandb/``)."""
    kind = cfg.learner.logger
    if kind == "none":
        return None
    if kind == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(variant, log_dir=str(run_dir / "logs"))
    if kind == "wandb":
        from torchrl.record.loggers import WandbLogger

        save_dir = run_dir / "logs" / "wandb"
        save_dir.mkdir(parents=True, exist_ok=True)
        return WandbLogger(
            variant, offline=True, save_dir=str(save_dir), project="torchrl_veronica",
            log_env_packages=False, reinit="create_new",
        )  # fmt: skip
    from torchrl.record.loggers import CSVLogger

    return CSVLogger(variant, log_dir=str(run_dir / "logs"))


def _make_teacher(cfg: RecipeConfig, task):
    from .teacher import ADMMTeacher, make_solver  # the TO baseline uses the same factory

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
    teacher = _make_teacher(cfg, task)
    a_scale = loss_action_scale(cfg, policy)
    if a_scale is not None:
        teacher.action_weight = a_scale.double().square().reciprocal()
    return teacher


def _make_buffer(cfg: RecipeConfig, demos: TensorDict, dtype: torch.dtype):
    """A ``DemonstrationBuffer`` (memory or temporary disk storage) holding ``demos``; the
    memory storage on their device (moved once, not per batch)."""
    from .data import DemonstrationBuffer

    buffer = DemonstrationBuffer(
        storage=cfg.learner.storage, batch_size=cfg.learner.batch_size, device=demos.device
    )
    buffer.extend(demos.apply(lambda t: t.to(dtype) if t.is_floating_point() else t))
    return buffer


def _default_run_dir(stem: str, resume: bool) -> Path:
    """A fresh timestamped ``runs/<stem>-<time>`` folder, or the latest one when resuming."""
    if resume:
        previous = sorted(Path("runs").glob(f"{stem}-*[0-9]"))
        if not previous:
            raise FileNotFoundError(
                f"cannot resume: no earlier run of {stem!r} under 'runs/' (pass --run-dir)"
            )
        return previous[-1]
    return Path("runs") / f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}"


def _prepare_run_dir(cfg: RecipeConfig, run_dir: Path, resume: bool) -> RecipeConfig:
    saved = run_dir / "config.yaml"
    if resume:
        if not saved.is_file():
            raise FileNotFoundError(
                f"cannot resume: {str(saved)!r} does not exist (start without --resume)"
            )
        old = load_config(saved)
        if config_to_dict(old) != config_to_dict(cfg):
            a, b = config_to_dict(old), config_to_dict(cfg)
            diff = [
                f"{s}.{k}" if isinstance(a[s], dict) else s
                for s in a
                for k in (a[s] if isinstance(a[s], dict) else [None])
                if (a[s].get(k) if k else a[s]) != (b[s].get(k) if k else b[s])
            ]
            raise ValueError(
                f"cannot resume {str(run_dir)!r}: the recipe differs from its config.yaml in {diff}"
            )
        return old
    if saved.exists() or (run_dir / "checkpoints").exists():
        raise FileExistsError(
            f"run folder {str(run_dir)!r} already holds a run; pass resume=True (--resume) or "
            "choose another run folder"
        )
    make_run_folder(run_dir)
    dump_config(cfg, saved)
    return cfg


def _write_metrics(run_dir: Path, histories: dict[str, list[dict]]) -> None:
    lines = [json.dumps(h) for v in histories for h in histories[v]]
    text = "\n".join(lines) + ("\n" if lines else "")
    atomic_write(run_dir / "metrics.jsonl", lambda p: p.write_text(text))


def _sample_bytes(task) -> int:
    """Bytes of one demonstration sample: state, observation, action, goal and cost in the
    task's dtype, ``trajectory_id`` and ``time_index`` (int64)."""
    item = torch.finfo(task.dtype).bits // 8
    dims = task.state_dim + task.obs_dim + task.control_dim + task.goal_dim + 1
    return item * dims + 16


def first_solve_bytes(cfg: RecipeConfig, task) -> int:
    """About what the first teacher solve writes (checked before it starts): the
    demonstrations' dump, exact from N, T and the task's sizes (:func:`storage_bytes`), and
    ``initial.pt`` (the ADMM variables, the solution with its feedback gains: an upper
    estimate)."""
    from .data.demonstration_buffer import storage_bytes

    n, t = cfg.task.num_initial_conditions, task.horizon
    nx, nu, ng = task.state_dim, task.control_dim, task.goal_dim
    item = torch.finfo(task.dtype).bits // 8
    demos = storage_bytes(n * t, _sample_bytes(task))
    initial = item * n * (4 * (t + 1) * nx + 5 * t * nu + t * nu * nx + 2 * (nx + ng))
    return demos + initial + (96 << 10)


def _initial_stage(cfg: RecipeConfig, task, run_dir: Path, steps=None) -> dict:
    """Training initial conditions + the first primal TO update, computed once for all variants."""
    path = run_dir / "checkpoints" / "initial.pt"
    settings = _fingerprints(cfg)["first_solve"]
    if path.is_file():
        state = _load(path)
        check_settings(path, state.get("settings"), settings, stage="the first teacher solve")
        return state
    what = "the first teacher solve (checkpoints/initial.pt, demonstrations/initial)"
    check_free_space(run_dir, first_solve_bytes(cfg, task), what)
    _log(f"teacher: first box-DDP solve of {cfg.task.num_initial_conditions} problems")
    gen = torch.Generator().manual_seed(derive_seed(cfg.seed, "train_initial_conditions"))
    initial = task.sample(cfg.task.num_initial_conditions, generator=gen)
    torch.manual_seed(derive_seed(cfg.seed, "teacher", 0))
    teacher = _make_teacher(cfg, task)
    teacher.reset(initial)
    started = time.perf_counter()
    if steps is not None:
        steps.lap()
    solution = teacher.primal_to_update()
    _record_time(run_dir, started, "first_solve")
    demos, dropped = converged_demonstrations(cfg, teacher)
    state = {
        "initial": initial,
        "teacher": teacher.state_dict(),
        "solution": solution,
        "normalization": normalization_stats(demos),
        "settings": settings,
    }
    _log(
        f"teacher: {int(solution.get('converged').sum())}/{solution.batch_size[0]} converged"
        + (f", {dropped} left out of the demonstrations" if dropped else "")
    )
    _add_steps(state, steps)
    buffer = _make_buffer(cfg, demos, task.dtype)
    buffer.dumps(str(run_dir / "demonstrations" / "initial"))
    atomic_torch_save(state, path)
    return state


def stage_settings(cfg: RecipeConfig) -> dict[str, dict | None]:
    """The recipe settings each shareable stage's result depends on (``run_recipe(share_from=)``).

    ``first_solve`` (training starts + the first primal TO update: ``checkpoints/initial.pt``,
    ``demonstrations/initial``) depends on the seed, the task, the teacher and ρx, ρu;
    ``baseline`` (the TO baseline's solve, ``checkpoints/baseline.pt``) on the task's settings,
    the solver's and the evaluation starts' seed and count; ``variant/<v>`` (its finished ADMM
    chain, ``checkpoints/<v>/final.pt``) on everything training reads, of ``loss.*`` only the
    keys :data:`LOSS_KEYS` gives ``v`` (``None``: a variant not known here is never shared).
    Each stage re-seeds torch from these settings alone, so equal settings give equal results.
    """
    d = config_to_dict(cfg)
    teacher = d["teacher"]
    learner = {k: v for k, v in d["learner"].items() if k not in ("progress", "logger")}
    out: dict[str, dict | None] = {
        "first_solve": {
            "seed": d["seed"],
            "task": d["task"],
            "teacher": teacher,
            "admm": {k: d["admm"][k] for k in ("rho_x", "rho_u")},
        },
        "baseline": {
            "task": {k: d["task"][k] for k in ("name", "options")},
            # the baseline is one make_solver solve: the ADMM teacher's chunking does not enter
            "teacher": {
                k: v for k, v in teacher.items() if k not in ("drop_unconverged", "chunk_size")
            },
            # the starts the baseline is solved from (the split's seed)
            "evaluation": {
                "seed": cfg.evaluation.starts_seed,
                "num_initial_conditions": cfg.evaluation.num_initial_conditions,
            },
        },
    }
    training = {k: d[k] for k in ("seed", "task", "teacher", "admm", "policy")}
    for v in cfg.loss.variants:
        takes = LOSS_KEYS.get(v)
        out[f"variant/{v}"] = (
            None
            if takes is None
            else {
                **training,
                "learner": learner,
                "loss": {k: d["loss"][k] for k in (*takes, "action_units")},
            }
        )
    return out


def _fingerprints(cfg: RecipeConfig) -> dict[str, dict | None]:
    """What each checkpoint records and ``--resume`` checks (:func:`check_settings`): the
    :func:`stage_settings`, with ``variant/ppo`` (seed, task, policy, ppo) and ``evaluation``
    (``evaluation.pt``: every setting the evaluated policies depend on, all but
    ``learner.progress``/``logger``, and the rollouts', not ``evaluation.unstable_factor`` or
    ``plot_joint``, which only the report reads)."""
    out = stage_settings(cfg)
    d = config_to_dict(cfg)
    if "ppo" in cfg.loss.variants:
        out["variant/ppo"] = {k: d[k] for k in ("seed", "task", "policy", "ppo")}
    learner = {k: v for k, v in d["learner"].items() if k not in ("progress", "logger")}
    report_only = ("unstable_factor", "plot_joint")
    ev = {k: v for k, v in d["evaluation"].items() if k not in report_only}
    out["evaluation"] = {**d, "learner": learner, "evaluation": ev}
    return out


def load_baseline(path: str | os.PathLike, settings: dict | None = None) -> TensorDict:
    """The TO baseline's solve in ``RUN/checkpoints/baseline.pt`` (``solve_baseline``'s
    ``TensorDict``; older runs saved it bare, newer ones beside the settings it was solved
    under, which ``settings`` — :func:`stage_settings`'s ``baseline`` — is checked against)."""
    path = Path(path)
    saved = _load(path)
    if isinstance(saved, dict):
        check_settings(path, saved.get("settings"), settings, stage="the TO baseline")
        return saved["baseline"]
    check_settings(path, None, settings, stage="the TO baseline")
    return saved


def _stage_files(stage: str) -> tuple[str, ...]:
    if stage == "first_solve":
        return ("checkpoints/initial.pt", "demonstrations/initial")
    if stage == "baseline":
        return ("checkpoints/baseline.pt",)
    return (f"checkpoints/{stage.split('/', 1)[1]}/final.pt",)


def _link_or_copy(src: Path, dst: Path) -> None:
    """Hard-link (else copy) ``src`` (a file or a folder) to ``dst``, appearing atomically."""
    import shutil

    def one(a, b):
        try:
            os.link(a, b)
        except OSError:
            shutil.copy2(a, b)

    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = make_temp_dir(dst)
    try:
        if src.is_dir():
            shutil.copytree(src, tmp / "x", copy_function=one)
        else:
            one(src, tmp / "x")
        os.replace(tmp / "x", dst)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def adopt_stages(
    cfg: RecipeConfig, run_dir: str | os.PathLike, donors: Iterable[str | os.PathLike]
) -> dict[str, str]:
    """Link into ``run_dir`` every finished shareable stage (:func:`stage_settings`) that it
    lacks and a donor run computed under the same settings; return ``{stage: donor}``.

    Checkpoints are replaced atomically, never written into, so the links stay independent.
    """
    run_dir = Path(run_dir)
    mine = stage_settings(cfg)
    adopted: dict[str, str] = {}
    for donor in (Path(d) for d in donors):
        if not (donor / "config.yaml").is_file() or donor.resolve() == run_dir.resolve():
            continue
        try:
            theirs = stage_settings(load_config(donor / "config.yaml"))
        except ValueError:  # a donor this version cannot read shares nothing
            continue
        for stage, settings in mine.items():
            files = _stage_files(stage)
            if settings is None or stage in adopted:
                continue
            if all((run_dir / f).exists() for f in files):
                continue
            if theirs.get(stage) != settings:
                if stage.startswith("variant/") and _shorter_chain(
                    settings, theirs.get(stage), donor / files[0], run_dir / files[0]
                ):
                    adopted[stage] = (
                        f"{donor} (its first {settings['admm']['max_iterations']} ADMM iterations)"
                    )
                continue
            if not all((donor / f).exists() for f in files):
                continue
            for f in files:
                if not (run_dir / f).exists():
                    _link_or_copy(donor / f, run_dir / f)
            adopted[stage] = str(donor)
    if adopted:
        _log(f"reused from earlier runs: {adopted}")
    return adopted


#: ``admm.select`` rules whose chains run every iteration (no early stop), so that the first K
#: iterations of a longer chain are the K-iteration chain.
_PREFIX_SELECT = ("last", "validation")


#: record entries of work a chain's last iteration does not do (relabeling; PL and dual updates)
_LAST_ITERATION_SKIPS = ("relabel_", "q_bc_pl", "pl_iterations", "residual_")


def _shorter_chain(mine: dict, theirs: dict | None, donor_final: Path, final: Path) -> bool:
    """Write ``final`` as the first ``K = mine.admm.max_iterations`` iterations of a donor chain
    (finished, or stopped after at least K iterations: its ``chain.pt``) whose settings differ
    only in a larger ``max_iterations`` (``select`` ``last`` or ``validation``): every stage
    re-seeds from ``(seed, variant, iteration, stage)`` and ``max_iterations`` only decides
    whether the last iteration relabels (DAgger) and when the chain stops, so iterations 1..K
    are those of a K-iteration run. The kept policy is the rule's choice over those K records.
    Returns whether it wrote ``final``."""
    if theirs is None or mine.get("admm", {}).get("select") not in _PREFIX_SELECT:
        return False
    k, m = mine["admm"]["max_iterations"], theirs["admm"]["max_iterations"]
    source = donor_final if donor_final.is_file() else donor_final.with_name("chain.pt")
    if m <= k or not source.is_file():  # a stopped chain (chain.pt) serves as far as it ran
        return False
    strip = {**mine, "admm": {**mine["admm"], "max_iterations": None}}
    if {**theirs, "admm": {**theirs["admm"], "max_iterations": None}} != strip:
        return False
    donor = _load(source)
    policies = donor.get("iteration_policies", {})
    history = [dict(h) for h in donor["history"][:k]]
    if len(history) < k or any(p not in policies for p in range(1, k + 1)):
        return False
    # a K-iteration chain does not relabel after its last policy update, nor run its PL and
    # dual updates (they would only feed a primal TO update that never comes)
    history[-1] = {
        key: v for key, v in history[-1].items() if not key.startswith(_LAST_ITERATION_SKIPS)
    }
    history[-1]["primal_pl_skipped"] = True
    score = _SELECT_SCORE[mine["admm"]["select"]]
    best = min(history, key=score)["iteration"]
    final.parent.mkdir(parents=True, exist_ok=True)
    atomic_torch_save(
        {
            "policy": policies[best],
            "best_iteration": best,
            "history": history,
            "iteration_policies": {p: policies[p] for p in range(1, k + 1)},
            "derived_from": {
                "run": str(source.parents[2]),
                "file": source.name,
                "max_iterations": m,
            },
            "settings": mine,
        },
        final,
    )
    return True


def converged_demonstrations(cfg: RecipeConfig, teacher) -> tuple[TensorDict, int]:
    """The teacher's demonstrations ``[N', T]``, without the trajectories whose last DDP solve
    did not converge when ``teacher.drop_unconverged``; also returns how many were dropped."""
    from .keys import CONVERGED

    demos = teacher.demonstrations()
    if not cfg.teacher.drop_unconverged or teacher.solution is None:
        return demos, 0
    ok = teacher.solution.get(CONVERGED).to("cpu")
    if bool(ok.all()) or not bool(ok.any()):  # keep everything rather than nothing
        return demos, 0
    return demos[ok], int((~ok).sum())


def _run_variant(
    cfg, task, run_dir: Path, variant: str, shared: dict, progress: bool, steps=None
) -> dict:
    """One ADMM chain (Algorithm 2) for ``variant``; resumable stage by stage."""
    vdir = run_dir / "checkpoints" / variant
    final_path = vdir / "final.pt"
    settings, stage = _fingerprints(cfg).get(f"variant/{variant}"), f"variant {variant}"
    if final_path.is_file():
        final = _load(final_path)
        check_settings(final_path, final.get("settings"), settings, stage=stage)
        return final
    chain_path = vdir / "chain.pt"
    policy = build_policy(cfg, task, shared.get("normalization"))
    loss = make_loss(cfg, policy, variant)
    teacher = variant_teacher(cfg, task, policy)  # its PL update minimizes the same BC loss
    teacher.reset(shared["initial"])
    if chain_path.is_file():
        chain = _load(chain_path)
        check_settings(chain_path, chain.get("settings"), settings, stage=stage)
        chain["settings"] = settings
        policy.load_state_dict(chain["policy"])
        teacher.load_state_dict(chain["teacher"])
    else:
        teacher.load_state_dict(shared["teacher"])
        chain = {
            "iteration": 1,
            "stage": "to_done",  # the shared first primal TO update is done
            "history": [],
            "best": None,
            "since_best": 0,
            "settings": settings,
        }
    learner = PolicyLearner(
        policy,
        loss,
        epochs=cfg.learner.epochs,
        lr=cfg.learner.lr,
        weight_decay=cfg.learner.weight_decay,
        grad_clip=cfg.learner.grad_clip,
        averaging_fraction=cfg.learner.averaging_fraction,
        logger=_make_logger(cfg, run_dir, variant),
        checkpoint_path=vdir / "learner.pt",
        progress=progress,
        seed=derive_seed(cfg.seed, variant),
        settings=settings,
    )

    # its checkpoints: the teacher's state, one policy per iteration and the learner's (Adam)
    need = payload_bytes(shared["teacher"]) + payload_bytes(policy.state_dict()) * (
        cfg.admm.max_iterations + 6
    )
    if cfg.admm.relabel_states:  # the relabelled demonstrations the chain accumulates
        relabeled = cfg.task.num_initial_conditions * cfg.admm.relabel_states * task.horizon
        need += relabeled * _sample_bytes(task) * cfg.admm.max_iterations
    check_free_space(vdir.parent, need, f"the checkpoints of variant {variant!r}")
    if steps is not None:
        steps.lap()  # count the chain's own model steps from here
    validation = (
        validation_starts(task, cfg.admm.validation_starts, cfg.seed)
        if cfg.admm.select == "validation"
        else None
    )

    def save(stage: str, started: float | None = None, **extra) -> None:
        _add_steps(chain, steps)
        if started is not None:  # wall seconds of the stage just finished
            _record_time(run_dir, started, variant, str(chain["iteration"]), _STAGE_NAMES[stage])
        chain.update(stage=stage, **extra)
        chain["policy"] = policy.state_dict()
        chain["teacher"] = teacher.state_dict()
        atomic_torch_save(chain, chain_path)

    while True:
        p = chain["iteration"]
        started = time.perf_counter()
        if chain["stage"] == "dual_done":
            torch.manual_seed(derive_seed(cfg.seed, variant, p, "primal_to"))
            teacher.primal_to_update()
            save("to_done", started)
            started = time.perf_counter()
        if chain["stage"] == "to_done":
            demos, dropped = converged_demonstrations(cfg, teacher)
            extra = chain.get("relabeled")
            train = demos if extra is None else torch.cat([demos, extra], 0)
            buffer = _make_buffer(cfg, train, task.dtype)
            epochs = learner.fit(buffer, tag=f"iteration{p}")
            chain["pending"] = {
                "q_bc": q_bc(policy, demos),
                "bc_rmse_per_action": bc_rmse_per_action(policy, demos),
                "train_loss": epochs[-1]["loss"],
                "unconverged": dropped,
                "demonstrations": int(train.batch_size[0]),
                **{k: v for k, v in epochs[-1].items() if k in DIAGNOSTICS},
            }
            if validation is not None:
                where = cfg.admm.validation_env
                summary = rollout_summary(task, policy, validation, where=where)
                chain["pending"].update({f"validation_{k}": v for k, v in summary.items()})
                if where != "model":  # the model's view beside it: the gap the choice sees
                    summary = rollout_summary(task, policy, validation, where="model")
                    chain["pending"].update(
                        {f"model_validation_{k}": v for k, v in summary.items()}
                    )
            del buffer
            if cfg.admm.relabel_states and p < cfg.admm.max_iterations:
                chain["relabeled"], stats = _relabel(
                    cfg, task, teacher, policy, variant, p, extra, demos.get("state")
                )
                chain["pending"].update({f"relabel_{k}": v for k, v in stats.items()})
            save("policy_done", started)
            started = time.perf_counter()
        if chain["stage"] == "policy_done":
            if _chain_stops(cfg, chain, {"iteration": p, **chain["pending"]}):
                # The last iteration: X^PL, U^PL and the duals would only feed a primal TO
                # update that never comes, so the PL and dual updates are skipped.
                chain["pending"]["primal_pl_skipped"] = True
            else:
                torch.manual_seed(derive_seed(cfg.seed, variant, p, "primal_pl"))
                pl = teacher.primal_pl_update(policy)
                chain["pending"]["q_bc_pl"] = float(pl["q_bc"]) if isinstance(pl, dict) else None
                if isinstance(pl, dict):
                    chain["pending"]["pl_iterations"] = int(pl["iterations"])
            # (a skipped PL update records no time: timings.json lists the stages that ran)
            save("pl_done", None if chain["pending"].get("primal_pl_skipped") else started)
            started = time.perf_counter()
        if chain["stage"] == "pl_done":
            res = {}
            if not chain["pending"].get("primal_pl_skipped"):
                teacher.dual_update()
                res = teacher.residuals()
            record = {
                "variant": variant,
                "iteration": p,
                **chain.pop("pending"),
                **{f"residual_{k}": float(v) for k, v in res.items()},
            }
            chain["history"].append(record)
            best = chain["best"]
            score = _SELECT_SCORE[cfg.admm.select]
            snapshot = copy.deepcopy(policy.state_dict())  # one copy, shared by both entries
            chain.setdefault("iteration_policies", {})[p] = snapshot
            if best is None or score(record) < score(best):
                chain["best"] = {
                    **{k: record[k] for k in _SCORED_KEYS if k in record},
                    "policy": snapshot,
                }
                chain["since_best"] = 0
            else:
                chain["since_best"] += 1
            _log(
                f"{variant}: ADMM iteration {p}: Q_BC={record['q_bc']:.4e} "
                + (
                    "(last iteration: no PL and dual updates)"
                    if record.get("primal_pl_skipped")
                    else f"primal={record.get('residual_primal', float('nan')):.3e} "
                    f"dual={record.get('residual_dual', float('nan')):.3e}"
                )
                + (
                    f" validation mean cost={record['validation_cost_mean']:.4g}"
                    if "validation_cost_mean" in record
                    else ""
                )
            )
            if not record.get("primal_pl_skipped"):
                _record_time(run_dir, started, variant, str(p), "dual")
            if _chain_stopped(cfg, chain, p):
                _add_steps(chain, steps)
                final = {
                    "policy": chain["best"]["policy"],
                    "best_iteration": chain["best"]["iteration"],
                    "history": chain["history"],
                    "iteration_policies": chain["iteration_policies"],
                    **({"model_steps": chain["model_steps"]} if "model_steps" in chain else {}),
                    "settings": settings,
                }
                atomic_torch_save(final, final_path)
                return final
            save("dual_done", iteration=p + 1)


#: ``admm.select`` → the score of an iteration's record (lower is kept; ties keep the earlier
#: iteration, except ``last``, whose score falls with the iteration).
_SELECT_SCORE = {
    "q_bc": lambda r: r["q_bc"],
    "last": lambda r: -r["iteration"],
    "validation": lambda r: r["validation_cost_mean"],
}
#: the record entries a chain's ``best`` keeps, so that every rule can score it
_SCORED_KEYS = ("iteration", "q_bc", "validation_cost_mean")


def _chain_stopped(cfg: RecipeConfig, chain: dict, p: int) -> bool:
    """Whether the chain ends after iteration ``p`` (its record already scored)."""
    return p >= cfg.admm.max_iterations or (
        cfg.admm.select == "q_bc" and chain["since_best"] >= cfg.admm.patience
    )


def _chain_stops(cfg: RecipeConfig, chain: dict, record: dict) -> bool:
    """Whether the chain will end after the iteration of ``record`` (known once its policy
    update is scored, before its primal PL update): :func:`_chain_stopped` with the
    ``since_best`` that scoring ``record`` will give."""
    best = chain["best"]
    score = _SELECT_SCORE[cfg.admm.select]
    since_best = 0 if best is None or score(record) < score(best) else chain["since_best"] + 1
    return _chain_stopped(cfg, {**chain, "since_best": since_best}, int(record["iteration"]))


#: Names of the ADMM stages in ``timings.json``, by the chain stage that marks them finished.
_STAGE_NAMES = {
    "to_done": "primal_to",
    "policy_done": "policy",
    "pl_done": "primal_pl",
}


def _record_time(run_dir: Path, started: float, *path: str) -> None:
    """Store ``perf_counter() - started`` at ``path`` in ``RUN/timings.json`` (atomic).

    Kept apart from ``metrics.jsonl`` so that a resumed run's metrics stay identical to an
    uninterrupted run's; a stage resumed after a kill records only its last attempt.
    """
    seconds = time.perf_counter() - started
    file = run_dir / "timings.json"
    timings = json.loads(file.read_text()) if file.is_file() else {}
    node = timings
    for key in path[:-1]:
        node = node.setdefault(key, {})
    node[path[-1]] = seconds
    text = json.dumps(timings, indent=1) + "\n"
    atomic_write(file, lambda q: q.write_text(text))


def stage_timings(run_dir: str | os.PathLike) -> dict:
    """Wall seconds per stage of a run, from ``RUN/timings.json`` (paper Algorithm 2's stages).

    Returns ``first_solve`` (the shared first primal TO update), per variant the sums over its
    ADMM iterations of ``primal_to``, ``policy`` (the learner's epochs, and DAgger when on),
    ``primal_pl`` and ``dual`` with ``iterations`` (how many) and ``runs`` (per stage, in how
    many iterations it ran: a chain's first iteration has no primal TO update of its own, its
    last no PL and dual updates), then ``baseline_solve`` and
    ``evaluation`` (every variant under every condition in PyBullet, with the baseline's
    replay), as far as they were recorded.
    """
    file = Path(run_dir) / "timings.json"
    timings = json.loads(file.read_text()) if file.is_file() else {}
    out: dict = {}
    for key, value in timings.items():
        if not isinstance(value, dict):
            out[key] = value
            continue
        per: dict = {"iterations": len(value), "runs": {}}
        for stages in value.values():
            for stage, seconds in stages.items():
                per[stage] = per.get(stage, 0.0) + seconds
                per["runs"][stage] = per["runs"].get(stage, 0) + 1
        out[key] = per
    return out


def _run_ppo(cfg, task, run_dir: Path, progress: bool) -> dict:
    """The PPO baseline (``ppo`` in ``loss.variants``); resumable batch by batch."""
    import dataclasses

    from .ppo_baseline import PPOTrainer

    vdir = run_dir / "checkpoints" / "ppo"
    final_path = vdir / "final.pt"
    settings = _fingerprints(cfg)["variant/ppo"]
    if final_path.is_file():
        final = _load(final_path)
        check_settings(final_path, final.get("settings"), settings, stage="variant ppo")
        return final
    trainer = PPOTrainer(
        task,
        **dataclasses.asdict(cfg.ppo),
        kind=cfg.policy.kind,
        hidden=tuple(cfg.policy.hidden),
        activation=cfg.policy.activation,
        seed=derive_seed(cfg.seed, "ppo"),
        checkpoint_path=vdir / "trainer.pt",
        logger=_make_logger(cfg, run_dir, "ppo"),
        progress=progress,
        settings=settings,
    )
    out = trainer.fit()
    final = {
        "policy": out["policy"],
        "history": [{"variant": "ppo", **h} for h in out["history"]],
        "env_steps": out["env_steps"],
        "model_steps": out["env_steps"],  # one torch-model transition per env step
        "wall_time_s": out["wall_time_s"],  # of the kept batches (a killed batch is redone)
        "settings": settings,
    }
    _log(
        f"ppo: {out['env_steps']} env steps in {out['wall_time_s']:.0f} s, last batch's mean "
        f"episode cost {final['history'][-1]['episode_cost']:.4g}"
    )
    atomic_torch_save(final, final_path)
    return final


def _relabel(cfg, task, teacher, policy, variant: str, p: int, extra, demo_states):
    """DAgger stage: relabel policy-visited states with box-DDP; returns the grown extra set
    (``demo_states [N, T, nx]``: the ADMM demonstrations' states, for the covariate shift)."""
    from .dagger import DaggerRelabeler
    from .teacher import make_solver

    relabeler = DaggerRelabeler(
        task,
        make_solver(task, cfg.teacher),
        states_per_trajectory=cfg.admm.relabel_states,
        drop_unconverged=cfg.teacher.drop_unconverged,
        warm_start=cfg.admm.relabel_warm_start,
        rollout_noise=cfg.admm.relabel_noise,
        rollout_env=cfg.admm.relabel_env,
    )
    gen = torch.Generator().manual_seed(derive_seed(cfg.seed, variant, p, "relabel"))
    torch.manual_seed(derive_seed(cfg.seed, variant, p, "relabel_solve"))
    first_id = teacher.num_trajectories + (0 if extra is None else int(extra.batch_size[0]))
    new, stats = relabeler.relabel(
        policy,
        teacher.initial,
        demo_states=demo_states.reshape(-1, task.state_dim),
        demo_actions=teacher.demonstrations().get(ACTION),  # U^PL, one row per start
        generator=gen,
        first_trajectory_id=first_id,
    )
    _log(
        f"{variant}: DAgger relabeled {int(stats['relabeled'])} visited states "
        f"(covariate shift median {stats['shift_median']:.3g} std units)"
    )
    if new.batch_size[0] == 0:
        return extra, stats
    return (new if extra is None else torch.cat([extra, new], 0)), stats


def load_policies(
    run_dir: str | os.PathLike,
    cfg: RecipeConfig | None = None,
    task=None,
    *,
    variants: Iterable[str] | None = None,
):
    """The final policy of every variant of a finished run: ``{variant: TensorDictModule}``
    (``variants``: only those; :func:`torchrl_veronica.load_policy` checks the names)."""
    run_dir = Path(run_dir)
    cfg = cfg or load_config(run_dir / "config.yaml")
    task = task or _make_task(cfg)
    policies = {}
    for variant in cfg.loss.variants if variants is None else variants:
        path = run_dir / "checkpoints" / variant / "final.pt"
        if not path.is_file():
            raise FileNotFoundError(f"no trained policy for {variant!r}: {str(path)!r} is missing")
        state = _load(path)["policy"]
        if variant == "ppo":
            from .ppo_baseline import make_ppo_policy

            p = cfg.policy
            policy = make_ppo_policy(task, kind=p.kind, hidden=p.hidden, activation=p.activation)
            policy.load_state_dict(state)
            policies[variant] = policy
            continue
        built = cfg
        if cfg.policy.normalize and not any(k.endswith(".scale") for k in state):
            # a run from before `policy.normalize` existed (its config.yaml lacks the key)
            built = copy.deepcopy(cfg)
            object.__setattr__(built.policy, "normalize", False)
        policy = build_policy(built, task)
        policy.load_state_dict(state)
        policies[variant] = policy
    return policies


def _histories(run_dir: Path, cfg: RecipeConfig) -> dict[str, list[dict]]:
    out = {}
    for variant in cfg.loss.variants:
        path = run_dir / "checkpoints" / variant / "final.pt"
        if path.is_file():
            out[variant] = _load(path)["history"]
    return out


def _evaluation_overrides(overrides: Iterable[str]) -> tuple[list[str], str]:
    """Check that every override is ``evaluation.<key>=<value>``; return them and their folder
    name (``sensor_noise_zeta=0.05,mass_offset=-0.1``)."""
    overrides = [o.strip() for o in overrides]
    bad = [o for o in overrides if not o.startswith("evaluation.") or "=" not in o]
    if bad:
        raise ValueError(
            f"veronica evaluate takes only evaluation.<key>=<value> overrides, got {bad}"
        )
    name = ",".join(o[len("evaluation.") :].replace("/", "_").replace(" ", "") for o in overrides)
    return overrides, name


def evaluation_bytes(cfg: RecipeConfig, task, num_policies: int, base_path: Path) -> int:
    """About what an evaluation writes (checked before it starts): the TO baseline's
    ``baseline.pt`` unless there, ``evaluation.pt`` (per-rollout metrics of every policy and
    condition, float64, and traces) and 4 MiB for the report and its plots."""
    n, t = cfg.evaluation.num_initial_conditions, task.horizon
    nx, nu = task.state_dim, task.control_dim
    item = torch.finfo(task.dtype).bits // 8
    conditions = len(cfg.evaluation.conditions)
    baseline = 0 if base_path.is_file() else item * n * ((t + 1) * nx + t * nu * (nx + 2))
    rollouts = 8 * 16 * n * (num_policies + 1) * conditions
    traces = item * ((t + 1) * nx + t * nu) * (num_policies + 1) * conditions
    return baseline + rollouts + traces + (4 << 20)


def evaluate_run(
    run_dir: str | os.PathLike, *, overrides: Iterable[str] = (), progress: bool = True
) -> dict:
    """(Re-)run the PyBullet evaluation of a trained run; write ``evaluation.pt``; return it.

    With ``overrides`` (``evaluation.<key>=<value>`` only, e.g.
    ``evaluation.sensor_noise_zeta=0.05``) the saved policies are evaluated under those settings
    and everything (``config.yaml``, ``evaluation.pt``, ``report.md``/``.json``, ``plots/``) goes
    to ``RUN/evaluations/<overrides>/``; the run's own results are left untouched. A multi-seed
    run evaluates every seed so and writes the report across seeds there too.
    """
    from .collectors import evaluate_policies, model_mismatch_masses, solve_baseline

    run_dir = Path(run_dir)
    cfg_path = run_dir / "config.yaml"
    if not cfg_path.is_file():
        raise FileNotFoundError(f"{str(run_dir)!r} is not a run folder (no config.yaml)")
    overrides, name = _evaluation_overrides(overrides)
    base_cfg = load_config(cfg_path)
    cfg = load_config(cfg_path, overrides)
    out_dir = run_dir / "evaluations" / name if overrides else run_dir
    if cfg.seeds:
        results = {
            s: evaluate_run(_seed_dir(run_dir, s), overrides=overrides, progress=progress)
            for s in cfg.seeds
        }
        if overrides:
            dump_config(cfg, out_dir / "config.yaml")
            sub = Path("evaluations") / name
            _write_seed_report(cfg, out_dir, {s: _seed_dir(run_dir, s) / sub for s in cfg.seeds})
        return results
    task = _make_task(cfg)
    model_mismatch_masses(task, cfg.evaluation)
    policies = load_policies(run_dir, cfg, task)
    ev = cfg.evaluation.resolved()  # seed: the test or the validation starts' (split)
    gen = torch.Generator().manual_seed(ev.seed)
    initial = task.sample(ev.num_initial_conditions, generator=gen)
    same_starts = (ev.seed, ev.num_initial_conditions) == (
        base_cfg.evaluation.starts_seed,
        base_cfg.evaluation.num_initial_conditions,
    )
    base_path = (run_dir if same_starts else out_dir) / "checkpoints" / "baseline.pt"
    fingerprints = _fingerprints(cfg)
    check_free_space(out_dir, evaluation_bytes(cfg, task, len(policies), base_path), "evaluation")
    if base_path.is_file():
        baseline = load_baseline(base_path, fingerprints["baseline"])
    else:
        _log(f"evaluation: TO baseline on {ev.num_initial_conditions} held-out problems")
        torch.manual_seed(derive_seed(ev.seed, "baseline_solve"))
        started = time.perf_counter()
        baseline = solve_baseline(task, initial, cfg.teacher)
        atomic_torch_save({"baseline": baseline, "settings": fingerprints["baseline"]}, base_path)
        _record_time(base_path.parents[1], started, "baseline_solve")
    _log(f"evaluation: {len(policies)} variants x {len(ev.conditions)} conditions in PyBullet")
    started = time.perf_counter()
    if cfg.teacher.backend == "ray":  # the rollouts shard like the teacher's solves
        from .sharded_evaluation import evaluate_policies_sharded

        results = evaluate_policies_sharded(
            task, policies, initial, ev, baseline=baseline, num_workers=cfg.teacher.num_workers,
            address=cfg.teacher.ray_address, progress=progress,
        )  # fmt: skip
    else:
        results = evaluate_policies(
            task, policies, initial, ev, baseline=baseline, progress=progress
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    _record_time(out_dir, started, "evaluation")
    if overrides:
        dump_config(cfg, out_dir / "config.yaml")
        atomic_torch_save(
            {**results, "settings": fingerprints["evaluation"]}, out_dir / "evaluation.pt"
        )
        hist, training = _admm_history(run_dir, cfg), training_cost(run_dir, cfg)
        _write_run_report(cfg, results, hist, out_dir, training, run_dir)
    else:
        atomic_torch_save(
            {**results, "settings": fingerprints["evaluation"]}, run_dir / "evaluation.pt"
        )
    return results


def _mass_floor_note(cfg: RecipeConfig) -> str:
    """``evaluation.mass_floor`` in words, with the links it floors (``""`` when unset)."""
    from .collectors import model_mismatch_masses

    ev = cfg.evaluation
    if ev.mass_floor is None:
        return ""
    masses = model_mismatch_masses(_make_task(cfg), ev)
    floored = [
        f"{k} {m:g} → {new:g} kg" for k, (m, new) in masses.items() if m + ev.mass_offset < new
    ]
    return f", floored at {ev.mass_floor:g} kg (evaluation.mass_floor" + (
        f": {', '.join(floored)})" if floored else ": no link floored)"
    )


def report_settings(cfg: RecipeConfig) -> dict:
    """What a report's numbers depend on, in words (listed in ``report.md``)."""
    ev, lo = cfg.evaluation, cfg.loss
    units = "standardized observation units" if cfg.policy.normalize else "raw observation units"
    return {
        "task": f"{cfg.task.name} {cfg.task.options or ''}".strip(),
        "training": (
            (f"seeds {list(cfg.seeds)}" if cfg.seeds else f"seed {cfg.seed}")
            + f", N = {cfg.task.num_initial_conditions} trajectories, "
            f"{cfg.learner.epochs} epochs x at most {cfg.admm.max_iterations} ADMM iterations, "
            f"batch {cfg.learner.batch_size}"
            + (
                f", DAgger {cfg.admm.relabel_states} state(s)/trajectory (warm start: "
                f"{cfg.admm.relabel_warm_start}, rollout noise ζ = {cfg.admm.relabel_noise:g}"
                + (", rollouts in PyBullet" if cfg.admm.relabel_env == "pybullet" else "")
                + ")"
                if cfg.admm.relabel_states
                else ""
            )
            + (", the last ADMM iteration's policy kept" if cfg.admm.select == "last" else "")
            + (
                ", the ADMM iteration of the lowest mean cost in "
                + ("PyBullet" if cfg.admm.validation_env == "pybullet" else "the torch model")
                + f" on {cfg.admm.validation_starts} validation starts kept"
                if cfg.admm.select == "validation"
                else ""
            )
        ),
        "evaluation starts": (
            f"{ev.num_initial_conditions} held-out {ev.split} starts, seed {ev.starts_seed} "
            f"(test starts: seed {ev.seed}, evaluated once at the end; validation starts, "
            f"on which settings are chosen: seed {ev.validation_seed})"
        ),
        "disturbances": (
            f"sensor noise ζ = {ev.sensor_noise_zeta:g}, transition noise ζ = "
            f"{ev.transition_noise_zeta:g} (uniform, ℓ∞), model mismatch {ev.mass_offset:+g} kg "
            "per link" + _mass_floor_note(cfg)
        ),
        "regularizers": (
            f"α = {lo.alpha:g}; AR/SAR: ε = {lo.epsilon:g}, K = {lo.num_steps}, "
            f"{lo.follower} follower step {lo.step_size:g}, δ⁰ ~ N(0, σ²I) with σ = "
            f"{lo.init_std:g}; Gaussian: the randomized-smoothing consistency term "
            f"||π(x) − π(x + δ)||², δ ~ N(0, σ²I), σ = {lo.init_std:g}; all in {units}"
        ),
    }


def _admm_history(run_dir: Path, cfg: RecipeConfig) -> dict:
    return {
        v: [{"iteration": h["iteration"], "q_bc": h["q_bc"]} for h in hs]
        for v, hs in _histories(run_dir, cfg).items()
        if v != "ppo"  # no ADMM
    }


def training_cost(run_dir: str | os.PathLike, cfg: RecipeConfig | None = None) -> dict:
    """What each method's training took, ``{"teacher": {...}, method: {...}}``.

    ``wall_time_s``: ADMM variants, the sum of their stages in ``timings.json`` (primal TO,
    policy update, primal PL, dual); ``teacher``, the first box-DDP solve that every ADMM
    variant shares (not in their own entries); PPO, its kept batches. ``model_steps``:
    transitions of the task's torch model (DDP rollouts and line-search trials, DAgger
    rollouts), where the run counted them. ``env_steps``: PPO's environment steps.
    """
    run_dir = Path(run_dir)
    cfg = cfg or load_config(run_dir / "config.yaml")
    timings = stage_timings(run_dir)
    out: dict = {}
    initial = run_dir / "checkpoints" / "initial.pt"
    if initial.is_file() and any(v != "ppo" for v in cfg.loss.variants):
        state = _load(initial)
        out["teacher"] = {"wall_time_s": timings.get("first_solve")}
        if "model_steps" in state:
            out["teacher"]["model_steps"] = state["model_steps"]
    for variant in cfg.loss.variants:
        path = run_dir / "checkpoints" / variant / "final.pt"
        if not path.is_file():
            continue
        final = _load(path)
        entry = {k: final[k] for k in ("wall_time_s", "env_steps", "model_steps") if k in final}
        if variant != "ppo" and isinstance(timings.get(variant), dict):
            stages = ("primal_to", "policy", "primal_pl", "dual")
            entry["wall_time_s"] = sum(timings[variant].get(k, 0.0) for k in stages)
        out[variant] = entry
    return out


def _write_run_report(
    cfg: RecipeConfig,
    results: dict,
    hist: dict,
    out_dir: Path,
    training: dict | None = None,
    run_dir: Path | None = None,
) -> dict:
    """``plots/``, ``report.md`` and ``report.json`` of one run's evaluation results
    (``report.json`` last: a seed folder holding it is finished, see :func:`_run_seeds`).

    ``training`` (:func:`training_cost`): its step counts go to both files, the whole of it
    with the wall times to ``training_cost.md`` (so that a resumed run's report stays equal to
    an uninterrupted run's).
    """
    from .evaluation import build_report, make_plots, write_report
    from .evaluation.render import link_videos

    counts = None
    if training:
        counts = {
            m: {k: v for k, v in e.items() if k != "wall_time_s"} for m, e in training.items()
        }
    report = build_report(
        results,
        unstable_factor=cfg.evaluation.unstable_factor,
        admm_history=hist,
        settings=report_settings(cfg),
        training=counts,
    )
    ppo = run_dir / "checkpoints" / "ppo" / "final.pt" if run_dir is not None else None
    make_plots(
        results,
        out_dir / "plots",
        admm_history=hist,
        unstable_factor=cfg.evaluation.unstable_factor,
        joint_index=cfg.evaluation.plot_joint,
        ppo_history=_load(ppo)["history"] if ppo is not None and ppo.is_file() else None,
    )
    if training:  # with the wall times, which a resumed run's report must not depend on
        from .evaluation.report import render_training_cost

        text = render_training_cost(training)
        atomic_write(out_dir / "training_cost.md", lambda q: q.write_text(text))
    write_report(report, out_dir)
    link_videos(out_dir)  # keep the links to `veronica render` GIFs
    return report


def _write_seed_report(cfg: RecipeConfig, out_dir: Path, seed_dirs: dict) -> dict:
    """The report across seeds from each seed's ``report.json`` (``{seed: folder}``)."""
    from .evaluation import aggregate_seed_reports, write_seed_report
    from .evaluation.render import link_videos

    reports = {s: json.loads((d / "report.json").read_text()) for s, d in seed_dirs.items()}
    aggregate = aggregate_seed_reports(reports)
    aggregate["settings"] = report_settings(cfg)
    write_seed_report(aggregate, out_dir)
    link_videos(out_dir)
    return aggregate


def report_run(run_dir: str | os.PathLike, *, rebuild_seeds: bool = True) -> dict:
    """(Re-)write ``report.md``, ``report.json`` and ``plots/`` from ``evaluation.pt``.

    For a multi-seed run, the report across seeds; ``rebuild_seeds=False`` reads the seeds'
    ``report.json`` as they are instead of rewriting them first.
    """
    run_dir = Path(run_dir)
    cfg_path = run_dir / "config.yaml"
    if not cfg_path.is_file():
        raise FileNotFoundError(f"{str(run_dir)!r} is not a run folder (no config.yaml)")
    cfg = load_config(cfg_path)
    if cfg.seeds:
        if rebuild_seeds:
            for s in cfg.seeds:
                report_run(_seed_dir(run_dir, s))
        return _write_seed_report(cfg, run_dir, {s: _seed_dir(run_dir, s) for s in cfg.seeds})
    ev_path = run_dir / "evaluation.pt"
    if not ev_path.is_file():
        raise FileNotFoundError(f"{str(ev_path)!r} is missing; run `veronica evaluate` first")
    hist, training = _admm_history(run_dir, cfg), training_cost(run_dir, cfg)
    return _write_run_report(cfg, _load(ev_path), hist, run_dir, training, run_dir)


def _seed_config(cfg: RecipeConfig, seed: int) -> RecipeConfig:
    one = copy.deepcopy(cfg)
    object.__setattr__(one, "seed", int(seed))
    object.__setattr__(one, "seeds", ())
    return one


def _seed_dir(run_dir: Path, seed: int) -> Path:
    return run_dir / f"seed{seed}"


def _run_seeds(
    cfg: RecipeConfig, run_dir: Path, resume: bool, progress: bool, share_from=()
) -> dict:
    """One full run per seed in ``RUN/seed<k>/``, then the report across seeds."""
    share_from = [Path(d) for d in share_from]
    for seed in cfg.seeds:
        sub = _seed_dir(run_dir, seed)
        if resume and (sub / "report.json").is_file():  # written last: this seed is finished
            _log(f"seed {seed}: finished earlier ({sub})")
            continue
        _log(f"seed {seed}: {sub}")
        again = resume and (sub / "config.yaml").is_file()
        run_recipe(
            _seed_config(cfg, seed),
            run_dir=sub,
            resume=again,
            progress=progress,
            share_from=[_seed_dir(d, seed) for d in share_from],
        )
    report = report_run(run_dir, rebuild_seeds=False)
    _log(f"done: {run_dir / 'report.md'}")
    return report


def run_recipe(
    recipe_or_path: str | os.PathLike | dict | RecipeConfig,
    *,
    run_dir: str | os.PathLike | None = None,
    resume: bool = False,
    overrides: Iterable[str] = (),
    progress: bool | None = None,
    share_from: Iterable[str | os.PathLike] = (),
) -> dict:
    """Train every variant of a recipe, evaluate them and write the report (Algorithm 2).

    Args:
        recipe_or_path: YAML path, dict or :class:`RecipeConfig`.
        run_dir: run folder (default ``runs/<recipe or task name>-<YYYYmmdd-HHMMSS>``; with
            ``resume`` and no folder, the latest such folder).
        resume: continue the interrupted run in ``run_dir`` (its ``config.yaml`` must match).
        overrides: ``section.key=value`` strings applied to the recipe.
        progress: progress bars (default: ``learner.progress``).
        share_from: earlier run folders (of the same seeds' layout) whose finished first
            teacher solve, TO baseline and variant chains this run reuses where they were
            computed under the same settings (:func:`adopt_stages`; ``veronica sweep``).

    Returns:
        The report dict (also written to ``report.json``).
    """
    cfg = load_config(recipe_or_path, overrides)
    if run_dir is None:
        stem = (
            Path(recipe_or_path).stem
            if isinstance(recipe_or_path, (str, os.PathLike))
            else cfg.task.name
        )
        run_dir = _default_run_dir(stem, resume)
    run_dir = Path(run_dir)
    task = _make_task(cfg)  # fail early on an unknown task before touching the folder
    resolve_device(cfg.device)  # and on a GPU that is not there
    from .collectors import model_mismatch_masses

    model_mismatch_masses(task, cfg.evaluation)  # and on links the mismatch leaves massless
    if cfg.learner.logger == "tensorboard":
        import importlib.util

        if importlib.util.find_spec("tensorboard") is None:
            raise ValueError(
                "learner.logger='tensorboard' needs the tensorboard package "
                "(pip install tensorboard); use learner.logger=csv otherwise"
            )
    # one process per run folder (a missing folder to resume: _prepare_run_dir says so)
    lock = run_folder_lock(run_dir) if run_dir.is_dir() or not resume else contextlib.nullcontext()
    with lock:
        cfg = _prepare_run_dir(cfg, run_dir, resume)
        removed = clean_orphan_temp_files(run_dir)  # under the lock: no other run writes
        if removed:
            names = ", ".join(str(p.relative_to(run_dir)) for p in removed[:3])
            more = f" and {len(removed) - 3} more" if len(removed) > 3 else ""
            _log(f"removed what an interrupted run left half-written: {names}{more}")
        return _train(cfg, task, run_dir, resume, progress, share_from)


def _train(cfg: RecipeConfig, task, run_dir: Path, resume: bool, progress, share_from) -> dict:
    """:func:`run_recipe` in a prepared run folder whose lock this process holds."""
    progress = cfg.learner.progress if progress is None else progress
    if cfg.seeds:
        return _run_seeds(cfg, run_dir, resume, progress, share_from)
    adopt_stages(cfg, run_dir, share_from)
    seed_everything(cfg.seed)
    task.dynamics.to(resolve_device(cfg.device))  # teacher, policy update, PL update
    steps = _ModelSteps(task)
    admm = [v for v in cfg.loss.variants if v != "ppo"]
    shared = _initial_stage(cfg, task, run_dir, steps) if admm else None
    histories = {}
    for variant in cfg.loss.variants:
        if variant == "ppo":
            _log(f"ppo: {cfg.ppo.frames} env-step budget in TorchTaskEnv")
            started = time.perf_counter()
            done = (run_dir / "checkpoints" / "ppo" / "final.pt").is_file()
            histories[variant] = _run_ppo(cfg, task, run_dir, progress)["history"]
            if not done:
                _record_time(run_dir, started, "ppo")
        else:
            _log(f"variant {variant}: ADMM chain")
            out = _run_variant(cfg, task, run_dir, variant, shared, progress, steps)
            histories[variant] = out["history"]
        _write_metrics(run_dir, histories)
    ev_path = run_dir / "evaluation.pt"
    if not ev_path.is_file():
        evaluate_run(run_dir, progress=progress)
    else:  # from an earlier attempt: computed under the settings config.yaml now gives?
        recorded = _load(ev_path).get("settings")
        check_settings(ev_path, recorded, _fingerprints(cfg)["evaluation"], stage="evaluation")
    report = report_run(run_dir)
    _log(f"done: {run_dir / 'report.md'}")
    return report
