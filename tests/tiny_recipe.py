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
