"""cgvu.corpus.genea: tiny GENEA-layout corpora in tmp folders; read_corpus accepts a good one and
names every problem of a bad one precisely."""

from __future__ import annotations

import json
import random
from pathlib import Path

import numpy as np
import pytest

from cgvu import bvh
from cgvu.corpus import genea
from cgvu.speech import audio
from cgvu.speech.words import Word, write_genea_json
from tests.conftest import GOLDEN_BVH

SR = 8000  # small files; the reader takes any rate


def write_bvh(path: Path, duration_s: float, fps: int = 20) -> Path:
    m = bvh.parse(GOLDEN_BVH)
    n = int(round(duration_s * fps))
    motion = bvh.Motion(m.skeleton, np.zeros((n, m.skeleton.n_channels)), 1 / fps, decimals=2)
    return bvh.write(motion, path)


def write_audio(path: Path, duration_s: float) -> Path:
    t = np.arange(int(round(duration_s * SR))) / SR
    return audio.write_wav(path, 0.3 * np.sin(2 * np.pi * 200 * t), SR)


def make_corpus(root: Path, stems: dict[str, float], transcripts: bool = True) -> Path:
    """stems: name -> duration (s) of both its audio and its motion."""
    for stem, dur in stems.items():
        write_audio(root / "Audio" / f"{stem}.wav", dur)
        write_bvh(root / "Motion" / f"{stem}.bvh", dur)
        if transcripts:
            write_genea_json(root / "Transcripts" / f"{stem}.json", [Word("hi", 0.1, 0.4)])
    return root


@pytest.fixture
def good(tmp_path) -> Path:
    return make_corpus(tmp_path / "corpus", {"Recording_002": 1.0, "Recording_001": 1.5, "TestSeq001": 0.5})


def problems_of(root: Path) -> str:
    with pytest.raises(genea.CorpusError) as e:
        genea.read_corpus(root)
    return str(e.value)


def test_good_corpus(good):
    c = genea.read_corpus(good)
    assert [r.stem for r in c.recordings] == ["Recording_001", "Recording_002", "TestSeq001"]
    r = c.by_stem("Recording_001")
    assert r.audio == good / "Audio" / "Recording_001.wav" and r.motion == good / "Motion" / "Recording_001.bvh"
    assert r.transcript == good / "Transcripts" / "Recording_001.json"
    assert r.duration_s == pytest.approx(1.5)
    assert c.splits == {"train": ["Recording_001", "Recording_002"], "val": [], "test": ["TestSeq001"]}
    assert [x.stem for x in c.split("test")] == ["TestSeq001"]
    with pytest.raises(ValueError, match="split must be one of"):
        c.split("dev")
    with pytest.raises(KeyError, match="Recording_009"):
        c.by_stem("Recording_009")


def test_transcripts_are_optional(tmp_path):
    root = make_corpus(tmp_path / "c", {"a": 1.0}, transcripts=False)
    assert genea.read_corpus(root).recordings[0].transcript is None


def test_missing_partner_files(good):
    (good / "Motion" / "Recording_002.bvh").unlink()
    (good / "Audio" / "TestSeq001.wav").unlink()
    msg = problems_of(good)
    assert "3 problem(s)" in msg
    assert f"{good / 'Audio' / 'Recording_002.wav'}: no partner motion file Motion/Recording_002.bvh" in msg
    assert f"{good / 'Motion' / 'TestSeq001.bvh'}: no partner audio file" in msg
    assert f"{good / 'Transcripts' / 'TestSeq001.json'}: transcript without audio" in msg


def test_length_mismatch(good):
    write_bvh(good / "Motion" / "Recording_001.bvh", 2.1)  # audio 1.5 s: 0.6 s apart
    write_bvh(good / "Motion" / "Recording_002.bvh", 1.4)  # audio 1.0 s: 0.4 s apart, within tolerance
    msg = problems_of(good)
    assert "1 problem(s)" in msg
    assert "Recording_001: audio lasts 1.50 s but motion 2.10 s (tolerance 0.5 s)" in msg


def test_length_within_tolerance_uses_shorter(good):
    write_bvh(good / "Motion" / "Recording_002.bvh", 1.4)
    assert genea.read_corpus(good).by_stem("Recording_002").duration_s == pytest.approx(1.0)


def test_motion_at_60fps_header(good):
    """Duration comes from Frames x Frame Time, whatever the rate (GENEA training files are 60 fps)."""
    text = (good / "Motion" / "Recording_001.bvh").read_text()
    text = text.replace("Frames: 30", "Frames: 90").replace("Frame Time: 0.050000", "Frame Time: 0.016667")
    (good / "Motion" / "Recording_001.bvh").write_text(text)
    assert genea.read_corpus(good).by_stem("Recording_001").duration_s == pytest.approx(1.5, abs=1e-3)


def test_the_duration_reads_every_header_the_bvh_parser_accepts(good):
    """Headers without a space ("Frames:30", "Frame Time:5.0e-02") parse in cgvu.bvh, so the corpus
    index reads them too (it split on spaces and failed with an IndexError)."""
    path = good / "Motion" / "Recording_001.bvh"
    text = path.read_text().replace("Frames: 30", "Frames:30").replace("Frame Time: 0.050000", "Frame Time:5.0e-02")
    path.write_text(text)
    assert "Frames:30" in text and "Frame Time:5.0e-02" in text and bvh.read(path).n_frames == 30
    assert genea.read_corpus(good).by_stem("Recording_001").duration_s == pytest.approx(1.5, abs=1e-3)


def test_unreadable_audio_and_bvh(good):
    (good / "Audio" / "Recording_001.wav").write_bytes(b"RIFF\x00\x00garbage" * 20)
    (good / "Motion" / "Recording_002.bvh").write_bytes(b"\x00\x01 not a bvh")
    (good / "Motion" / "TestSeq001.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")  # no MOTION header
    msg = problems_of(good)
    assert "3 problem(s)" in msg
    assert f"{good / 'Audio' / 'Recording_001.wav'}: unreadable audio" in msg
    assert f"{good / 'Motion' / 'Recording_002.bvh'}: unreadable BVH" in msg and "not a BVH file" in msg
    assert f"{good / 'Motion' / 'TestSeq001.bvh'}: unreadable BVH" in msg and "Frames:" in msg


def test_duplicate_audio_for_one_stem(good):
    write_audio(good / "Audio" / "Recording_001.flac", 1.5)
    msg = problems_of(good)
    assert "several audio files for recording 'Recording_001'" in msg
    assert "Recording_001.flac" in msg and "Recording_001.wav" in msg


def test_missing_folders_and_empty_corpus(tmp_path):
    with pytest.raises(genea.CorpusError, match="corpus folder not found"):
        genea.read_corpus(tmp_path / "nope")
    (tmp_path / "c" / "Audio").mkdir(parents=True)
    with pytest.raises(genea.CorpusError, match="missing folder .*Motion"):
        genea.read_corpus(tmp_path / "c")
    (tmp_path / "c" / "Motion").mkdir()
    with pytest.raises(genea.CorpusError, match="no recordings"):
        genea.read_corpus(tmp_path / "c")


def test_splits_json(good):
    splits = {"train": ["Recording_002"], "val": ["Recording_001"], "test": ["TestSeq001"]}
    (good / "splits.json").write_text(json.dumps(splits))
    c = genea.read_corpus(good)
    assert c.splits == splits
    (good / "splits.json").write_text(json.dumps({"train": ["Recording_002"]}))
    assert genea.read_corpus(good).splits == {"train": ["Recording_002"], "val": [], "test": []}


@pytest.mark.parametrize(
    "content, pattern",
    [
        (
            {"train": ["Recording_001", "Recording_077"], "test": ["Nope"]},
            r"names 2 stem\(s\) that are not in the corpus: \['Nope', 'Recording_077'\]",
        ),
        ({"train": ["Recording_001"], "dev": []}, r"unknown split name\(s\) \['dev'\]"),
        ({"train": ["Recording_001"], "test": ["Recording_001"]}, "'Recording_001' is in both 'train' and 'test'"),
        ({"train": "Recording_001"}, "expected"),
        (["Recording_001"], "expected"),
    ],
)
def test_bad_splits_json(good, content, pattern):
    (good / "splits.json").write_text(json.dumps(content))
    with pytest.raises(genea.CorpusError, match=pattern) as e:
        genea.read_corpus(good)
    assert str(good / "splits.json") in str(e.value)


def test_splits_json_syntax_error(good):
    (good / "splits.json").write_text("{train: [")
    with pytest.raises(genea.CorpusError, match="splits.json: not valid JSON"):
        genea.read_corpus(good)


def test_default_splits_deterministic():
    stems = [f"Recording_{k:03d}" for k in range(1, 24)] + ["TestSeq001", "TestSeq002", "testseq003"]
    shuffled = stems[:]
    random.Random(0).shuffle(shuffled)
    a, b = genea.default_splits(stems), genea.default_splits(shuffled)
    assert a == b
    assert a["test"] == ["TestSeq001", "TestSeq002", "testseq003"]
    assert a["val"] == ["Recording_010", "Recording_020"]  # sorted, every 10th (index 9, 19)
    assert len(a["train"]) == 21 and not set(a["train"]) & set(a["val"])
    assert sorted(a["train"] + a["val"] + a["test"]) == sorted(stems)
