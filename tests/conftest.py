import fcntl
import os
import shutil
from pathlib import Path

import pytest
import torch
from tiny_recipe import TINY_RUN, train_in_process

# One intra-op thread, here and in the subprocesses the tests start: the tests' batches are
# small, and on a loaded 2-core machine two spinning threads per process cost more than they
# gain (the seeds/relabel run: 20 s against 53 s at load 12).
torch.set_num_threads(1)
os.environ.setdefault("OMP_NUM_THREADS", "1")


def pytest_collection_modifyitems(items):
    """For ``scripts/test.sh``'s pytest-xdist workers (``--dist loadgroup``): the tests that use
    a module's module-scoped fixture run on one worker, so each such fixture (a trained run, an
    export, a task) is built once; every test of a module that uses Ray runs on one worker with
    one local Ray (``ray_session``, started once). Other tests go to whichever worker is free."""

    def shared(item):
        defs = item._fixtureinfo.name2fixturedefs
        return {n for n in item.fixturenames if n in defs and defs[n][-1].scope == "module"}

    def module(item):
        return item.nodeid.split("::")[0]

    ray_modules = {module(item) for item in items if "ray_session" in item.fixturenames}
    _RAY_MODULES[:] = sorted(ray_modules)
    for item in items:
        if "ray_session" in item.fixturenames or shared(item):
            name = "ray" if module(item) in ray_modules else module(item)
            item.add_marker(pytest.mark.xdist_group(name))


@pytest.fixture(autouse=True)
def _seed_and_threads():
    torch.manual_seed(0)
    yield


#: whether this process's Ray was started by ``ray_session`` (and is still up)
_RAY_STARTED = []
#: the test files with a test that uses ``ray_session`` (the xdist group "ray")
_RAY_MODULES = []


@pytest.fixture
def ray_session():
    """A local Ray with 2 CPUs for the sharding tests, started by the first test that asks (an
    already running session is kept and left running). Shut down when this fixture started it:
    at the end of the session, or under xdist after the group "ray" (the files that use Ray, run
    one after the other on one worker), whose daemons would otherwise poll (about 2.6 s of CPU
    a minute) while the worker runs other tests until the session ends."""
    ray = pytest.importorskip("ray", reason="the ray extra: pip install -e '.[ray]'")
    started = not ray.is_initialized()
    for attempt in range(3) if started else ():
        try:  # on a heavily loaded machine a raylet can miss its 30 s start-up window
            ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
            _RAY_STARTED.append(True)
            break
        except Exception:
            ray.shutdown()
            if attempt == 2:
                raise
    return ray


@pytest.hookimpl(trylast=True)
def pytest_runtest_teardown(item, nextitem):
    if not _RAY_STARTED:
        return
    xdist = os.environ.get("PYTEST_XDIST_WORKER") is not None
    if nextitem is None or (xdist and nextitem.nodeid.split("::")[0] not in _RAY_MODULES):
        import ray

        ray.shutdown()
        _RAY_STARTED.clear()


def shared_folder(tmp_path_factory, name: str, make) -> Path:
    """``make(folder)`` once per test run, its folder shared by every pytest-xdist worker (the
    first worker to ask makes it under a file lock, the others wait for it and reuse it; a
    failed ``make`` leaves no folder, so the next one asking fails the same way). Without xdist,
    the session's own ``tmp_path_factory.mktemp(name)``."""
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        folder = tmp_path_factory.mktemp(name)
        make(folder)
        return folder
    root = tmp_path_factory.getbasetemp().parent  # the workers' common base
    folder, done = root / name, root / f"{name}.done"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
        if not done.exists():
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir()
            try:
                make(folder)
            except BaseException:
                shutil.rmtree(folder, ignore_errors=True)
                raise
            done.touch()
    return folder


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """A finished ``recipes/quick.yaml`` run (kuka3_reach, ``none`` and ``stackelberg``,
    :data:`TINY_RUN`), made once per test run (once for all xdist workers); do not modify it
    (copy it first)."""
    recipe = Path(__file__).resolve().parents[1] / "recipes" / "quick.yaml"
    folder = shared_folder(
        tmp_path_factory, "tiny_run", lambda d: train_in_process(d / "run", recipe, TINY_RUN)
    )
    return folder / "run"
