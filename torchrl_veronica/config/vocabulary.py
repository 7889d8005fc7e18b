"""The values a recipe may name: the components' own vocabularies, read from them, and the
recipe's (methods, ``admm.select``, ``loss.action_units``, ``evaluation.split``)."""

from __future__ import annotations

from ..collectors import BASELINE_MODES, CONDITIONS, ROLLOUT_ENVS
from ..evaluation.report import VARIANT_LABELS
from ..modules.activations import ACTIVATIONS as _ACTIVATION_MODULES
from ..modules.policy import POLICY_KINDS as _POLICY_MODULES
from ..objectives.functional import FOLLOWERS
from ..objectives.veronica import REGULARIZERS
from ..tasks import TASKS
from ..teacher.admm_teacher import PL_METHODS
from ..training.dagger import RELABEL_STARTS, WARM_STARTS

__all__ = [
    "ACTION_UNITS",
    "ACTIVATIONS",
    "ADMM_SELECT",
    "BACKENDS",
    "BASELINE_MODES",
    "BOX_GAINS",
    "CONDITIONS",
    "CRITIC_LOSSES",
    "EVALUATION_SPLITS",
    "FOLLOWERS",
    "LOGGERS",
    "METHODS",
    "PL_METHODS",
    "POLICY_KINDS",
    "PPO",
    "RELABEL_STARTS",
    "ROLLOUT_ENVS",
    "STORAGES",
    "TASKS",
    "TEACHER_REGULARIZATION",
    "VARIANTS",
    "VARIANT_LABELS",
    "WARM_STARTS",
]

#: Regularizers a recipe may compare (``VeronicaLoss(regularizer=...)``).
VARIANTS = tuple(REGULARIZERS)
#: The PPO baseline's name in ``loss.variants`` (trained by interaction: no teacher, no ADMM).
PPO = "ppo"
#: Everything ``loss.variants`` may name: the regularizers and the PPO baseline (no teacher).
METHODS = (*VARIANTS, PPO)
#: ``policy.kind`` values (``make_policy``) and ``policy.activation`` values (sorted).
POLICY_KINDS = tuple(_POLICY_MODULES)
ACTIVATIONS = tuple(sorted(_ACTIVATION_MODULES))
#: ``admm.select`` values (:class:`~.schema.AdmmConfig`).
ADMM_SELECT = ("q_bc", "last", "validation")
#: ``loss.action_units`` values (:class:`~.schema.LossConfig`).
ACTION_UNITS = ("raw", "standardized")
#: ``evaluation.split`` values (:class:`~.schema.EvaluationConfig`).
EVALUATION_SPLITS = ("test", "validation")
#: ``teacher.regularization``, ``teacher.box_gains`` and ``teacher.backend`` values.
TEACHER_REGULARIZATION = ("both", "state", "control")
BOX_GAINS = ("after_full_step", "always")
BACKENDS = ("local", "ray")
#: ``learner.logger`` and ``learner.storage`` values.
LOGGERS = ("csv", "tensorboard", "wandb", "none")
STORAGES = ("memory", "disk")
#: ``ppo.loss_critic_type`` values (TorchRL's ``ClipPPOLoss``).
CRITIC_LOSSES = ("l2", "l1", "smooth_l1")
