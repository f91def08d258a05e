"""Every probe of the hostile-input registry is handled (``ok``) or a clear error (``clear``)."""

from __future__ import annotations

import importlib
import pkgutil
from pathlib import Path

import pytest

from tests.reliability import _probe

for _m in pkgutil.iter_modules([str(Path(__file__).parent)]):
    if _m.name.startswith("probes_"):
        importlib.import_module(f"tests.reliability.{_m.name}")


@pytest.mark.parametrize("probe", _probe.REGISTRY, ids=[p.id for p in _probe.REGISTRY])
def test_probe(probe):
    out = _probe.verdict(probe)
    assert out.verdict in ("ok", "clear"), f"{probe.id}: {out.verdict}: {out.detail}"


def test_probe_ids_are_unique():
    ids = [p.id for p in _probe.REGISTRY]
    assert len(ids) == len(set(ids))
