"""Deselect this directory's ``@pytest.mark.slow`` tests unless a marker expression is given (``-m slow``).

Deselected, not skipped: the default suite stays fast, and ``pytest -m slow tests/recognition`` runs them.
"""

from pathlib import Path

_HERE = Path(__file__).resolve().parent


def pytest_collection_modifyitems(config, items):
    if config.getoption("markexpr", ""):
        return
    slow = [it for it in items if it.get_closest_marker("slow") and _HERE in Path(str(it.path)).resolve().parents]
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = [it for it in items if it not in slow]
