"""Shared test settings.

Hypothesis profiles: ``nsf`` (the default) is deterministic (``derandomize``), has no deadline (numba's
first call compiles or loads a cache, which would trip a deadline) and a modest number of examples so the
suite stays fast on 2 cores; ``thorough`` explores more and at random. Pick one with
``HYPOTHESIS_PROFILE=thorough pytest``.
"""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "nsf",
    deadline=None,
    max_examples=40,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
    print_blob=True,
)
settings.register_profile(
    "thorough",
    deadline=None,
    max_examples=500,
    suppress_health_check=[HealthCheck.too_slow],
    print_blob=True,
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "nsf"))


@pytest.fixture
def parallel_from_16(monkeypatch):
    """Run batches of 16 environments and more on the parallel path (the default threshold is set for speed
    and would send the tests' small batches down the serial path)."""
    from nullspace_formation.sim import core

    monkeypatch.setattr(core, "PARALLEL_MIN_BATCH", 16)


@pytest.fixture(autouse=True, scope="session")
def _sb3_logs_in_tmp(tmp_path_factory):
    """Stable-Baselines3 creates a log directory for every ``learn()`` without ``tensorboard_log``, by default
    a new ``SB3-<date>`` directory in the system's temporary directory; keep the tests' ones in pytest's."""
    with pytest.MonkeyPatch.context() as mp:
        if "SB3_LOGDIR" not in os.environ:
            mp.setenv("SB3_LOGDIR", str(tmp_path_factory.mktemp("sb3_logs")))
        yield
