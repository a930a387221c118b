"""Shared fixtures and the hypothesis profiles (``ci``: default; ``thorough``: HYPOTHESIS_PROFILE=thorough)."""

import math
import os

# Before numpy is first imported (here, in the main process and in each xdist worker): one OpenBLAS
# thread per process.  Its default, one thread per core, puts four spinning threads on this 2-core
# machine under two workers; the suite's matrices are small, and with one thread the default run
# took 56 s instead of 75 s (CPU 99 s instead of 136 s).  The workers inherit the variable.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

from coopctl.config import parse_experiment  # noqa: E402

settings.register_profile("ci", max_examples=20, deadline=None, derandomize=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("thorough", max_examples=500, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
# the suite runs on two xdist workers: one thread per robust ensemble (a test that needs more sets it)
os.environ.setdefault("COOPCTL_THREADS", "1")

ALPHA_D = 3 * math.pi / 4


@pytest.fixture(scope="session")
def paper_dir():
    from paper_repro import experiments_dir

    return experiments_dir() / "paper"


def experiment(**sections):
    """An experiment from keyword sections, e.g. experiment(model={"T_max": 0.85})."""
    return parse_experiment(sections)
