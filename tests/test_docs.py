"""The documents a user reads: short front pages, links that lead somewhere, versions that agree,
and figures that name a version, not how the project was made."""

import re
import subprocess
import tomllib
from pathlib import Path

import pytest

import cgvu
from cgvu import checkpoint, paths

ROOT = paths.REPO_ROOT
PAGES = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").rglob("*.md")), *sorted(paths.ASSETS.glob("*.md"))]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _tracked_text_files() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    keep = {".py", ".md", ".sh", ".ipynb", ".toml", ".txt", ".json", ".cfg", ""}
    return [ROOT / f for f in out.splitlines() if Path(f).suffix in keep and (ROOT / f).is_file()]


def test_front_pages_stay_short():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 300
    for card in ("MODEL_CARD.md", "PAPER_MODEL_CARD.md"):
        assert len((paths.ASSETS / card).read_text().splitlines()) <= 250, card


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_leads_to_a_file(page):
    text = page.read_text()
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue
        path = (page.parent / target.split("#")[0]).resolve()
        assert path.exists(), f"{page.relative_to(ROOT)} links to {target}, which does not exist"


def test_the_versions_agree():
    """The package version, the changelog's newest release, the checkpoint format and the shipped
    models' versions named in their cards are one story."""
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert cgvu.__version__ == version
    changelog = (ROOT / "CHANGELOG.md").read_text()
    releases = re.findall(r"^## \[(\d+\.\d+\.\d+)\] - (\d{4}-\d{2}-\d{2})$", changelog, re.M)
    assert releases and releases[0][0] == version, "CHANGELOG.md's newest release is not the package version"
    newest = changelog[changelog.index(f"## [{version}]") :]
    newest = newest[: newest.find("\n## [", 1)] if "\n## [" in newest[1:] else newest
    assert f"checkpoint format {checkpoint.FORMAT_VERSION}" in newest.lower()
    for card in ("MODEL_CARD.md", "PAPER_MODEL_CARD.md"):
        head = (paths.ASSETS / card).read_text()[:400]
        m = re.search(
            r"Model version (\d+\.\d+\.\d+) \(shipped with cgvu (\d+\.\d+\.\d+); checkpoint format version\s+(\d+)\)", head
        )
        assert m, f"{card} does not say its model version"
        assert m[2] == version and int(m[3]) == checkpoint.FORMAT_VERSION
        assert f"[{m[1]}]" in changelog, f"{card}'s model version {m[1]} is not a release in CHANGELOG.md"


def test_figures_name_versions_not_development_sessions():
    dated_by_session = re.compile(r"sessions?[ _-]?[0-9]+", re.I)
    found = [
        f"{f.relative_to(ROOT)}:{i}"
        for f in _tracked_text_files()
        for i, line in enumerate(f.read_text(errors="replace").splitlines(), 1)
        if dated_by_session.search(line)
    ]
    assert not found, "dated by development session instead of version: " + ", ".join(found[:10])


def test_every_public_function_and_class_says_what_it_is():
    import ast

    missing = []
    for f in sorted((ROOT / "cgvu").rglob("*.py")):
        for node in ast.parse(f.read_text()).body:
            for n in [node, *(node.body if isinstance(node, ast.ClassDef) else [])]:
                public = isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and not n.name.startswith("_")
                if public and ast.get_docstring(n) is None:
                    missing.append(f"{f.relative_to(ROOT)}:{n.lineno} {n.name}")
    assert not missing, "no docstring: " + ", ".join(missing[:10])
