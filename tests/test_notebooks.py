"""The tutorial notebooks: they run top to bottom in quick mode and are stored clean.

Each notebook is executed with nbclient in a kernel started from this interpreter (the
project's virtual environment, whatever kernelspecs the machine has installed), with
``TORCHNAV_QUICK=1``, ``MPLBACKEND=Agg`` and one torch thread, in a temporary working
directory (and ``TMPDIR``, so what the notebooks write goes there too). Every cell must run
without error, and a few printed results are checked. The stored notebooks must carry no
outputs and match ``notebooks/make_notebooks.py``, their source.
"""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

from ipykernel.kernelspec import make_ipkernel_cmd  # noqa: E402
from jupyter_client.kernelspec import KernelSpec  # noqa: E402
from jupyter_client.manager import AsyncKernelManager  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = ROOT / "notebooks"
NAMES = ("01_template_models.ipynb", "02_learning.ipynb", "03_layers_in_your_model.ipynb")
CELL_TIMEOUT_S = 240
PROBE = "import sys\nprint('KERNEL_PREFIX=' + sys.prefix)"


class ThisPythonKernelManager(AsyncKernelManager):
    """An ipykernel started by this interpreter, never an installed ``python3`` kernelspec
    (a user-level one could point at another Python)."""

    @property
    def kernel_spec(self) -> KernelSpec:
        if self._kernel_spec is None:
            self._kernel_spec = KernelSpec(
                argv=make_ipkernel_cmd(executable=sys.executable),
                name="python3",
                display_name="Python 3 (this interpreter)",
                language="python",
            )
        return self._kernel_spec


def _text(nb) -> str:
    """All stream, plain-text and Markdown outputs of the executed notebook, in order."""
    parts = []
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            if out.get("output_type") == "stream":
                parts.append(out.get("text", ""))
            else:
                data = out.get("data", {})
                parts.extend(data[kind] for kind in ("text/plain", "text/markdown") if kind in data)
    return "\n".join(parts)


@pytest.fixture
def run_notebook(tmp_path, monkeypatch):
    def run(name: str) -> str:
        monkeypatch.setenv("TORCHNAV_QUICK", "1")
        monkeypatch.setenv("MPLBACKEND", "Agg")
        monkeypatch.setenv("TMPDIR", str(tmp_path))
        # One torch thread in the kernel: on a busy 2-core machine the threads of small
        # operations wait on each other (2-3x slower); reproduce's workers use one anyway.
        monkeypatch.setenv("OMP_NUM_THREADS", "1")
        nb = nbformat.read(NOTEBOOK_DIR / name, as_version=4)
        nb.cells.append(nbformat.v4.new_code_cell(PROBE))
        client = nbclient.NotebookClient(
            nb,
            timeout=CELL_TIMEOUT_S,
            kernel_name="python3",
            kernel_manager_class=ThisPythonKernelManager,
            resources={"metadata": {"path": str(tmp_path)}},
        )
        client.execute()  # raises CellExecutionError, naming the cell, on the first error
        errors = [
            out
            for cell in nb.cells
            for out in cell.get("outputs", [])
            if out.get("output_type") == "error"
        ]
        assert not errors, errors
        text = _text(nb)
        assert f"KERNEL_PREFIX={sys.prefix}" in text, "the kernel ran another Python"
        assert "quick mode: True" in text
        return text

    return run


def _table_row(text: str, label: str) -> list[float]:
    match = re.search(
        rf"^{re.escape(label)}\s+(-?\d+\.\d+)\s+(-?\d+\.\d+)\s+(-?\d+\.\d+)\s*$", text, re.MULTILINE
    )
    assert match, f"no {label!r} row printed"
    return [float(v) for v in match.groups()]


@pytest.mark.slow
def test_template_models_notebook(run_notebook):
    text = run_notebook("01_template_models.ipynb")
    # The numbers of `torchnav estimate --scene fig3 --json`.
    assert _table_row(text, "ground truth") == [20.00, 11.55, 11.55]
    assert _table_row(text, "stereo") == [20.20, 11.52, 11.52]
    assert _table_row(text, "flow") == [19.31, 10.99, 11.51]
    assert re.search(r"^omega\s+30\.00 deg/frame", text, re.MULTILINE)
    assert re.search(r"^v_trans\s+-5\.12 cm/frame", text, re.MULTILINE)
    assert "l_room walls: 6" in text  # the TOML scene was written, loaded and used


@pytest.mark.slow
def test_learning_notebook(run_notebook):
    text = run_notebook("02_learning.ipynb")
    assert "reproduce took" in text
    for name in ("simple/gt", "simple/stereo", "simple/flow", "complex/gt", "complex/flow"):
        assert re.search(rf"^{name}\s+\d", text, re.MULTILINE), name
    assert "| d1 (cm) | d2 (cm) | d3 (cm) |" in text  # Table 2
    assert "DQN simple/gt:" in text or "DQN comparison SKIPPED" in text
    assert "TensorBoard path lengths equal metrics.csv: True" in text


@pytest.mark.slow
def test_layers_notebook(run_notebook):
    text = run_notebook("03_layers_in_your_model.ipynb")
    assert "all in the MLP; list(model.parameters()) has 4 tensors" in text
    assert "gradient w.r.t. the disparity map: finite True" in text
    assert re.search(r"batch of \d+ frames", text)
    assert "benchmark SKIPPED" in text or "torchnav bench:" in text


def _builder():
    spec = importlib.util.spec_from_file_location(
        "make_notebooks", NOTEBOOK_DIR / "make_notebooks.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", NAMES)
def test_stored_notebook_is_clean_and_matches_its_source(name):
    path = NOTEBOOK_DIR / name
    assert path.stat().st_size < 100_000, "a stored notebook should not carry outputs"
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    assert nb.metadata["kernelspec"]["name"] == "python3"
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [], f"cell {i} has outputs: clear them before committing"
            assert cell.execution_count is None, f"cell {i} has an execution count"
    first = next(c for c in nb.cells if c.cell_type == "code")
    assert 'os.environ.get("TORCHNAV_QUICK"' in first.source
    builder = _builder()
    expected = builder.build(builder.NOTEBOOKS[name])
    assert [(c.cell_type, c.source) for c in nb.cells] == [
        (c.cell_type, c.source) for c in expected.cells
    ], f"{name} differs from notebooks/make_notebooks.py: edit the script and rerun it"
