"""The data root: corpora and SeG folders found under it, paths never leaving it, safe zip extraction."""

from __future__ import annotations

import os
import re
import shutil
import stat
import zipfile
from pathlib import Path, PurePosixPath

from cgvu.app.settings import AppError

MAX_SEARCH_DEPTH = 3  # folders below the data root searched for corpora (each level lists one folder)


# ----------------------------------------------------------------------------------------------
# Data root: corpora and SeG folders, never outside the root
# ----------------------------------------------------------------------------------------------
def is_corpus_folder(p: Path) -> bool:
    """True when ``p`` looks like a GENEA-layout corpus (Audio/ and Motion/ folders)."""
    return (p / "Audio").is_dir() and (p / "Motion").is_dir()


def is_seg_folder(p: Path) -> bool:
    """True when ``p`` looks like a SeG release (bvh/ and SeG_list.xlsx)."""
    return (p / "bvh").is_dir() and (p / "SeG_list.xlsx").is_file()


def _candidates(root: Path, test) -> list[str]:
    root = root.resolve()
    if not root.is_dir():
        return []
    out, level = [], [root]
    for _ in range(MAX_SEARCH_DEPTH):
        nxt = []
        for d in level:
            try:
                subs = sorted(p for p in d.iterdir() if p.is_dir() and not p.name.startswith("."))
            except OSError:
                continue
            for p in subs:
                if not p.resolve().is_relative_to(root):
                    continue  # a symlink out of the root
                if test(p):
                    out.append(p.relative_to(root).as_posix())
                elif p.name not in ("Audio", "Motion", "Transcripts", "bvh"):
                    nxt.append(p)
        level = nxt
    return out


def list_corpora(root: Path) -> list[str]:
    """GENEA-layout folders (with Audio/ and Motion/) under ``root``, relative, depth <= 3."""
    return _candidates(root, is_corpus_folder)


def list_seg_folders(root: Path) -> list[str]:
    """SeG releases (bvh/ and SeG_list.xlsx) under ``root``, relative, depth <= 3."""
    return _candidates(root, is_seg_folder)


def resolve_in_root(root: Path, rel, what: str = "folder") -> Path:
    """``root``/``rel`` resolved (symlinks followed); AppError when it is missing or lies outside
    the root, and when anything inside it is a symlink leading out of the root."""
    if rel is None or not str(rel).strip():
        raise AppError(f"choose a {what} under the data root")
    root_r = root.resolve()
    if not root_r.is_dir():
        raise AppError(f"the data root {root} does not exist")
    p = (root_r / str(rel).strip()).resolve()
    if not p.is_relative_to(root_r):
        raise AppError(f"{rel!r} lies outside the data root; only folders under it can be used")
    if not p.is_dir():
        raise AppError(f"no {what} {rel!r} under the data root")
    for dirpath, dirnames, filenames in os.walk(p, followlinks=False):
        for name in dirnames + filenames:
            q = Path(dirpath, name)
            if q.is_symlink() and not q.resolve().is_relative_to(root_r):
                raise AppError(f"{q.relative_to(root_r)} is a link to outside the data root; refused")
    return p


def check_corpus(path: Path) -> str:
    """Validate a GENEA-layout corpus; returns a one-line description, AppError listing problems."""
    from cgvu.corpus.genea import CorpusError, read_corpus

    try:
        c = read_corpus(path)
    except CorpusError as e:
        raise AppError(f"not a usable GENEA-layout corpus: {e}") from None
    counts = ", ".join(f"{len(c.split(s))} {s}" for s in ("train", "val", "test"))
    if not c.split("train"):
        raise AppError(f"{path.name}: the corpus has no training recordings ({counts})")
    minutes = sum(r.duration_s for r in c.recordings) / 60
    return f"{len(c.recordings)} recordings ({counts}), {minutes:.1f} min"


def _safe_member(name: str) -> PurePosixPath:
    if "\\" in name or name.startswith("/") or re.match(r"^[A-Za-z]:", name):
        raise AppError(f"the zip holds an absolute or Windows path {name!r}; refused")
    p = PurePosixPath(name)
    if any(part == ".." for part in p.parts):
        raise AppError(f"the zip holds a path leading out of its folder ({name!r}); refused")
    return p


def extract_zip(zip_path: Path, dest: Path, max_bytes: int, max_files: int) -> Path:
    """Extract ``zip_path`` into the new folder ``dest``, safely: refuses absolute paths, ``..``,
    symlinks and special files, more than ``max_files`` files or ``max_bytes`` uncompressed bytes
    (counted while extracting, so a lying header does not help). All or nothing."""
    if not zipfile.is_zipfile(zip_path):
        raise AppError("the uploaded file is not a zip archive")
    if dest.exists():
        raise AppError(f"{dest.name} exists already")
    tmp = dest.with_name(f".{dest.name}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        with zipfile.ZipFile(zip_path) as z:
            infos = z.infolist()
            files = [i for i in infos if not i.is_dir()]
            if len(files) > max_files:
                raise AppError(f"the zip holds {len(files)} files; at most {max_files} are accepted")
            if sum(i.file_size for i in files) > max_bytes:
                raise AppError(f"the zip unpacks to more than {max_bytes / 2**30:.1f} GiB; refused")
            total = 0
            for info in infos:
                rel = _safe_member(info.filename)
                mode = info.external_attr >> 16
                if stat.S_ISLNK(mode):
                    raise AppError(f"the zip holds a symbolic link ({info.filename!r}); refused")
                if stat.S_IFMT(mode) not in (0, stat.S_IFREG, stat.S_IFDIR):  # 0: permission bits only
                    raise AppError(f"the zip holds a special file ({info.filename!r}); refused")
                target = tmp.joinpath(*rel.parts)
                if info.is_dir():
                    target.mkdir(parents=True, exist_ok=True)
                    continue
                target.parent.mkdir(parents=True, exist_ok=True)
                with z.open(info) as src, open(target, "wb") as dst:
                    while chunk := src.read(1 << 20):
                        total += len(chunk)
                        if total > max_bytes:
                            raise AppError(f"the zip unpacks to more than {max_bytes / 2**30:.1f} GiB; refused")
                        dst.write(chunk)
        tmp.rename(dest)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError, EOFError) as e:
        shutil.rmtree(tmp, ignore_errors=True)
        raise AppError(f"the zip cannot be read ({type(e).__name__}: {e})") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dest


def corpus_in(folder: Path) -> Path:
    """The GENEA-layout folder in an extracted zip: the folder itself or its one subfolder."""
    if is_corpus_folder(folder):
        return folder
    subs = [p for p in folder.iterdir() if p.is_dir() and not p.name.startswith((".", "__MACOSX"))]
    if len(subs) == 1 and is_corpus_folder(subs[0]):
        return subs[0]
    raise AppError(
        "the zip does not hold a GENEA-layout corpus: expected Audio/ and Motion/ (and optionally "
        "Transcripts/, splits.json) at its top level or in its one top folder"
    )


def safe_name(text: str, default: str = "run") -> str:
    """``text`` as a file-name-safe name of at most 40 characters (others become '-'); ``default`` when nothing is left."""
    s = re.sub(r"[^A-Za-z0-9_.-]+", "-", (text or "").strip()).strip("-.")[:40]
    return s or default
