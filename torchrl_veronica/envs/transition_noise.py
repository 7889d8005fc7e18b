"""``TransitionNoise``: bounded uniform noise on the true state after every step."""

from __future__ import annotations

from tensordict import TensorDictBase
from torchrl.envs import Transform

from ..keys import GOAL, OBSERVATION, STATE
from .uniform_noise import UniformBallNoise, task_env_of


class TransitionNoise(Transform):
    """Environmental uncertainty (paper Sec. 4): after every step the true state becomes
    ``x_{t+1} + δ`` with ``δ`` uniform in the ℓ∞ ball of radius ``ζ`` on the physical entries
    (``task.state_measured_mask``: ``q``, ``q̇``; task flags untouched).

    The perturbed state is written into the simulator at once (``env.set_true_state``:
    ``resetJointState`` in PyBullet) and into ``"state"``, so the next step starts from it; the
    observation moves by the same amount (it keeps any sensor noise, whatever the transform
    order). The reward of the step is that of the unperturbed transition.

    Args:
        zeta: noise radius ``ζ ≥ 0``.
        seed: seed of the transform's own generator (``None``: torch's global RNG).
        share: ``(start, stop, total)`` when the env's rollouts are rows ``[start, stop)`` of a
            batch of ``total`` split over workers: they get the noise of the whole batch's rows.

    Raises:
        ValueError: ``zeta < 0``; the transform is not on a ``TorchTaskEnv``/``BulletTaskEnv``.
    """

    def __init__(
        self, zeta: float, *, seed: int | None = None, share: tuple[int, int, int] | None = None
    ) -> None:
        super().__init__(in_keys=[STATE], out_keys=[STATE])
        self.noise = UniformBallNoise(zeta, seed, share=share)
        self.zeta = self.noise.zeta

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        env = task_env_of(self)
        task = env.task
        state = next_tensordict.get(STATE)
        goal = next_tensordict.get(GOAL)
        new = state + self.noise.sample(state, task.state_measured_mask)
        env.set_true_state(new)
        obs = next_tensordict.get(OBSERVATION)
        obs = obs + (task.observation(new, goal) - task.observation(state, goal))
        next_tensordict.set(STATE, new)
        next_tensordict.set(OBSERVATION, obs)
        return next_tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    def extra_repr(self) -> str:
        return f"zeta={self.zeta}, seed={self.noise.seed}"


__all__ = ["TransitionNoise"]
