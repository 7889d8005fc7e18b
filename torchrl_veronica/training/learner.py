"""One ADMM policy update (paper eq. admm_pl / minmax-pl, Appendix C).

:class:`PolicyLearner` minimises ``Q_BC + α R`` (the sum of the loss module's ``loss_*`` entries)
over a :class:`~torchrl_veronica.data.DemonstrationBuffer` with AdamW on the policy weights; the
inner maximisation over δ (the follower, SGD or Adam) lives inside the loss module. Gradient-norm
clipping is optional, the weights are averaged over the last quarter of the epochs
(``torch.optim.swa_utils.AveragedModel``), per-epoch metrics go to a TorchRL logger, and an atomic
checkpoint is written after every epoch so that a killed run resumes from the last finished epoch.

Determinism: the RNGs are re-seeded at the start of every epoch from ``(seed, tag, epoch)``, so an
epoch replayed after a crash draws exactly the same minibatches and perturbations as the original.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import torch
from torch.optim.swa_utils import AveragedModel
from tqdm.auto import tqdm

from .._utils import atomic_torch_save, check_finite, check_settings, derive_seed, load_checkpoint

__all__ = [
    "DIAGNOSTICS",
    "KILL_AFTER_BATCHES_ENV",
    "PolicyLearner",
    "check_training_settings",
]

#: Testing hook: when set to ``k``, the process SIGKILLs itself after ``k`` optimisation steps.
KILL_AFTER_BATCHES_ENV = "VERONICA_KILL_AFTER_BATCHES"

_BATCHES_THIS_PROCESS = 0

#: Detached loss diagnostics averaged per epoch next to the ``loss_*`` terms (r_adv, ‖δᴷ‖).
DIAGNOSTICS = ("r_adv", "delta_norm", "lipschitz")


def check_training_settings(
    epochs, lr, weight_decay, grad_clip, averaging_fraction
) -> tuple[int, int]:
    """Validate the AdamW / averaging settings of a policy update; return ``(epochs, number of
    averaged final epochs)`` (``averaging_fraction`` of the epochs, at least one unless 0)."""
    if int(epochs) < 1:
        raise ValueError(f"epochs must be >= 1, got {epochs!r}")
    if not lr > 0:
        raise ValueError(f"lr must be > 0, got {lr!r}")
    if weight_decay < 0:
        raise ValueError(f"weight_decay must be >= 0, got {weight_decay!r}")
    if grad_clip is not None and not grad_clip > 0:
        raise ValueError(f"grad_clip must be None or > 0, got {grad_clip!r}")
    if not 0.0 <= averaging_fraction <= 1.0:
        raise ValueError(f"averaging_fraction must be in [0, 1], got {averaging_fraction!r}")
    epochs = int(epochs)
    return epochs, (max(1, round(epochs * averaging_fraction)) if averaging_fraction > 0 else 0)


def maybe_kill() -> None:
    global _BATCHES_THIS_PROCESS
    _BATCHES_THIS_PROCESS += 1
    limit = os.environ.get(KILL_AFTER_BATCHES_ENV)
    if limit is not None and _BATCHES_THIS_PROCESS >= int(limit):
        os.kill(os.getpid(), signal.SIGKILL)


class PolicyLearner:
    """Train a policy on demonstrations for a fixed number of epochs (one ADMM policy update).

    Args:
        policy: ``TensorDictModule`` (``"observation"`` → ``"action"``) being trained.
        loss_module: a TorchRL ``LossModule`` over ``policy``; its ``loss_*`` outputs are summed.
        epochs: number of passes over the buffer.
        lr, weight_decay: AdamW settings.
        grad_clip: max gradient norm, or ``None`` for no clipping.
        averaging_fraction: fraction of final epochs whose weights are averaged (0 disables).
        logger: a ``torchrl.record.loggers.Logger`` (e.g. ``CSVLogger``) or ``None``.
        checkpoint_path: file rewritten atomically after every epoch (``None``: no checkpoints).
        progress: show a tqdm progress bar over epochs.
        seed: base seed for the per-epoch RNG streams.
        settings: what the update depends on, recorded in the checkpoint; resuming from a
            checkpoint that recorded others raises ``StaleCheckpointError``.

    Examples:
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl_veronica.objectives import BehaviorCloningLoss
        >>> policy = TensorDictModule(torch.nn.Linear(3, 1), ["observation"], ["action"])
        >>> learner = PolicyLearner(policy, BehaviorCloningLoss(policy), epochs=2)
    """

    def __init__(
        self,
        policy: torch.nn.Module,
        loss_module: torch.nn.Module,
        *,
        epochs: int = 300,
        lr: float = 1e-3,
        weight_decay: float = 1e-2,
        grad_clip: float | None = None,
        averaging_fraction: float = 0.25,
        logger=None,
        checkpoint_path: str | os.PathLike | None = None,
        progress: bool = False,
        seed: int = 0,
        settings: dict | None = None,
    ) -> None:
        self.epochs, self.num_averaged_epochs = check_training_settings(
            epochs, lr, weight_decay, grad_clip, averaging_fraction
        )
        self.policy = policy
        self.loss_module = loss_module
        self.lr = float(lr)
        self.weight_decay = float(weight_decay)
        self.grad_clip = grad_clip
        self.logger = logger
        self.checkpoint_path = Path(checkpoint_path) if checkpoint_path is not None else None
        self.progress = progress
        self.seed = int(seed)
        self.settings = settings
        self._params = self._trainable_parameters()

    def _trainable_parameters(self) -> list[torch.nn.Parameter]:
        """Parameters of the loss (policy and any regularizer parameters), checked to be shared."""
        params, seen = [], set()
        for p in list(self.loss_module.parameters()) + list(self.policy.parameters()):
            if p.requires_grad and id(p) not in seen:
                seen.add(id(p))
                params.append(p)
        loss_ptrs = {p.data_ptr() for p in self.loss_module.parameters()}
        missing = [p for p in self.policy.parameters() if p.data_ptr() not in loss_ptrs]
        if missing and len(loss_ptrs) > 0:
            raise ValueError(
                "loss_module must be built on `policy` (its parameters must share the policy's "
                "storage); got a loss whose parameters are copies"
            )
        return params

    def _new_state(self):
        optimizer = torch.optim.AdamW(self._params, lr=self.lr, weight_decay=self.weight_decay)
        averaged = AveragedModel(self.policy) if self.num_averaged_epochs else None
        return optimizer, averaged

    def _epoch_seed(self, tag: str, epoch: int) -> int:
        return derive_seed(self.seed, "learner", tag, epoch)

    def _save(self, tag, epoch_done, optimizer, averaged, history, done=False) -> None:
        if self.checkpoint_path is None:
            return
        atomic_torch_save(
            {
                "tag": tag,
                "epochs_done": epoch_done,
                "done": done,
                "policy": self.policy.state_dict(),
                "loss_module": self.loss_module.state_dict(),
                "optimizer": optimizer.state_dict(),
                "averaged": averaged.state_dict() if averaged is not None else None,
                "history": history,
                "rng": torch.get_rng_state(),
                "settings": self.settings,
            },
            self.checkpoint_path,
        )

    def _load(self, tag: str):
        if self.checkpoint_path is None or not self.checkpoint_path.is_file():
            return None
        ckpt = load_checkpoint(self.checkpoint_path)
        if ckpt.get("tag") != tag:
            return None
        check_settings(
            self.checkpoint_path, ckpt.get("settings"), self.settings, stage=f"update {tag}"
        )
        return ckpt

    def fit(self, buffer, *, tag: str = "update") -> list[dict[str, float]]:
        """Run (or resume) the update named ``tag``; return the per-epoch metrics.

        A checkpoint with the same ``tag`` at ``checkpoint_path`` is resumed from its last finished
        epoch (or returned as is if that update already finished).
        """
        optimizer, averaged = self._new_state()
        history: list[dict[str, float]] = []
        start = 0
        ckpt = self._load(tag)
        if ckpt is not None:
            self.policy.load_state_dict(ckpt["policy"])
            self.loss_module.load_state_dict(ckpt["loss_module"])
            optimizer.load_state_dict(ckpt["optimizer"])
            if averaged is not None and ckpt["averaged"] is not None:
                averaged.load_state_dict(ckpt["averaged"])
            history = list(ckpt["history"])
            start = int(ckpt["epochs_done"])
            if ckpt["done"]:
                return history
        bar = tqdm(
            range(start, self.epochs),
            desc=f"policy update {tag}",
            initial=start,
            total=self.epochs,
            disable=not self.progress,
            leave=False,
        )
        self.loss_module.train()
        for epoch in bar:
            history.append(self._run_epoch(buffer, optimizer, tag, epoch))
            if averaged is not None and epoch >= self.epochs - self.num_averaged_epochs:
                averaged.update_parameters(self.policy)
            bar.set_postfix(loss=f"{history[-1]['loss']:.3e}")
            if self.logger is not None:
                for k, v in history[-1].items():
                    self.logger.log_scalar(f"{tag}/{k}", v, step=epoch)
            last = epoch == self.epochs - 1
            if last and averaged is not None:
                with torch.no_grad():
                    for p, q in zip(
                        self.policy.parameters(), averaged.module.parameters(), strict=True
                    ):
                        p.copy_(q)
            self._save(tag, epoch + 1, optimizer, averaged, history, done=last)
        bar.close()
        return history

    def _run_epoch(self, buffer, optimizer, tag: str, epoch: int) -> dict[str, float]:
        seed = self._epoch_seed(tag, epoch)
        torch.manual_seed(seed)
        generator = torch.Generator().manual_seed(seed)
        sums: dict[str, float] = {}
        n = 0
        device = self._params[0].device
        for batch in buffer.epoch(generator=generator):
            if batch.device != device:  # a disk (CPU) buffer for a GPU policy
                batch = batch.to(device)
            out = self.loss_module(batch)
            keys = [k for k in out.keys() if isinstance(k, str) and k.startswith("loss_")]
            if not keys:
                raise KeyError("loss_module output has no 'loss_*' entry")
            loss = sum(out[k] for k in keys)
            check_finite(f"loss at epoch {epoch}", loss.detach())
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if self.grad_clip is not None:
                gn = torch.nn.utils.clip_grad_norm_(self._params, self.grad_clip)
            else:
                gn = torch.nn.utils.get_total_norm(
                    [p.grad for p in self._params if p.grad is not None]
                )
            optimizer.step()
            for k in (*keys, *(d for d in DIAGNOSTICS if d in out.keys())):
                sums[k] = sums.get(k, 0.0) + float(out[k].detach())
            sums["loss"] = sums.get("loss", 0.0) + float(loss.detach())
            sums["grad_norm"] = sums.get("grad_norm", 0.0) + float(gn)
            n += 1
            maybe_kill()
        if n == 0:
            raise ValueError("buffer yielded no minibatch; is it empty?")
        return {k: v / n for k, v in sums.items()}
