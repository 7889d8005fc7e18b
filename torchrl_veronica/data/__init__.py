"""Demonstration data: schema validation, the epoch-wise demonstration replay buffer and the
DDP-feedback augmentation of its minibatches."""

from .demonstration_buffer import DemonstrationBuffer
from .demonstration_schema import DEMONSTRATION_KEYS, validate_demonstrations
from .feedback_noise import FeedbackNoise, perturbed_state_mask

__all__ = [
    "DEMONSTRATION_KEYS",
    "DemonstrationBuffer",
    "FeedbackNoise",
    "perturbed_state_mask",
    "validate_demonstrations",
]
