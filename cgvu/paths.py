"""Where things live: the shared third-party data (read by path, never copied into the repo), the
local cache, and the shipped assets.

``CGVU_SHARED_DATA`` overrides the shared data folder (default ``<repo>/../shared/data``);
``CGVU_CACHE`` the cache folder (default ``<repo>/.cache``, git-ignored).
"""

from __future__ import annotations

import fcntl
import os
import subprocess
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
ASSETS = REPO_ROOT / "assets"
DEFAULT_CHECKPOINT = ASSETS / "default_model.pt"
PAPER_CHECKPOINT = ASSETS / "paper_model.pt"  # the paper's configuration, 500 epochs
# each shipped model's card
MODEL_CARDS = {DEFAULT_CHECKPOINT: ASSETS / "MODEL_CARD.md", PAPER_CHECKPOINT: ASSETS / "PAPER_MODEL_CARD.md"}


def shared_data_dir() -> Path:
    """The shared data folder: $CGVU_SHARED_DATA, else ../shared/data beside the repository."""
    return Path(os.environ.get("CGVU_SHARED_DATA", REPO_ROOT.parent / "shared" / "data")).resolve()


def cache_dir() -> Path:
    """The feature cache folder: $CGVU_CACHE, else .cache in the repository; made if missing."""
    p = Path(os.environ.get("CGVU_CACHE", REPO_ROOT / ".cache"))
    p.mkdir(parents=True, exist_ok=True)
    return p


def genea_format_dir() -> Path:
    """The GENEA 2020 corpus in GENEA layout under the shared data folder."""
    return shared_data_dir() / "genea2020_format"


def seg_dir() -> Path:
    """The unpacked official SeG release (``.../SeG_dataset`` with ``bvh/`` and ``SeG_list.xlsx``),
    unpacked from ``SeG_dataset.tar.xz`` into the cache on first use. Processes calling it at once
    (parallel test workers, an app beside a CLI) unpack it once: one holds a lock on the cache's
    ``seg.lock`` while it unpacks, the others wait for it and then find the release there."""
    target = cache_dir() / "seg"
    root = target / "SeG_dataset"

    def unpacked() -> bool:
        return (root / "SeG_list.xlsx").is_file() and (root / "bvh").is_dir()

    if unpacked():
        return root
    archive = shared_data_dir() / "SeG_dataset.tar.xz"
    if not archive.is_file():
        raise FileNotFoundError(f"SeG archive not found at {archive}; set CGVU_SHARED_DATA to the folder that holds it")
    with open(target.with_name("seg.lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes, also if the unpacking fails
        if unpacked():  # another process unpacked it while this one waited
            return root
        tmp = target.with_name("seg.partial")
        subprocess.run(["rm", "-rf", str(tmp)], check=True)
        tmp.mkdir(parents=True)
        subprocess.run(["tar", "-xJf", str(archive), "-C", str(tmp)], check=True)
        subprocess.run(["rm", "-rf", str(target)], check=True)
        tmp.rename(target)
    return root
