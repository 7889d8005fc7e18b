"""Task registry: ``make_task(name, **overrides)`` and the ``TASKS`` name list."""

from __future__ import annotations

import inspect
from collections.abc import Callable

from .task import Task

_FACTORIES: dict[str, Callable[..., Task]] = {}

TASKS: list[str] = []
"""Names of the registered tasks (kept in registration order)."""


def register(name: str) -> Callable[[Callable[..., Task]], Callable[..., Task]]:
    """Decorator registering a task factory ``factory(**overrides) -> Task`` under ``name``.

    Raises:
        ValueError: if ``name`` is already registered.
    """

    def deco(factory: Callable[..., Task]) -> Callable[..., Task]:
        if name in _FACTORIES:
            raise ValueError(f"task {name!r} is already registered")
        _FACTORIES[name] = factory
        TASKS.append(name)
        return factory

    return deco


def make_task(name: str, **overrides) -> Task:
    """Build the registered task ``name``; ``overrides`` are the factory's keyword arguments.

    Examples:
        >>> task = make_task("kuka3_reach", horizon=50)
        >>> task.obs_dim, task.horizon
        (9, 50)

    Raises:
        ValueError: unknown task name (the message lists the valid ones) or unknown override.
    """
    if name not in _FACTORIES:
        raise ValueError(f"unknown task {name!r}; valid names: {sorted(TASKS)}")
    factory = _FACTORIES[name]
    params = inspect.signature(factory).parameters
    allowed = sorted(
        k
        for k, p in params.items()
        if p.kind in (inspect.Parameter.KEYWORD_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    )
    unknown = sorted(set(overrides) - set(allowed))
    if unknown:
        raise ValueError(f"unknown override(s) {unknown} for task {name!r}; allowed: {allowed}")
    return factory(**overrides)


__all__ = ["TASKS", "make_task", "register"]
