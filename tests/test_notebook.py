"""notebooks/state_study.ipynb: committed with the outputs of a full run, and still runs headless
(quick mode, in a temporary copy; the committed file is never touched)."""

import re
import shutil
import sys
from pathlib import Path

import pytest

from cgvu import paths

NOTEBOOK = paths.REPO_ROOT / "notebooks" / "state_study.ipynb"
PARTS = ("## 1.", "## 2.", "## 3.")  # the study's parts; each must show at least one figure
MIN_FIGURES = 8
MAX_BYTES = 3_000_000

nbformat = pytest.importorskip("nbformat")


def _figures_per_part(nb) -> dict[str, int]:
    counts, part = {p: 0 for p in PARTS}, None
    for cell in nb.cells:
        if cell.cell_type == "markdown":
            for p in PARTS:
                if cell.source.lstrip().startswith(p):
                    part = p
        elif part is not None:
            counts[part] += sum("image/png" in o.get("data", {}) for o in cell.get("outputs", []))
    return counts


def _stdout(nb) -> str:
    return "\n".join(
        o.get("text", "")
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
        if o.get("output_type") == "stream"
    )


def _check_executed(nb) -> None:
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code, "the notebook has no code cells"
    errors = [o for c in code for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors, f"cells raised: {[(e['ename'], e['evalue']) for e in errors]}"
    assert [c.execution_count for c in code] == list(range(1, len(code) + 1)), "not one top-to-bottom run"
    per_part = _figures_per_part(nb)
    assert all(n >= 1 for n in per_part.values()), f"a part shows no figure: {per_part}"
    assert sum(per_part.values()) >= MIN_FIGURES, per_part


def test_committed_notebook_holds_a_full_run_with_figures_and_findings():
    assert NOTEBOOK.stat().st_size < MAX_BYTES, f"{NOTEBOOK.name} is {NOTEBOOK.stat().st_size} bytes"
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    _check_executed(nb)
    out = _stdout(nb)
    assert "mode: full" in out, "the committed outputs must come from a full-mode run"
    md = "\n".join(c.source for c in nb.cells if c.cell_type == "markdown")
    assert md.count("What it shows") >= len(PARTS), "each part needs its 'what it shows' text"
    assert "to be written" not in md
    assert str(paths.REPO_ROOT) not in out and "/root/" not in out, "outputs leak local paths"


def test_notebook_calls_only_the_public_api():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    src = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
    private = re.findall(r"\bcgvu(?:\.\w+)*\._\w+|from\s+cgvu[\w.]*\s+import\s+[^\n]*\b_\w+", src)
    assert not private, f"private cgvu names used: {private}"
    modules = {m.group(1) for m in re.finditer(r"from\s+cgvu\.?([\w.]*)\s+import", src)}
    assert modules, "the notebook should import cgvu"
    for name in re.findall(r"\b(?:audio|bvh|metrics|paths|plots|study|tts|words)\.(_\w+)", src):
        pytest.fail(f"private attribute used: {name}")


def test_python3_kernel_is_this_interpreter():
    from jupyter_client.kernelspec import KernelSpecManager

    spec = KernelSpecManager().get_kernel_spec("python3")
    exe = spec.argv[0]
    # jupyter_client replaces a bare "python" by the running interpreter (sys.executable)
    assert exe in ("python", "python3") or Path(exe).resolve() == Path(sys.executable).resolve(), spec.argv


@pytest.mark.slow
def test_notebook_runs_headless_in_quick_mode(tmp_path, monkeypatch, seg_dir):
    from nbclient import NotebookClient

    before = NOTEBOOK.read_bytes()
    copy = tmp_path / NOTEBOOK.name
    shutil.copyfile(NOTEBOOK, copy)
    nb = nbformat.read(copy, as_version=4)
    for cell in nb.cells:  # start from a clean slate: the committed outputs must not count
        if cell.cell_type == "code":
            cell.outputs, cell.execution_count = [], None
    monkeypatch.setenv("CGVU_QUICK", "1")  # the kernel inherits the environment
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    NotebookClient(
        nb, kernel_name="python3", timeout=600, resources={"metadata": {"path": str(tmp_path)}}
    ).execute()  # raises on a failing cell
    nbformat.write(nb, tmp_path / "executed.ipynb")
    _check_executed(nb)
    assert "mode: quick" in _stdout(nb)
    assert NOTEBOOK.read_bytes() == before, "running the notebook changed the committed file"
