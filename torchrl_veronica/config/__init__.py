"""The typed recipe of ``veronica train`` (paper Section 4, Appendix C).

A recipe is a YAML file with the sections ``task``, ``teacher``, ``admm``, ``policy``, ``loss``,
``learner``, ``evaluation`` and a top-level ``seed``. Every section is a dataclass; loading
checks every key and type and fails with a message naming the offending key and listing the valid
ones, then every value's range or choice (``loss.epsilon must be a finite number >= 0, got -1.0``),
including those that need the task (its options, ``evaluation.plot_joint`` < its state size), so
that a bad recipe fails before any teacher solve. A malformed YAML file is one error line naming
the file, line and column. ``key=value`` overrides (dotted keys, YAML-typed values) are applied on
top.

Examples:
    >>> cfg = load_config({"task": {"name": "cartpole_swingup"}}, overrides=["learner.epochs=3"])
    >>> cfg.learner.epochs
    3
"""

from .loading import apply_overrides, config_to_dict, dump_config, load_config, parse_yaml_value
from .schema import (
    AdmmConfig,
    EvaluationConfig,
    LearnerConfig,
    LossConfig,
    PolicyConfig,
    PpoConfig,
    RecipeConfig,
    TaskConfig,
    TeacherConfig,
)
from .vocabulary import (
    ACTION_UNITS,
    ADMM_SELECT,
    BASELINE_MODES,
    CONDITIONS,
    EVALUATION_SPLITS,
    METHODS,
    PPO,
    VARIANT_LABELS,
    VARIANTS,
)

__all__ = [
    "ACTION_UNITS",
    "ADMM_SELECT",
    "BASELINE_MODES",
    "CONDITIONS",
    "EVALUATION_SPLITS",
    "METHODS",
    "PPO",
    "VARIANTS",
    "VARIANT_LABELS",
    "AdmmConfig",
    "EvaluationConfig",
    "LearnerConfig",
    "LossConfig",
    "PolicyConfig",
    "PpoConfig",
    "RecipeConfig",
    "TaskConfig",
    "TeacherConfig",
    "apply_overrides",
    "config_to_dict",
    "dump_config",
    "load_config",
    "parse_yaml_value",
]
