import os

import numpy as np
import pytest
import torch
from hypothesis import settings

# CI runs the property tests on a fixed sequence of examples (a failure there reproduces); a local run
# draws new ones each time, which is how they find what nobody thought of.
settings.register_profile("ci", derandomize=True, database=None)
if os.environ.get("CI"):
    settings.load_profile("ci")


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture
def gen():
    return torch.Generator().manual_seed(0)


def pytest_collection_modifyitems(config, items):
    """Deselect ``@pytest.mark.slow`` tests unless a marker expression is given (``pytest -m slow``).

    Deselected, not skipped: the default suite stays fast and ``-m slow`` (or ``-m "slow or not slow"``)
    runs them.
    """
    if config.getoption("markexpr", ""):
        return
    slow = [it for it in items if it.get_closest_marker("slow")]
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = [it for it in items if not it.get_closest_marker("slow")]
