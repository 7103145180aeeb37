"""The repository's scripts (``scripts/*.py``) loaded as modules, for the tests of their functions."""

import importlib.util
from types import ModuleType

from cgvu import paths


def load_script(name: str) -> ModuleType:
    """``scripts/<name>.py`` as a module (the scripts folder is not a package)."""
    spec = importlib.util.spec_from_file_location(name, paths.REPO_ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
