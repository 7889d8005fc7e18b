"""Demonstration data: schema validation and the epoch-wise demonstration replay buffer."""

from .demonstration_buffer import DemonstrationBuffer
from .demonstration_schema import DEMONSTRATION_KEYS, validate_demonstrations

__all__ = ["DEMONSTRATION_KEYS", "DemonstrationBuffer", "validate_demonstrations"]
