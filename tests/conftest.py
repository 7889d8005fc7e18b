import os

import pytest
import torch
from tiny_recipe import TINY_RUN

# One intra-op thread, here and in the subprocesses the tests start: the tests' batches are
# small, and on a loaded 2-core machine two spinning threads per process cost more than they
# gain (the seeds/relabel run: 20 s against 53 s at load 12).
torch.set_num_threads(1)
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture(autouse=True)
def _seed_and_threads():
    torch.manual_seed(0)
    yield


@pytest.fixture(scope="session")
def ray_session():
    """A local Ray with 2 CPUs for the sharding tests (an already running session is kept and
    left running); shut down at the end when this fixture started it."""
    ray = pytest.importorskip("ray", reason="the ray extra: pip install -e '.[ray]'")
    started = not ray.is_initialized()
    for attempt in range(3) if started else ():
        try:  # on a heavily loaded machine a raylet can miss its 30 s start-up window
            ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
            break
        except Exception:
            ray.shutdown()
            if attempt == 2:
                raise
    yield ray
    if started:
        ray.shutdown()


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """A finished ``recipes/quick.yaml`` run (kuka3_reach, ``none`` and ``stackelberg``,
    :data:`TINY_RUN`), made once per session; do not modify it (copy it first)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    run_dir = tmp_path_factory.mktemp("tiny_run") / "run"
    cmd = [
        sys.executable,
        "-m",
        "torchrl_veronica.cli",
        "train",
        str(root / "recipes" / "quick.yaml"),
    ]
    cmd += ["--run-dir", str(run_dir), "--no-progress", *TINY_RUN]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("VERONICA_KILL_AFTER_BATCHES", None)
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, cwd=root)
    assert out.returncode == 0, out.stderr[-3000:]
    return run_dir
