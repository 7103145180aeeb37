"""Shared fixtures: where the third-party data lives (read by path, never copied into the repo), the
hand-written golden BVH, and a helper for small files in a temporary folder.

The golden BVH (4 joints, 15 channels) exercises what real files vary in: a 6-channel root whose
rotation order is XYZ (not ZXY), a ZYX joint, an ``End Site`` and an ``End site`` (lower case),
a non-zero root OFFSET, and ramp values (frame k, channel c holds ``1.5 k + 0.25 c``) so a swapped
or shifted channel shows up as a wrong number.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

from cgvu import paths

# Every temporary file of a test run (pytest's tmp_path folders, the app's and gradio's folders, the
# API clients' downloads, the app servers started as subprocesses, which inherit TMPDIR) goes under
# one folder that is removed when the run ends, so repeated runs do not fill the disk's /tmp.
TEST_TMP = tempfile.mkdtemp(prefix="cgvu-tests-")
os.environ["TMPDIR"] = tempfile.tempdir = TEST_TMP
os.environ.setdefault("GRADIO_TEMP_DIR", os.path.join(TEST_TMP, "gradio"))
atexit.register(shutil.rmtree, TEST_TMP, True)  # at exit, also when pytest stops before it is configured


GOLDEN_BVH = """\
HIERARCHY
ROOT Hips
{
\tOFFSET 1.000000 2.000000 3.000000
\tCHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation
\tJOINT Spine
\t{
\t\tOFFSET 0.000000 10.000000 0.000000
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tJOINT Head
\t\t{
\t\t\tOFFSET 0.000000 5.000000 0.000000
\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0.000000 2.000000 0.000000
\t\t\t}
\t\t}
\t}
\tJOINT LeftArm
\t{
\t\tOFFSET 3.000000 8.000000 0.000000
\t\tCHANNELS 3 Zrotation Yrotation Xrotation
\t\tEnd site
\t\t{
\t\t\tOFFSET 4.000000 0.000000 0.000000
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.016667
"""
GOLDEN_N_FRAMES, GOLDEN_N_CHANNELS = 3, 15
GOLDEN_VALUES = 1.5 * np.arange(GOLDEN_N_FRAMES)[:, None] + 0.25 * np.arange(GOLDEN_N_CHANNELS)[None, :]
GOLDEN_BVH += "".join(" ".join(f"{v:.2f}" for v in row) + "\n" for row in GOLDEN_VALUES)

GOLDEN_NAMES = ["Hips", "Spine", "Head", "LeftArm"]
GOLDEN_PARENTS = [-1, 0, 1, 0]
GOLDEN_OFFSETS = [[1, 2, 3], [0, 10, 0], [0, 5, 0], [3, 8, 0]]
GOLDEN_CHANNELS = [
    ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"),
    ("Zrotation", "Xrotation", "Yrotation"),
    ("Zrotation", "Xrotation", "Yrotation"),
    ("Zrotation", "Yrotation", "Xrotation"),
]
GOLDEN_END_SITES = [None, None, [0, 2, 0], [4, 0, 0]]


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The shared third-party data folder (``CGVU_SHARED_DATA``, default ``../shared/data``)."""
    p = paths.shared_data_dir()
    if not p.is_dir():
        pytest.skip(f"shared data folder not found at {p}; set CGVU_SHARED_DATA")
    return p


@pytest.fixture(scope="session")
def seg_dir() -> Path:
    """The unpacked SeG release (unpacked once into the cache by cgvu.paths.seg_dir); skipped when
    neither the cache nor the archive is there."""
    try:
        return paths.seg_dir()
    except FileNotFoundError as e:
        pytest.skip(str(e))


@pytest.fixture(scope="session")
def seg_bvh_files(seg_dir) -> list[Path]:
    files = sorted((seg_dir / "bvh").glob("*.bvh"))
    assert len(files) == 544, f"expected the 544 SeG takes, found {len(files)}"
    return files


@pytest.fixture(scope="session")
def genea_format(shared_data) -> Path:
    return shared_data / "genea2020_format"


@pytest.fixture(scope="session")
def genea_bvh(genea_format) -> Path:
    """A BVH in the exact GENEA 2020 hierarchy (57 joints, 20 fps, ``End site``, full-precision floats)."""
    return genea_format / "bvhFile.bvh"


@pytest.fixture(scope="session")
def genea_bvh_files(genea_format) -> list[Path]:
    return [genea_format / "bvhFile.bvh", genea_format / "demoPyGeneratedBvh.bvh"]


@pytest.fixture
def golden_bvh(tmp_path) -> Path:
    p = tmp_path / "golden.bvh"
    p.write_text(GOLDEN_BVH)
    return p


@pytest.fixture
def make_file(tmp_path):
    """``make_file("a/b.txt", text_or_bytes)`` -> the path of a new file under tmp_path."""

    def make(name: str, content: str | bytes = "") -> Path:
        p = tmp_path / name
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            p.write_bytes(content)
        else:
            p.write_text(content, encoding="utf-8")
        return p

    return make


@pytest.fixture(scope="session")
def tiny_corpus(tmp_path_factory, seg_dir) -> Path:
    """8 real SeG takes paired with espeak-ng sentences, GENEA layout (see tests/tiny_corpus.py)."""
    from tests.tiny_corpus import make_tiny_corpus

    return make_tiny_corpus(tmp_path_factory.mktemp("tiny") / "corpus", seg_dir, n_takes=8)


@pytest.fixture(scope="session")
def tiny_features(tiny_corpus):
    from cgvu.features import preprocess

    return preprocess(tiny_corpus, progress=False)


@pytest.fixture(scope="session")
def tiny_model(tiny_corpus, tiny_features, tmp_path_factory) -> Path:
    """A small model trained for 2 short epochs on the tiny corpus (seconds on 2 cores)."""
    from cgvu.config import Config
    from cgvu.train import train

    cfg = Config().with_overrides(
        [
            "model.hidden=48",
            "model.disc_frames=4",
            "train.batch_size=8",
            "train.rollout=6",
            "train.steps_per_epoch=4",
            "train.epochs=2",
            "train.val_windows=8",
        ]
    )
    return train(tiny_corpus, tmp_path_factory.mktemp("tiny_model") / "run", cfg, progress=False, features=tiny_features)


@pytest.fixture(scope="session")
def speech_clip(tiny_corpus) -> tuple[Path, str]:
    """A real speech file of the tiny corpus and its text."""
    from tests.tiny_corpus import SENTENCES

    return tiny_corpus / "Audio" / "Recording_001.wav", SENTENCES[0]


# ----------------------------------------------------------------------------------------------
# Test tiers. `pytest -m "not slow"` is the fast tier: no data folder (SeG, GENEA files), no
# trained tiny model, no Chromium, no Blender; tiny random models, synthetic motion and sine-wave
# speech only (tests/test_fast_pipeline.py). `make test` runs everything.
# ----------------------------------------------------------------------------------------------
DATA_FIXTURES = {
    "shared_data",
    "seg_dir",
    "seg_bvh_files",
    "genea_format",
    "genea_bvh",
    "genea_bvh_files",
    "tiny_corpus",
    "tiny_features",
    "tiny_model",
    "speech_clip",
}
SLOW_FILES = {"test_blender.py", "test_app_browser.py", "test_app_client.py", "test_notebook.py"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if DATA_FIXTURES & set(getattr(item, "fixturenames", ())) or item.path.name in SLOW_FILES:
            item.add_marker(pytest.mark.slow)
