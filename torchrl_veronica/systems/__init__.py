"""Batched, differentiable dynamics in plain torch (no torchrl import)."""

from .dynamics import Dynamics

__all__ = ["Dynamics"]
