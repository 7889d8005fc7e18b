"""The overrides of the tiny run that tests share (``conftest.tiny_run``, test_pipeline's
reference run); a module of its own so that test files import it by a name no other conftest
shadows."""

#: A finished run of two variants in seconds, evaluated under the four conditions: shared by
#: the tests that read a run folder (tests/test_pipeline.py's reference run among them).
TINY_RUN = [
    "task.options={horizon: 15}",
    "task.num_initial_conditions=4",
    "teacher.max_iterations=2",
    "teacher.drop_unconverged=false",
    "loss.variants=[none, stackelberg]",
    "learner.epochs=4",
    "learner.batch_size=16",
    "learner.progress=false",
    "admm.max_iterations=2",
    "admm.patience=5",
    "evaluation.num_initial_conditions=4",
    "evaluation.conditions=[undisturbed, sensor_noise, transition_noise, model_mismatch]",
]


def tiny_overrides(changes: dict[str, str | None] | None = None, extra=()) -> list[str]:
    """:data:`TINY_RUN` with some keys given other values (``{"learner.epochs": "2"}``) or
    dropped (``None``), in the same order, then the ``extra`` overrides."""
    changes = dict(changes or {})
    unknown = set(changes) - {o.split("=", 1)[0] for o in TINY_RUN}
    if unknown:
        raise KeyError(f"not overrides of TINY_RUN: {sorted(unknown)}")
    out = []
    for o in TINY_RUN:
        key = o.split("=", 1)[0]
        if key not in changes:
            out.append(o)
        elif changes[key] is not None:
            out.append(f"{key}={changes[key]}")
    return out + list(extra)
