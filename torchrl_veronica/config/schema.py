"""The recipe schema: one dataclass per section of a recipe (paper Section 4, Appendix C).

Each section's ``Attributes:`` documents its keys (``docs/recipe_reference.md`` is generated
from them); a :class:`RecipeConfig` built by hand is validated as :func:`load_config` validates
a loaded one (:mod:`.validation`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from .validation import validate_recipe
from .vocabulary import CONDITIONS

__all__ = [
    "AdmmConfig",
    "EvaluationConfig",
    "LearnerConfig",
    "LossConfig",
    "PolicyConfig",
    "PpoConfig",
    "RecipeConfig",
    "TaskConfig",
    "TeacherConfig",
]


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
        relabel_starts: where those rollouts start: ``"training"`` (the training initial
            conditions) or ``"fresh"`` (as many new starts of the task's distribution, drawn
            anew every ADMM iteration with their own seed, the same for every variant: the
            policy fails between its training starts, and the expert then labels the states
            it fails at; beyond the paper). ``"fresh"`` needs ``relabel_warm_start`` ``"task"``
            or ``"policy"`` (a fresh start has no demonstration).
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
    relabel_starts: str = "training"
    select: str = "q_bc"
    validation_starts: int = 256
    validation_env: str = "model"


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
        feedback_noise: σ of the DDP-feedback augmentation (beyond the paper;
            :class:`~torchrl_veronica.data.FeedbackNoise`): a share of every minibatch gets its
            joint positions and velocities perturbed by σ × the demonstrations' std and the
            label ``u + K δ`` of the expert's local feedback gains; 0 (default) turns it off.
        feedback_fraction: that share of each minibatch (the rest stay clean demonstrations).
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
    feedback_noise: float = 0.0
    feedback_fraction: float = 0.5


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
        validate_recipe(self)
