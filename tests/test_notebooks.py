"""The notebooks run top to bottom (smoke budgets) in a real kernel; a failing cell fails the test."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


def execute(nb, cwd: Path, timeout: int = 300):
    """Run every cell in order in a fresh python3 kernel; raises CellExecutionError on the first error."""
    NotebookClient(
        nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(cwd)}}
    ).execute()
    return nb


def errors(nb) -> list[str]:
    return [
        o.get("ename", "")
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
        if o.get("output_type") == "error"
    ]


def test_there_are_the_three_notebooks():
    names = sorted(p.name for p in NOTEBOOKS.glob("*.ipynb"))
    assert names[:3] == ["01_table1.ipynb", "02_state_spaces.ipynb", "03_incremental_learner.ipynb"]


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(p.name for p in NOTEBOOKS.glob("*.ipynb")))
def test_notebook_runs_top_to_bottom(name):
    nb = execute(nbformat.read(NOTEBOOKS / name, as_version=4), NOTEBOOKS)
    assert not errors(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.execution_count for c in code), "some cell did not run"
    figures = sum("image/png" in o.get("data", {}) for c in code for o in c.get("outputs", []))
    assert figures >= 2, f"{name} drew {figures} figures"


def test_a_failing_cell_fails(tmp_path):
    nb = nbformat.v4.new_notebook(
        cells=[
            nbformat.v4.new_code_cell("x = 1"),
            nbformat.v4.new_code_cell("raise ValueError('broken cell')"),
            nbformat.v4.new_code_cell("y = 2"),
        ]
    )
    with pytest.raises(CellExecutionError, match="broken cell"):
        execute(nb, tmp_path, timeout=60)
    assert nb.cells[2].get("execution_count") is None  # nothing after the failing cell ran
