"""The PPO baseline's trainer: TorchRL's ``Collector``, ``GAE`` and ``ClipPPOLoss`` on the task's
``TorchTaskEnv``, resumable batch by batch (the package docstring tells the whole recipe)."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import nn
from torchrl.envs import TransformedEnv

from ..._utils import atomic_torch_save, check_finite, check_settings, derive_seed, load_checkpoint
from ...keys import (
    ACTION,
    DONE,
    OBSERVATION,
    REWARD,
    STEP_COUNT,
)
from ..learner import maybe_kill
from .networks import TimeAwareValue, make_ppo_policy
from .reward import TerminalCostReward

__all__ = ["PPOTrainer"]


def _check(name: str, ok: bool, rule: str, value) -> None:
    if not ok:
        raise ValueError(f"ppo.{name} {rule}, got {value!r}")


class PPOTrainer:
    """Clipped PPO (Schulman et al. 2017) of a policy of the recipe's size on ``task``.

    Args:
        task: the task (its ``TorchTaskEnv`` is the training environment).
        frames: environment-step budget; ``frames // frames_per_batch`` batches are run.
        num_envs: environments stepped together (the env's batch size).
        frames_per_batch: frames per batch, a multiple of ``num_envs × task.horizon`` (every
            batch holds whole episodes); ``None``: ``num_envs × task.horizon``.
        minibatch_size, epochs: Adam steps per batch: ``epochs × frames_per_batch /
            minibatch_size`` over shuffled minibatches.
        lr, max_grad_norm: Adam learning rate and gradient-norm clip.
        clip_epsilon, entropy_coef, critic_coef, loss_critic_type: ``ClipPPOLoss`` settings
            (advantages normalized per minibatch).
        gamma, gae_lambda: ``GAE`` discount and λ.
        init_std: initial pre-tanh standard deviation of the actor (state independent).
        reward_scale: reward multiplier (``None``: 1 / std of the first batch's discounted
            returns-to-go).
        terminal_cost, divergence_cost, divergence_bound: see :class:`TerminalCostReward`.
        normalize_observations: standardize inputs with running statistics (else identity).
        kind, hidden, activation: the network (``make_policy``); the critic is an MLP of the
            same hidden sizes on the same standardized input plus ``t / T``.
        seed: base seed of every RNG stream.
        checkpoint_path: trainer state, rewritten atomically after every batch (``None``: none).
        settings: recorded in the checkpoint; resuming from one that recorded others raises
            ``StaleCheckpointError``.
        logger: a TorchRL logger (per-batch scalars) or ``None``.
        progress: print one line every ~10 % of the batches.
    """

    def __init__(
        self,
        task,
        *,
        frames: int,
        num_envs: int = 64,
        frames_per_batch: int | None = None,
        minibatch_size: int = 512,
        epochs: int = 10,
        lr: float = 3e-4,
        max_grad_norm: float = 0.5,
        clip_epsilon: float = 0.2,
        entropy_coef: float = 0.0,
        critic_coef: float = 0.5,
        loss_critic_type: str = "l2",
        gamma: float = 0.99,
        gae_lambda: float = 0.95,
        init_std: float = 0.05,
        reward_scale: float | None = None,
        terminal_cost: bool = True,
        divergence_cost: float = 1e7,
        divergence_bound: float = 1e3,
        normalize_observations: bool = True,
        kind: str = "mlp",
        hidden=(64, 64),
        activation: str = "tanh",
        seed: int = 0,
        checkpoint_path: str | os.PathLike | None = None,
        logger=None,
        progress: bool = False,
        settings: dict | None = None,
    ) -> None:
        episode = int(num_envs) * task.horizon
        fpb = episode if frames_per_batch is None else int(frames_per_batch)
        _check("num_envs", int(num_envs) >= 1, "must be >= 1", num_envs)
        if fpb < episode or fpb % episode:
            raise ValueError(
                f"ppo.frames_per_batch must be a multiple of num_envs x horizon = "
                f"{num_envs} x {task.horizon} = {episode} (whole episodes per batch), got {fpb}"
            )
        if int(frames) < fpb:
            raise ValueError(f"ppo.frames must be >= frames_per_batch = {fpb}, got {frames!r}")
        _check("minibatch_size", 1 <= int(minibatch_size) <= fpb,
               f"must be in [1, frames_per_batch = {fpb}]", minibatch_size)  # fmt: skip
        _check("epochs", int(epochs) >= 1, "must be >= 1", epochs)
        for name, v in (("lr", lr), ("max_grad_norm", max_grad_norm), ("init_std", init_std)):
            _check(name, v > 0, "must be > 0", v)
        _check("clip_epsilon", 0 < clip_epsilon < 1, "must be in (0, 1)", clip_epsilon)
        _check("gamma", 0 < gamma <= 1, "must be in (0, 1]", gamma)
        _check("gae_lambda", 0 <= gae_lambda <= 1, "must be in [0, 1]", gae_lambda)
        _check("entropy_coef", entropy_coef >= 0, "must be >= 0", entropy_coef)
        _check("critic_coef", critic_coef > 0, "must be > 0", critic_coef)
        _check("loss_critic_type", loss_critic_type in ("l2", "l1", "smooth_l1"),
               "must be 'l2', 'l1' or 'smooth_l1'", loss_critic_type)  # fmt: skip
        _check("reward_scale", reward_scale is None or reward_scale > 0, "must be > 0 or None",
               reward_scale)  # fmt: skip
        self.task = task
        self.num_envs, self.frames_per_batch = int(num_envs), fpb
        self.num_batches = int(frames) // fpb
        self.minibatch_size, self.epochs = int(minibatch_size), int(epochs)
        self.lr, self.max_grad_norm = float(lr), float(max_grad_norm)
        self.reward_scale = reward_scale
        self.gamma = float(gamma)
        self.normalize_observations = bool(normalize_observations)
        self.seed = int(seed)
        self.checkpoint_path = Path(checkpoint_path) if checkpoint_path is not None else None
        self.logger, self.progress = logger, progress
        self.settings = settings
        self._env_options = {
            "terminal_cost": terminal_cost,
            "divergence_cost": divergence_cost,
            "bound": divergence_bound,
        }
        self._build_modules(kind, hidden, activation, init_std, clip_epsilon, entropy_coef,
                            critic_coef, loss_critic_type, gamma, gae_lambda)  # fmt: skip

    # ------------------------------------------------------------------ modules
    def _build_modules(self, kind, hidden, activation, init_std, clip_epsilon, entropy_coef,
                       critic_coef, loss_critic_type, gamma, gae_lambda) -> None:  # fmt: skip
        from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
        from torchrl.objectives import ClipPPOLoss
        from torchrl.objectives.value import GAE

        from ...modules import MLP

        task = self.task
        torch.manual_seed(derive_seed(self.seed, "ppo_init"))
        self.policy = make_ppo_policy(task, kind=kind, hidden=hidden, activation=activation)
        location = self.policy.module[0]  # Sequential(Standardize, net, Destandardize)
        self.standardize = location[0]
        with torch.no_grad():  # small initial means (PPO's usual 0.01-gain policy head)
            last = [m for m in location[1].modules() if isinstance(m, nn.Linear)][-1]
            last.weight.mul_(0.01)
            last.bias.zero_()
        nu = task.control_dim
        scale = AddStateIndependentNormalScale(nu, init_value=math.log(init_std))
        head = TensorDictModule(
            nn.Sequential(location, scale.to(task.dtype)),
            in_keys=[OBSERVATION],
            out_keys=["loc", "scale"],
        )
        low, high = task.control_low.to(task.dtype), task.control_high.to(task.dtype)
        self.actor = ProbabilisticActor(
            head,
            in_keys=["loc", "scale"],
            out_keys=[ACTION],
            distribution_class=TanhNormal,
            distribution_kwargs={"low": low, "high": high, "tanh_loc": False},
            return_log_prob=True,
        )
        value_net = MLP(task.obs_dim + 1, 1, hidden=tuple(hidden), activation=activation)
        self.critic = ValueOperator(
            TimeAwareValue(self.standardize, value_net.to(task.dtype), task.horizon),
            in_keys=[OBSERVATION, STEP_COUNT],
        )
        self.advantage = GAE(
            gamma=gamma, lmbda=gae_lambda, value_network=self.critic, average_gae=False
        )
        self.loss = ClipPPOLoss(
            self.actor,
            self.critic,
            clip_epsilon=clip_epsilon,
            entropy_bonus=entropy_coef > 0,
            entropy_coeff=entropy_coef if entropy_coef > 0 else None,
            critic_coeff=critic_coef,
            loss_critic_type=loss_critic_type,
            normalize_advantage=True,
        )
        self.optimizer = torch.optim.Adam(self.loss.parameters(), lr=self.lr)
        # running observation statistics (float64 sums over every collected observation)
        d = task.obs_dim
        self._stats = {
            "count": 0,
            "sum": torch.zeros(d, dtype=torch.float64),
            "sumsq": torch.zeros(d, dtype=torch.float64),
        }

    def _make_env(self):
        from ...envs import TorchTaskEnv

        base = TorchTaskEnv(self.task, self.num_envs, seed=derive_seed(self.seed, "ppo_env"))
        return TransformedEnv(base, TerminalCostReward(self.task, **self._env_options))

    def _update_statistics(self, batch: TensorDictBase) -> None:
        if not self.normalize_observations:
            return
        obs = batch.get(OBSERVATION).reshape(-1, self.task.obs_dim).double()
        s = self._stats
        s["count"] += obs.shape[0]
        s["sum"] += obs.sum(0)
        s["sumsq"] += (obs**2).sum(0)
        n = s["count"]
        mean = s["sum"] / n
        var = (s["sumsq"] / n - mean**2).clamp_min(0.0) * n / max(n - 1, 1)
        with torch.no_grad():
            self.standardize.loc.copy_(mean.to(self.standardize.loc))
            self.standardize.scale.copy_(var.sqrt().clamp_min(1e-3).to(self.standardize.scale))

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        return {
            "policy": self.policy.state_dict(),
            "loss": self.loss.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "stats": {k: (v.clone() if torch.is_tensor(v) else v) for k, v in self._stats.items()},
            "reward_scale": self.reward_scale,
        }

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        self.policy.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"])
        self._stats = dict(state["stats"])
        self.reward_scale = state["reward_scale"]

    # ------------------------------------------------------------------ training
    def fit(self) -> dict:
        """Run (or resume) the training; return ``{"policy": state_dict, "history": [...],
        "env_steps": frames collected, "wall_time_s": seconds of the kept batches}``."""
        from torchrl.collectors import Collector

        history: list[dict] = []
        start, wall = 0, 0.0
        ckpt = None
        if self.checkpoint_path is not None and self.checkpoint_path.is_file():
            ckpt = load_checkpoint(self.checkpoint_path)
            check_settings(self.checkpoint_path, ckpt.get("settings"), self.settings, stage="ppo")
            self.load_state_dict(ckpt["trainer"])
            history, start, wall = list(ckpt["history"]), ckpt["batches_done"], ckpt["wall"]
        env = self._make_env()
        collector = None
        try:
            for k in range(start, self.num_batches):
                t0 = time.perf_counter()
                if collector is None:
                    collector = Collector(
                        env,
                        self.actor,
                        frames_per_batch=self.frames_per_batch,
                        total_frames=-1,
                        reset_at_each_iter=False,
                        auto_register_policy_transforms=False,
                    )
                env.set_seed(derive_seed(self.seed, "ppo_env", k))
                collector.reset()
                torch.manual_seed(derive_seed(self.seed, "ppo", k))
                batch = collector.rollout()
                record = self._update(batch, k)
                wall += time.perf_counter() - t0
                record.update(batch=k + 1, frames=(k + 1) * self.frames_per_batch)
                history.append(record)
                if self.logger is not None:
                    for key, v in record.items():
                        self.logger.log_scalar(
                            f"ppo/{key}", v, step=(k + 1) * self.frames_per_batch
                        )
                if self.progress and (k + 1) % max(1, self.num_batches // 10) == 0:
                    print(
                        f"[ppo] batch {k + 1}/{self.num_batches}: frames {record['frames']}, "
                        f"mean episode cost {record['episode_cost']:.4g}, {wall:.0f} s",
                        flush=True,
                    )
                if self.checkpoint_path is not None:
                    atomic_torch_save(
                        {
                            "trainer": self.state_dict(),
                            "history": history,
                            "batches_done": k + 1,
                            "wall": wall,
                            "settings": self.settings,
                        },
                        self.checkpoint_path,
                    )
        finally:
            if collector is not None:
                collector.shutdown()
            else:
                env.close()
        return {
            "policy": self.policy.state_dict(),
            "history": history,
            "env_steps": self.num_batches * self.frames_per_batch,
            "wall_time_s": wall,
        }

    def _returns(self, batch: TensorDictBase) -> torch.Tensor:
        """Discounted returns-to-go ``[B, T]`` of a batch's raw rewards (a loop over time)."""
        reward = batch.get(("next", REWARD)).squeeze(-1).double()
        done = batch.get(("next", DONE)).squeeze(-1)
        g, out = torch.zeros_like(reward[:, 0]), torch.empty_like(reward)
        for t in range(reward.shape[1] - 1, -1, -1):
            g = reward[:, t] + self.gamma * torch.where(done[:, t], 0.0, g)
            out[:, t] = g
        return out

    def _update(self, batch: TensorDictBase, k: int) -> dict:
        """GAE advantages, then ``epochs`` passes of Adam over shuffled minibatches of one batch."""
        raw = batch.get(("next", REWARD))
        if self.reward_scale is None:  # first batch: fix the scale (rewards only, no policy change)
            self.reward_scale = 1.0 / float(self._returns(batch).std().clamp_min(1e-12))
        scale = self.reward_scale
        batch.set(("next", REWARD), raw * scale)
        episodes = batch.get(("next", DONE)).sum().clamp_min(1)
        flat_n = self.frames_per_batch
        sums: dict[str, float] = {}
        steps = 0
        self.loss.train()
        with torch.no_grad():  # once per batch, as SB3 (TorchRL's example: once per epoch)
            self.advantage(batch)
        flat = batch.reshape(-1)
        for _ in range(self.epochs):
            perm = torch.randperm(flat_n)
            for i in range(0, flat_n - self.minibatch_size + 1, self.minibatch_size):
                mb = flat[perm[i : i + self.minibatch_size]]
                out = self.loss(mb)
                loss = sum(v for key, v in out.items() if key.startswith("loss_"))
                check_finite(f"PPO loss at batch {k + 1}", loss.detach())
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                gn = nn.utils.clip_grad_norm_(self.loss.parameters(), self.max_grad_norm)
                self.optimizer.step()
                for key, v in out.items():
                    if v.numel() == 1 and v.is_floating_point():
                        sums[key] = sums.get(key, 0.0) + float(v.detach())
                sums["grad_norm"] = sums.get("grad_norm", 0.0) + float(gn)
                steps += 1
                maybe_kill()
        self._update_statistics(batch)
        record = {key: v / steps for key, v in sums.items()}
        record["episode_cost"] = -float(raw.double().sum() / episodes)
        diverged = raw <= -self._env_options["divergence_cost"]
        record["diverged"] = int(diverged.sum())
        record["reward_scale"] = scale
        return record
