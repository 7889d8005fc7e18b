"""``SensorNoise``: bounded uniform noise on the measured state in the observation."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

from ..keys import OBSERVATION
from .uniform_noise import UniformBallNoise, task_env_of


class SensorNoise(Transform):
    """Adds ``δ`` uniform in the ℓ∞ ball of radius ``ζ`` to the measured state entries of the
    observation (``task.measured_mask``: ``q``, ``q̇``; never the goal or task flags), at reset
    and after every step (paper Sec. 4, sensor noise). The true ``"state"`` and the reward are
    untouched, so only what the policy sees is disturbed.

    Args:
        zeta: noise radius ``ζ ≥ 0`` (same units as the state entries).
        seed: seed of the transform's own generator (``None``: torch's global RNG);
            the same seed gives the same noise sequence.
        mask: ``bool [obs_dim]`` override of the noisy entries (default: the task's
            ``measured_mask``; needed when the transform is used outside an env).
        share: ``(start, stop, total)`` when the env's rollouts are rows ``[start, stop)`` of a
            batch of ``total`` split over workers: they get the noise of the whole batch's rows.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_veronica.envs import TorchTaskEnv
        >>> from torchrl_veronica.tasks import make_task
        >>> base = TorchTaskEnv(make_task("kuka3_reach"), 2)
        >>> env = TransformedEnv(base, SensorNoise(0.01, seed=0))
        >>> td = env.reset()
        >>> bool((td["observation"][:, :6] - td["state"]).abs().max() <= 0.01)
        True

    Raises:
        ValueError: ``zeta < 0``.
    """

    def __init__(
        self,
        zeta: float,
        *,
        seed: int | None = None,
        mask: torch.Tensor | None = None,
        share: tuple[int, int, int] | None = None,
    ) -> None:
        super().__init__(in_keys=[OBSERVATION], out_keys=[OBSERVATION])
        self.noise = UniformBallNoise(zeta, seed, share=share)
        self.zeta = self.noise.zeta
        self._mask = None if mask is None else torch.as_tensor(mask, dtype=torch.bool)

    @property
    def mask(self) -> torch.Tensor:
        if self._mask is None:
            self._mask = task_env_of(self).task.measured_mask
        return self._mask

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        mask = self.mask
        if mask.shape != obs.shape[-1:]:
            raise ValueError(
                f"mask has {mask.numel()} entries but the observation has last dim {obs.shape[-1]}"
            )
        return obs + self.noise.sample(obs, mask)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def extra_repr(self) -> str:
        return f"zeta={self.zeta}, seed={self.noise.seed}"


__all__ = ["SensorNoise"]
