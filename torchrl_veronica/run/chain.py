"""One variant's ADMM chain (paper Algorithm 2), one method per stage, resumable stage by stage.

An iteration ``p`` runs the policy update (eq. admm_pl, :class:`PolicyLearner`), the primal PL
update (eq. xr_update_main), the dual update (eq. dual_updates), then the primal TO update of
iteration ``p + 1`` (eq. admm_to, warm-started); iteration 1 starts from the run's shared first
solve. After each stage ``checkpoints/<variant>/chain.pt`` records it (:class:`ChainStage`);
when the chain stops (:mod:`.selection`) ``final.pt`` holds the kept policy, the history and
every iteration's policy. Every stage re-seeds torch's RNG from ``(seed, variant, iteration,
stage)``, so a resumed chain ends as an uninterrupted one.
"""

from __future__ import annotations

import copy

import torch

from .._utils import (
    atomic_torch_save,
    check_free_space,
    check_settings,
    derive_seed,
    load_checkpoint,
    payload_bytes,
)
from ..collectors import rollout_summary, validation_starts
from ..config import RecipeConfig
from ..keys import ACTION
from ..training import DIAGNOSTICS, PolicyLearner
from .builders import (
    ModelSteps,
    add_steps,
    bc_rmse_per_action,
    build_policy,
    converged_demonstrations,
    make_buffer,
    make_logger,
    make_loss,
    q_bc,
    sample_bytes,
    variant_teacher,
    with_feedback_noise,
)
from .folder import ChainStage, RunFolder, clock, log, record_time, variant_stage
from .selection import SCORED_KEYS, SELECT_SCORE, chain_stopped, chain_stops
from .settings import fingerprints

__all__ = ["ADMMChain", "run_variant"]


def run_variant(
    cfg: RecipeConfig,
    task,
    run_dir,
    variant: str,
    shared: dict,
    progress: bool,
    steps: ModelSteps | None = None,
) -> dict:
    """One ADMM chain (Algorithm 2) for ``variant``: its ``final.pt`` contents (read back when
    the chain finished earlier, else trained from ``shared``, the first solve's state)."""
    folder = RunFolder(run_dir)
    settings, stage = fingerprints(cfg).get(variant_stage(variant)), f"variant {variant}"
    final_path = folder.final(variant)
    if final_path.is_file():
        final = load_checkpoint(final_path)
        check_settings(final_path, final.get("settings"), settings, stage=stage)
        return final
    return ADMMChain(cfg, task, folder, variant, shared, progress, steps, settings).run()


class ADMMChain:
    """The ADMM chain of one variant in a run folder, from its ``chain.pt`` or from the shared
    first solve; :meth:`run` trains it to the end and returns what ``final.pt`` holds."""

    def __init__(
        self,
        cfg: RecipeConfig,
        task,
        folder: RunFolder,
        variant: str,
        shared: dict,
        progress: bool,
        steps: ModelSteps | None,
        settings: dict | None,
    ) -> None:
        self.cfg, self.task, self.folder, self.variant = cfg, task, folder, variant
        self.steps, self.settings = steps, settings
        self.chain_path = folder.chain(variant)
        vdir = folder.variant_dir(variant)
        policy = build_policy(cfg, task, shared.get("normalization"))
        loss = make_loss(cfg, policy, variant)
        teacher = variant_teacher(cfg, task, policy)  # its PL update minimizes the same BC loss
        teacher.reset(shared["initial"])
        if self.chain_path.is_file():
            chain = load_checkpoint(self.chain_path)
            check_settings(
                self.chain_path, chain.get("settings"), settings, stage=f"variant {variant}"
            )
            chain["settings"] = settings
            policy.load_state_dict(chain["policy"])
            teacher.load_state_dict(chain["teacher"])
        else:
            teacher.load_state_dict(shared["teacher"])
            chain = {
                "iteration": 1,
                "stage": ChainStage.TO_DONE.value,  # the shared first primal TO update is done
                "history": [],
                "best": None,
                "since_best": 0,
                "settings": settings,
            }
        self.policy, self.teacher, self.chain = policy, teacher, chain
        self.learner = PolicyLearner(
            policy,
            loss,
            epochs=cfg.learner.epochs,
            lr=cfg.learner.lr,
            weight_decay=cfg.learner.weight_decay,
            grad_clip=cfg.learner.grad_clip,
            averaging_fraction=cfg.learner.averaging_fraction,
            logger=make_logger(cfg, folder.root, variant),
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
            need += relabeled * sample_bytes(task) * cfg.admm.max_iterations
        check_free_space(vdir.parent, need, f"the checkpoints of variant {variant!r}")
        if steps is not None:
            steps.lap()  # count the chain's own model steps from here
        self.validation = (
            validation_starts(task, cfg.admm.validation_starts, cfg.seed)
            if cfg.admm.select == "validation"
            else None
        )

    def run(self) -> dict:
        """Every stage left, in order, each saved to ``chain.pt``; returns ``final.pt``'s dict."""
        step = {
            ChainStage.DUAL_DONE: self.primal_to_update,
            ChainStage.TO_DONE: self.policy_update,
            ChainStage.POLICY_DONE: self.primal_pl_update,
            ChainStage.PL_DONE: self.dual_update,
        }
        while True:
            final = step[ChainStage(self.chain["stage"])](self.chain["iteration"], clock())
            if final is not None:
                return final

    def save(self, stage: ChainStage, started: float | None = None, **extra) -> None:
        """Record ``stage`` as finished in ``chain.pt`` (and its wall time since ``started``)."""
        chain = self.chain
        add_steps(chain, self.steps)
        if started is not None:  # wall seconds of the stage just finished
            iteration = str(chain["iteration"])
            record_time(self.folder.root, started, self.variant, iteration, stage.timing)
        chain.update(stage=stage.value, **extra)
        chain["policy"] = self.policy.state_dict()
        chain["teacher"] = self.teacher.state_dict()
        atomic_torch_save(chain, self.chain_path)

    def primal_to_update(self, p: int, started: float) -> None:
        """The warm-started primal TO update of iteration ``p`` (eq. admm_to)."""
        torch.manual_seed(derive_seed(self.cfg.seed, self.variant, p, "primal_to"))
        self.teacher.primal_to_update()
        self.save(ChainStage.TO_DONE, started)

    def policy_update(self, p: int, started: float) -> None:
        """The policy update (eq. admm_pl) on the teacher's demonstrations (and DAgger's
        relabelled states), scored by Q_BC (and the validation rollouts); then DAgger."""
        cfg, task, chain, policy = self.cfg, self.task, self.chain, self.policy
        demos, dropped = converged_demonstrations(cfg, self.teacher)
        extra = chain.get("relabeled")
        train = demos if extra is None else torch.cat([demos, extra], 0)
        train, transform = with_feedback_noise(cfg, task, train)  # learner.feedback_noise
        buffer = make_buffer(cfg, train, task.dtype, transform)
        epochs = self.learner.fit(buffer, tag=f"iteration{p}")
        chain["pending"] = {
            "q_bc": q_bc(policy, demos),
            "bc_rmse_per_action": bc_rmse_per_action(policy, demos),
            "train_loss": epochs[-1]["loss"],
            "unconverged": dropped,
            "demonstrations": int(train.batch_size[0]),
            **{k: v for k, v in epochs[-1].items() if k in DIAGNOSTICS},
        }
        if self.validation is not None:
            where = cfg.admm.validation_env
            summary = rollout_summary(task, policy, self.validation, where=where)
            chain["pending"].update({f"validation_{k}": v for k, v in summary.items()})
            if where != "model":  # the model's view beside it: the gap the choice sees
                summary = rollout_summary(task, policy, self.validation, where="model")
                chain["pending"].update({f"model_validation_{k}": v for k, v in summary.items()})
        del buffer
        if cfg.admm.relabel_states and p < cfg.admm.max_iterations:
            chain["relabeled"], stats = self.relabel(p, extra, demos.get("state"))
            chain["pending"].update({f"relabel_{k}": v for k, v in stats.items()})
        self.save(ChainStage.POLICY_DONE, started)

    def primal_pl_update(self, p: int, started: float) -> None:
        """The primal PL update (eq. xr_update_main), skipped in the chain's last iteration."""
        chain = self.chain
        if chain_stops(self.cfg, chain, {"iteration": p, **chain["pending"]}):
            # The last iteration: X^PL, U^PL and the duals would only feed a primal TO
            # update that never comes, so the PL and dual updates are skipped.
            chain["pending"]["primal_pl_skipped"] = True
        else:
            torch.manual_seed(derive_seed(self.cfg.seed, self.variant, p, "primal_pl"))
            pl = self.teacher.primal_pl_update(self.policy)
            chain["pending"]["q_bc_pl"] = float(pl["q_bc"]) if isinstance(pl, dict) else None
            if isinstance(pl, dict):
                chain["pending"]["pl_iterations"] = int(pl["iterations"])
        # (a skipped PL update records no time: timings.json lists the stages that ran)
        self.save(
            ChainStage.PL_DONE, None if chain["pending"].get("primal_pl_skipped") else started
        )

    def dual_update(self, p: int, started: float) -> dict | None:
        """The dual update (eq. dual_updates) and the iteration's record; the chain's
        ``final.pt`` dict when it stops after ``p``, else ``None``."""
        cfg, chain, variant = self.cfg, self.chain, self.variant
        res = {}
        if not chain["pending"].get("primal_pl_skipped"):
            self.teacher.dual_update()
            res = self.teacher.residuals()
        record = {
            "variant": variant,
            "iteration": p,
            **chain.pop("pending"),
            **{f"residual_{k}": float(v) for k, v in res.items()},
        }
        chain["history"].append(record)
        best = chain["best"]
        score = SELECT_SCORE[cfg.admm.select]
        snapshot = copy.deepcopy(self.policy.state_dict())  # one copy, shared by both entries
        chain.setdefault("iteration_policies", {})[p] = snapshot
        if best is None or score(record) < score(best):
            chain["best"] = {
                **{k: record[k] for k in SCORED_KEYS if k in record},
                "policy": snapshot,
            }
            chain["since_best"] = 0
        else:
            chain["since_best"] += 1
        log(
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
            record_time(self.folder.root, started, variant, str(p), ChainStage.DUAL_DONE.timing)
        if chain_stopped(cfg, chain, p):
            add_steps(chain, self.steps)
            final = {
                "policy": chain["best"]["policy"],
                "best_iteration": chain["best"]["iteration"],
                "history": chain["history"],
                "iteration_policies": chain["iteration_policies"],
                **({"model_steps": chain["model_steps"]} if "model_steps" in chain else {}),
                "settings": self.settings,
            }
            atomic_torch_save(final, self.folder.final(variant))
            return final
        self.save(ChainStage.DUAL_DONE, iteration=p + 1)
        return None

    def relabel(self, p: int, extra, demo_states):
        """DAgger stage: relabel policy-visited states with box-DDP; returns the grown extra set
        (``demo_states [N, T, nx]``: the ADMM demonstrations' states, for the covariate shift)."""
        from ..teacher import make_solver
        from ..training import DaggerRelabeler, relabel_initial_conditions

        cfg, task, teacher, variant = self.cfg, self.task, self.teacher, self.variant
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
        fresh = cfg.admm.relabel_starts == "fresh"
        # fresh starts: one draw per ADMM iteration, the same for every variant
        starts_gen = torch.Generator().manual_seed(derive_seed(cfg.seed, p, "relabel_starts"))
        initial = relabel_initial_conditions(
            task, teacher.initial, cfg.admm.relabel_starts, starts_gen
        )
        new, stats = relabeler.relabel(
            self.policy,
            initial,
            demo_states=demo_states.reshape(-1, task.state_dim),
            # U^PL, one row per start (fresh starts have none: validation allows no warm start
            # that needs it)
            demo_actions=None if fresh else teacher.demonstrations().get(ACTION),
            generator=gen,
            first_trajectory_id=first_id,
        )
        log(
            f"{variant}: DAgger relabeled {int(stats['relabeled'])} visited states "
            f"(covariate shift median {stats['shift_median']:.3g} std units; "
            f"{int(stats['diverged_visited'])} visited states diverged)"
        )
        if new.batch_size[0] == 0:
            return extra, stats
        return (new if extra is None else torch.cat([extra, new], 0)), stats
