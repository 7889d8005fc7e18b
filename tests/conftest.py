import pytest
import torch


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
