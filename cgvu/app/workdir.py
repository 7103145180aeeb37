"""Per-request output folders under the app's work folder, and their clean-up."""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from cgvu.app.settings import AppSettings


# ----------------------------------------------------------------------------------------------
# Output folders
# ----------------------------------------------------------------------------------------------
def outputs_root(settings: AppSettings) -> Path:
    p = settings.work_dir / "outputs"
    p.mkdir(parents=True, exist_ok=True)
    return p


def cleanup_outputs(root: Path, max_age_s: float, now: float | None = None) -> list[Path]:
    """Delete request folders in ``root`` last changed more than ``max_age_s`` ago."""
    now = time.time() if now is None else now
    removed = []
    if not root.is_dir():
        return removed
    for p in root.iterdir():
        try:
            if p.is_dir() and not p.is_symlink() and now - p.stat().st_mtime > max_age_s:
                shutil.rmtree(p, ignore_errors=True)
                removed.append(p)
        except FileNotFoundError:  # another request removed it meanwhile
            continue
    return removed


def new_request_dir(settings: AppSettings, kind: str = "gen") -> Path:
    """A fresh, private folder for one request (old ones are cleaned up first)."""
    root = outputs_root(settings)
    cleanup_outputs(root, settings.output_max_age_s)
    return Path(tempfile.mkdtemp(prefix=f"{time.strftime('%Y%m%d-%H%M%S')}-{kind}-", dir=root))
