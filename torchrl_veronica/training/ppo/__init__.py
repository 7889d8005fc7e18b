"""PPO baseline (paper Section 5: "PPO", there from Stable-Baselines3), on TorchRL components.

:class:`PPOTrainer` learns a policy of the recipe's size by interaction alone (no
demonstrations, no ADMM): TorchRL's :class:`~torchrl.collectors.Collector` rolls a
``ProbabilisticActor`` (``TanhNormal`` in the control box, state-independent scale) out in
:class:`~torchrl_veronica.envs.TorchTaskEnv` (the batched torch model of the task), TorchRL's
:class:`~torchrl.objectives.value.GAE` computes advantages and TorchRL's
:class:`~torchrl.objectives.ClipPPOLoss` (clipped surrogate, critic, entropy bonus) is minimised
with Adam over shuffled minibatches for a few epochs per batch.

Reward: ``−ℓ(x_t, u_t)`` (what ``TorchTaskEnv`` emits), plus ``−ℓ_f(x_T)`` at the horizon, where
the episode *terminates* (no bootstrap past T): with γ = 1 an episode's return is then exactly
``−J``, the cumulative cost the evaluation reports. A transition whose next state is
non-finite or beyond ``divergence_bound`` terminates too, with reward ``−divergence_cost``
(the torch model can blow up under huge torques). Rewards are multiplied by ``reward_scale``
(default: 1 / the std of the first batch's discounted returns-to-go, then frozen, as
SB3's ``VecNormalize`` scales rewards by a return std).

Inputs are standardized with the running mean / std of every observation collected so far,
updated only at batch boundaries (a batch is collected and optimised with fixed statistics, so
its stored log-probabilities stay valid), as SB3's ``VecNormalize`` does.

The deterministic policy handed to the evaluation is the actor's mode,
``π(o) = c + h·tanh(μ((o − m)/s))`` with the box centre ``c`` and half-range ``h``:
``make_policy(kind, ..., action_low, action_high, normalize=True)``, which shares its modules
with the actor (see :func:`make_ppo_policy`).

Determinism and resuming: batch ``k`` re-seeds the env's sampler and torch's RNG from
``(seed, k)`` and starts from fresh resets, and the trainer state (networks, optimiser,
statistics, history) is written atomically after every batch, so a killed run resumed from its
checkpoint ends exactly as an uninterrupted one.
"""

from .networks import TimeAwareValue, make_ppo_policy
from .reward import TerminalCostReward
from .trainer import PPOTrainer

__all__ = ["PPOTrainer", "TerminalCostReward", "TimeAwareValue", "make_ppo_policy"]
