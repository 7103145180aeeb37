"""Write requirements.txt: what a Hugging Face Space (or any fresh venv) installs to run the app.

    .venv/bin/python scripts/space_requirements.py           # rewrite requirements.txt
    .venv/bin/python scripts/space_requirements.py --check   # exit 1 when it is out of date

A Space's build runs ``pip install -r requirements.txt`` with only that file in place (the rest of the
repository is copied in afterwards), so the file can name neither the package (``.``) nor
constraints.txt. It lists every distribution the package's dependencies and its ``app`` extra need
(their whole dependency closure, read from the installed metadata of the environment this runs in,
.venv), each pinned at the version constraints.txt holds (what the tests passed with), torch first
(``torch==2.13.0``: the CPU wheel, ../shared/docs/STACK.md). ``python app.py`` then imports cgvu from
the repository it lies in, so the models under assets/ are found; the package itself is not installed.
Run it after a change of pyproject.toml's dependencies or of constraints.txt.
"""

from __future__ import annotations

import argparse
import re
import sys
import tomllib
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parent.parent
REQUIREMENTS = ROOT / "requirements.txt"
EXTRAS = ("app",)
FIRST = "torch"
# left to pip, as pip freeze (so constraints.txt) leaves them out: torch asks for setuptools>=77.0.3
UNPINNED = {"pip", "setuptools", "wheel"}
HEADER = """\
# What the app needs, every version pinned as the tests passed (constraints.txt): a Hugging Face Space or a
# fresh venv runs `pip install -r requirements.txt`, then `python app.py` from the repository root.
# Written by scripts/space_requirements.py from pyproject.toml and constraints.txt; do not edit by hand.
"""


def canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def top_level(pyproject: Path = ROOT / "pyproject.toml", extras: tuple[str, ...] = EXTRAS) -> list[Requirement]:
    """The package's dependencies and those of ``extras``."""
    project = tomllib.loads(pyproject.read_text(encoding="utf-8"))["project"]
    reqs = list(project["dependencies"])
    for extra in extras:
        reqs += project["optional-dependencies"][extra]
    return [Requirement(r) for r in reqs]


def closure(reqs: list[Requirement]) -> set[str]:
    """Canonical names of ``reqs`` and of everything they need (installed metadata; markers for this
    machine, extras as each requirement asks for them)."""
    seen: set[tuple[str, str]] = set()
    names: set[str] = set()
    todo = [(r, "") for r in reqs]
    while todo:
        req, parent_extra = todo.pop()
        if req.marker is not None and not req.marker.evaluate({"extra": parent_extra}):
            continue
        name = canonical(req.name)
        names.add(name)
        for extra in ("", *sorted(req.extras)):
            if (name, extra) in seen:
                continue
            seen.add((name, extra))
            try:
                requires = metadata.distribution(req.name).requires or []
            except metadata.PackageNotFoundError:
                raise SystemExit(f"{req.name} is not installed here: run make setup first") from None
            todo += [(Requirement(r), extra) for r in requires]
    return names


def pinned_versions(constraints: Path = ROOT / "constraints.txt") -> dict[str, str]:
    """Canonical name -> the ``name==version`` line of constraints.txt."""
    out = {}
    for line in constraints.read_text(encoding="utf-8").splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            req = Requirement(line)
            out[canonical(req.name)] = f"{req.name}{req.specifier}"
    return out


def render() -> str:
    pins = pinned_versions()
    names = closure(top_level()) - UNPINNED
    missing = sorted(names - set(pins))
    if missing:
        raise SystemExit(f"not pinned in constraints.txt: {', '.join(missing)}")
    order = sorted(names, key=lambda n: (n != FIRST, n))
    return HEADER + "".join(pins[n] + "\n" for n in order)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="only compare with requirements.txt")
    a = ap.parse_args(argv)
    text = render()
    if a.check:
        if REQUIREMENTS.is_file() and REQUIREMENTS.read_text(encoding="utf-8") == text:
            return 0
        print("requirements.txt is out of date: run .venv/bin/python scripts/space_requirements.py", file=sys.stderr)
        return 1
    REQUIREMENTS.write_text(text, encoding="utf-8")
    print(f"wrote {REQUIREMENTS.name}: {text.count(chr(10)) - HEADER.count(chr(10))} pinned distributions")
    return 0


if __name__ == "__main__":
    sys.exit(main())
