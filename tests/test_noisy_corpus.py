"""scripts/noisy_corpus.py: a corpus copy whose one split's speech is noisy and reverberant, the rest
linked, read by the corpus reader and the evaluation as the original is."""

import json

import numpy as np
import pytest

from cgvu.corpus.genea import read_corpus
from cgvu.speech import audio
from tests.scripts import load_script


def test_one_split_gets_noisy_speech_the_rest_is_linked_and_the_draws_repeat(tiny_corpus, tmp_path):
    build = load_script("noisy_corpus").build
    splits = json.loads((tiny_corpus / "splits.json").read_text())
    split = next(s for s in ("val", "test", "train") if splits.get(s))
    a = build(tiny_corpus, tmp_path / "a", split, 0, (10.0, 20.0), (0.0, 0.5), (0.0, 2.0))
    b = build(tiny_corpus, tmp_path / "b", split, 0, (10.0, 20.0), (0.0, 0.5), (0.0, 2.0))
    assert set(a["recordings"]) == set(splits[split]) and a == b
    for stem, c in a["recordings"].items():
        assert 10.0 <= c["snr_db"] <= 20.0 and 0.0 <= c["rt60_s"] <= 0.5
        clean = audio.load(tiny_corpus / "Audio" / f"{stem}.wav")
        noisy = audio.load(tmp_path / "a" / "Audio" / f"{stem}.wav")
        assert noisy.shape == clean.shape and not np.allclose(noisy, clean, atol=1e-3)
        assert np.array_equal(noisy, audio.load(tmp_path / "b" / "Audio" / f"{stem}.wav"))
    others = [p for p in (tmp_path / "a" / "Audio").iterdir() if p.stem not in a["recordings"]]
    assert all(p.is_symlink() for p in others) and (tmp_path / "a" / "Motion").is_symlink()
    copy, orig = read_corpus(tmp_path / "a"), read_corpus(tiny_corpus)
    assert [r.stem for r in copy.split(split)] == [r.stem for r in orig.split(split)]
    assert json.loads((tmp_path / "a" / "noise_report.json").read_text())["recordings"] == a["recordings"]
    with pytest.raises(SystemExit, match="exists"):
        build(tiny_corpus, tmp_path / "a", split, 0, (10.0, 20.0), (0.0, 0.5), (0.0, 2.0))
    with pytest.raises(SystemExit, match="no split"):
        build(tiny_corpus, tmp_path / "c", "nope", 0, (10.0, 20.0), (0.0, 0.5), (0.0, 2.0))
