import logging

import pytest

from jitgym.scaling.ray_tasks import SINGLE_THREAD_ENV, _environment


@pytest.fixture(scope="session")
def ray_local():
    """One local Ray instance (2 CPUs) for every Ray test; the code under test finds it open
    and leaves it open."""
    ray = pytest.importorskip("ray", reason="the ray extra is not installed: pip install -e .[ray]")
    with _environment(SINGLE_THREAD_ENV):
        ray.init(
            address="local", num_cpus=2, include_dashboard=False, logging_level=logging.WARNING
        )
    yield ray
    ray.shutdown()
