"""notebooks/gain_tradeoffs.ipynb runs top to bottom, is committed without outputs and uses only
the public API (notebooks/README.md promises all three)."""

import ast
import sys
import time
from pathlib import Path

import nbformat
import pytest

import lbcs_jax as lb

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOK = NOTEBOOKS / "gain_tradeoffs.ipynb"


def _read():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    return nb


def _code(nb):
    # Python source of each code cell, IPython magics (%...) removed.
    return [
        "\n".join(line for line in c.source.splitlines() if not line.lstrip().startswith("%"))
        for c in nb.cells
        if c.cell_type == "code"
    ]


def test_notebook_is_committed_without_outputs():
    nb = _read()
    assert nb.metadata.kernelspec.name == "python3"
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, (
                f"cell {i} of {NOTEBOOK.name} carries outputs; the notebook is committed without them "
                "(clear them: see notebooks/README.md)"
            )


def test_notebook_uses_only_public_names():
    for src in _code(_read()):
        tree = ast.parse(src)
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Attribute):
                names.append(node.attr)
                if isinstance(node.value, ast.Name) and node.value.id == "lb":
                    assert node.attr in lb.__all__, f"lb.{node.attr} is not in lbcs_jax.__all__"
            elif isinstance(node, ast.Name):
                names.append(node.id)
            elif isinstance(node, ast.ImportFrom):
                names += (node.module or "").split(".") + [a.name for a in node.names]
            elif isinstance(node, ast.Import):
                names += [part for a in node.names for part in a.name.split(".")]
            elif isinstance(node, ast.FunctionDef | ast.arg):
                names.append(node.name if isinstance(node, ast.FunctionDef) else node.arg)
            bad = [n for n in names if n.startswith("_")]
            assert not bad, f"non-public name(s) {bad} in notebook cell:\n{src}"


@pytest.mark.slow
def test_notebook_runs_top_to_bottom(tmp_path):
    """Executes every cell with nbclient (a failing cell raises CellExecutionError) in notebooks/.

    The kernel is the ``python3`` kernelspec of ipykernel; jupyter_client starts it with
    ``sys.executable``, i.e. the interpreter running the tests. Sizes are the notebook's defaults
    unless ``NOTEBOOK_SCALE`` is set in the environment (the kernel inherits it). About 2 minutes
    on 2 CPU cores.
    """
    from jupyter_client.kernelspec import KernelSpecManager
    from nbclient import NotebookClient

    argv0 = KernelSpecManager().get_kernel_spec("python3").argv[0]
    assert argv0 in ("python", "python3", sys.executable), f"kernel python3 runs {argv0}, not {sys.executable}"
    nb = _read()
    client = NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}})
    t = time.perf_counter()
    try:
        client.execute()
    finally:
        nbformat.write(nb, tmp_path / NOTEBOOK.name)  # the executed copy, for debugging a failure
    wall = time.perf_counter() - t
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    figures = sum("image/png" in o.get("data", {}) for o in outputs)
    assert figures >= 7, f"expected the notebook's 7 figures, got {figures}"
    text = "".join(o.get("text", "") for o in outputs)
    assert "outcome: max_steps" in text and "notebook wall time" in text
    print(f"notebook executed in {wall:.0f} s")
