"""cgvu.paths: the SeG release is unpacked into the cache once, also when several callers ask at once
(parallel test workers on a fresh clone, an app beside a CLI)."""

import io
import tarfile
import threading

from cgvu import paths


def _fake_release(folder, n_takes=4, take_bytes=100_000):
    """A small SeG_dataset.tar.xz of the release's layout (its list and bvh/*.bvh)."""
    members = {"SeG_dataset/SeG_list.xlsx": b"list"}
    members |= {
        f"SeG_dataset/bvh/TAKE-{k}.bvh": b"".join(b"%d %d\n" % (k, i) for i in range(take_bytes // 8)) for k in range(n_takes)
    }
    folder.mkdir(parents=True)
    with tarfile.open(folder / "SeG_dataset.tar.xz", "w:xz", preset=0) as tar:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return members


def test_callers_at_once_unpack_the_release_once_and_all_find_it_whole(tmp_path, monkeypatch):
    members = _fake_release(tmp_path / "shared")
    monkeypatch.setenv("CGVU_SHARED_DATA", str(tmp_path / "shared"))
    monkeypatch.setenv("CGVU_CACHE", str(tmp_path / "cache"))
    start, got, errors = threading.Barrier(6), [], []

    def call():
        start.wait()
        try:
            got.append(paths.seg_dir())
        except Exception as e:  # noqa: BLE001 - any failure of a caller is the finding
            errors.append(repr(e))

    threads = [threading.Thread(target=call) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert errors == [] and len(got) == 6 and len(set(got)) == 1
    root = got[0]
    assert root == tmp_path / "cache" / "seg" / "SeG_dataset"
    for name, data in members.items():
        assert (root.parent / name).read_bytes() == data, name
    assert not (tmp_path / "cache" / "seg.partial").exists()
    mtime = (root / "SeG_list.xlsx").stat().st_mtime_ns
    assert paths.seg_dir() == root and (root / "SeG_list.xlsx").stat().st_mtime_ns == mtime  # found, not unpacked again
