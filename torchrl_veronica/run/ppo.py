"""The PPO baseline of a run (``ppo`` in ``loss.variants``): trained by interaction in
``TorchTaskEnv`` (:class:`~torchrl_veronica.training.PPOTrainer`), no demonstrations, no
ADMM; resumable batch by batch."""

from __future__ import annotations

import dataclasses

from .._utils import atomic_torch_save, check_settings, derive_seed, load_checkpoint
from ..config import PPO, RecipeConfig
from .builders import make_logger
from .folder import RunFolder, log, variant_stage
from .settings import fingerprints

__all__ = ["run_ppo"]


def run_ppo(cfg: RecipeConfig, task, run_dir, progress: bool) -> dict:
    """The PPO baseline's ``final.pt`` contents (read back when it finished earlier)."""
    from ..training import PPOTrainer

    folder = RunFolder(run_dir)
    final_path = folder.final(PPO)
    settings = fingerprints(cfg)[variant_stage(PPO)]
    if final_path.is_file():
        final = load_checkpoint(final_path)
        check_settings(final_path, final.get("settings"), settings, stage=f"variant {PPO}")
        return final
    trainer = PPOTrainer(
        task,
        **dataclasses.asdict(cfg.ppo),
        kind=cfg.policy.kind,
        hidden=tuple(cfg.policy.hidden),
        activation=cfg.policy.activation,
        seed=derive_seed(cfg.seed, PPO),
        checkpoint_path=folder.variant_dir(PPO) / "trainer.pt",
        logger=make_logger(cfg, run_dir, PPO),
        progress=progress,
        settings=settings,
    )
    out = trainer.fit()
    final = {
        "policy": out["policy"],
        "history": [{"variant": PPO, **h} for h in out["history"]],
        "env_steps": out["env_steps"],
        "model_steps": out["env_steps"],  # one torch-model transition per env step
        "wall_time_s": out["wall_time_s"],  # of the kept batches (a killed batch is redone)
        "settings": settings,
    }
    log(
        f"ppo: {out['env_steps']} env steps in {out['wall_time_s']:.0f} s, last batch's mean "
        f"episode cost {final['history'][-1]['episode_cost']:.4g}"
    )
    atomic_torch_save(final, final_path)
    return final
