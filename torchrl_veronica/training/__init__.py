"""Training: the policy updates of the ADMM chain, DAgger's relabels and the PPO baseline.

* :mod:`.learner`: :class:`PolicyLearner`, one ADMM policy update (eq. admm_pl);
* :mod:`.ensemble_learner`: :class:`EnsembleLearner`, several seeds of one variant as one
  vmapped ensemble;
* :mod:`.dagger`: :class:`DaggerRelabeler`, DAgger with the DDP expert (beyond the paper);
* :mod:`.ppo`: :class:`PPOTrainer`, the PPO baseline, trained by interaction.

None of them reads a recipe: they take plain arguments (:mod:`torchrl_veronica.run` builds them).
"""

from .._utils import derive_seed
from .dagger import (
    RELABEL_STARTS,
    WARM_STARTS,
    DaggerRelabeler,
    covariate_shift,
    relabel_initial_conditions,
    relabel_times,
)
from .ensemble_learner import EnsembleLearner
from .learner import DIAGNOSTICS, KILL_AFTER_BATCHES_ENV, PolicyLearner, check_training_settings
from .ppo import PPOTrainer, TerminalCostReward, make_ppo_policy

__all__ = [
    "DIAGNOSTICS",
    "KILL_AFTER_BATCHES_ENV",
    "RELABEL_STARTS",
    "WARM_STARTS",
    "DaggerRelabeler",
    "EnsembleLearner",
    "PPOTrainer",
    "PolicyLearner",
    "TerminalCostReward",
    "check_training_settings",
    "covariate_shift",
    "derive_seed",
    "make_ppo_policy",
    "relabel_initial_conditions",
    "relabel_times",
]
