"""Small file helpers: atomic writes, so a crash never leaves a half-written file behind."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

_UMASK = os.umask(0o022)
os.umask(_UMASK)  # read the process umask once (os.umask can only read it by setting it)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``.

    The result gets the permissions of a file opened normally (``0o666 & ~umask``), not mkstemp's
    private ``0o600``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically, so a reader never sees half a file; returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def content_hash(arrays, *extra) -> str:
    """A short key (16 hex digits) of the arrays' shapes and float32 bytes and of ``extra``: names a
    cache entry by its content."""
    h = hashlib.sha1()
    for c in arrays:
        a = np.ascontiguousarray(c, dtype=np.float32)
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    h.update(json.dumps([str(e) for e in extra]).encode())
    return h.hexdigest()[:16]
