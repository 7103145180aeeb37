"""Per-request output folders under the app's work folder, and their clean-up."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

from cgvu.app.settings import AppSettings


# ----------------------------------------------------------------------------------------------
# Output folders
# ----------------------------------------------------------------------------------------------
def outputs_root(settings: AppSettings) -> Path:
    """The folder under the work folder that holds the answers' output folders; made if missing."""
    p = settings.work_dir / "outputs"
    p.mkdir(parents=True, exist_ok=True)
    return p


# Folders of requests still running: never removed, however old (a render can outlast a small
# CGVU_OUTPUT_MAX_AGE_S; measured by cgvu.eval.load, where a running request's folder was deleted).
_IN_USE: set[Path] = set()
_LOCK = threading.Lock()


def cleanup_outputs(
    root: Path, max_age_s: float, now: float | None = None, keep: set[Path] | frozenset = frozenset()
) -> list[Path]:
    """Delete request folders in ``root`` last changed more than ``max_age_s`` ago, except ``keep``."""
    now = time.time() if now is None else now
    removed = []
    if not root.is_dir():
        return removed
    for p in root.iterdir():
        try:
            if p in keep:
                continue
            if p.is_dir() and not p.is_symlink() and now - p.stat().st_mtime > max_age_s:
                shutil.rmtree(p, ignore_errors=True)
                removed.append(p)
        except FileNotFoundError:  # another request removed it meanwhile
            continue
    return removed


def claim_request_dir(settings: AppSettings, kind: str = "gen") -> Path:
    """A fresh, private folder for one request, kept until :func:`release_request_dir` (old,
    released folders are cleaned up first)."""
    root = outputs_root(settings)
    with _LOCK:
        cleanup_outputs(root, settings.output_max_age_s, keep=set(_IN_USE))
        path = Path(tempfile.mkdtemp(prefix=f"{time.strftime('%Y%m%d-%H%M%S')}-{kind}-", dir=root))
        _IN_USE.add(path)
    return path


def release_request_dir(path: Path) -> None:
    """The request is answered: from now on its folder ages (the user has the configured maximum
    age to download what it holds) and a later request may remove it."""
    with _LOCK:
        _IN_USE.discard(path)
    with contextlib.suppress(FileNotFoundError):
        os.utime(path)


@contextlib.contextmanager
def request_dir(settings: AppSettings, kind: str = "gen"):
    """``with request_dir(settings) as folder:``: claimed for the block, released after it."""
    path = claim_request_dir(settings, kind)
    try:
        yield path
    finally:
        release_request_dir(path)
