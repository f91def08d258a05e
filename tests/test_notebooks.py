"""Every notebook in ``notebooks/`` runs top to bottom and produces its figures.

The kernel is this interpreter (the project's virtual environment): a kernel spec written to a
temporary Jupyter path points at ``sys.executable``, so a ``python`` elsewhere on PATH (the stock
``python3`` spec says just ``python``) is never picked up.
"""

import json
import sys
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
KERNEL = "dkpos-test-venv"
CELL_TIMEOUT_S = 300  # per cell; each notebook runs in well under a minute on a quiet 2-core CPU


@pytest.fixture(scope="module")
def kernel_path(tmp_path_factory, monkeypatch_module):
    root = tmp_path_factory.mktemp("jupyter")
    spec = root / "kernels" / KERNEL
    spec.mkdir(parents=True)
    # --matplotlib=inline: a Figure left as a cell's value is drawn as PNG, as in Jupyter with the inline backend
    argv = [sys.executable, "-m", "ipykernel_launcher", "--matplotlib=inline", "-f", "{connection_file}"]
    (spec / "kernel.json").write_text(json.dumps({"argv": argv, "display_name": KERNEL, "language": "python"}))
    monkeypatch_module.setenv("JUPYTER_PATH", str(root))
    monkeypatch_module.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    return root


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


def test_there_are_notebooks():
    names = {p.stem for p in NOTEBOOKS}
    assert {"quickstart", "calibration"} <= names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_and_draws(path, kernel_path, tmp_path):
    nb = nbformat.read(path, as_version=4)
    # committed with outputs cleared
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), f"{path.name}: clear the outputs"
    client = NotebookClient(
        nb,
        kernel_name=KERNEL,
        timeout=CELL_TIMEOUT_S,
        resources={"metadata": {"path": str(tmp_path)}},
        allow_errors=False,
    )
    client.execute()
    images = [
        o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if "image/png" in o.get("data", {})
    ]
    assert images, f"{path.name}: no figure was produced"
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
