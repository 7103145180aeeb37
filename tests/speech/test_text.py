"""The word model: LeanBert (no transformers at run time) gives transformers' BertModel numbers bit
for bit, tokenises as its fast tokenizer does, and other folders fall back to transformers."""

import shutil

import numpy as np
import pytest
import torch

from cgvu.speech import text

TRANSCRIPT = (
    "So when we talk about the future of this city, we have to think about everyone who lives "
    "here: the people who build it every day, the ones who teach our children in 1999 and "
    "the ones who keep us safe. Unbelievably, x-rays aren't what they're cracked up to be!"
)


@pytest.fixture(scope="module")
def folder():
    return text.default_model_path()


def test_lean_bert_is_transformers_bert_bit_for_bit(folder):
    lean, hf = text._load(folder), text._load(folder, lean=False)
    assert isinstance(lean, text.LeanBert) and isinstance(hf, text._HFBert)
    words = TRANSCRIPT.split()
    assert [lean.pieces(w) for w in words] == [hf.pieces(w) for w in words]
    assert (lean.cls_token_id, lean.sep_token_id, lean.unk_token_id) == (hf.cls_token_id, hf.sep_token_id, hf.unk_token_id)
    ids = [lean.cls_token_id, *[i for w in words for i in lean.pieces(w)], lean.sep_token_id]
    with torch.inference_mode():
        assert torch.equal(lean(ids), hf(ids))


def test_whole_transcripts_encode_the_same_either_way(folder, monkeypatch):
    words = (TRANSCRIPT + " ") * 12  # ~600 sub-word tokens: several overlapping chunks
    words = words.split()
    lean = text.encode_words(words, folder)
    real = text._load
    monkeypatch.setattr(text, "_load", lambda path, lean=True: real(path, lean=False))
    hf = text.encode_words(words, folder)
    assert lean.shape == (len(words), 384) and np.array_equal(lean, hf)


def test_a_folder_lean_bert_cannot_run_goes_through_transformers(folder, tmp_path):
    copy = tmp_path / "bert"
    shutil.copytree(folder, copy)
    (copy / "tokenizer.json").unlink()  # the slow vocab.txt tokenizer only
    assert not text.LeanBert.usable(str(copy))
    enc = text._load(str(copy))
    assert isinstance(enc, text._HFBert) and enc.pieces("hello") == text._load(folder).pieces("hello")


def test_phrase_features_hold_each_phrases_mean_over_its_whole_span():
    """A pause of >= 0.5 s ends a phrase; each frame from a phrase's first word to its last word's
    end, short pauses included, holds the mean of its words' vectors; other frames are zero."""
    from cgvu.speech.words import Word

    words = [Word("a", 0.0, 0.3), Word("b", 0.5, 0.9), Word("c", 1.4, 1.6), Word("d", 2.5, 3.0)]  # gaps .2, .5, .9
    vecs = np.array([[1.0, 0.0], [3.0, 2.0], [5.0, 5.0], [7.0, 1.0]], np.float32)
    assert text.phrase_ids(words).tolist() == [0, 0, 1, 2]
    got = text.phrase_features(vecs, words, 70)
    want = np.zeros((70, 2), np.float32)
    want[0:18] = [2.0, 1.0]  # 0.0-0.9 s: "a b", the 0.2 s pause between them included
    want[28:32] = [5.0, 5.0]  # 1.4-1.6 s
    want[50:60] = [7.0, 1.0]  # 2.5-3.0 s
    np.testing.assert_array_equal(got, want)
    both = text.frame_features(vecs, words, 70, phrases=True)
    assert both.shape == (70, 4)
    np.testing.assert_array_equal(both[:, :2], text.frame_features(vecs, words, 70))
    np.testing.assert_array_equal(both[:, 2:], want)
    assert not both[6:10, :2].any() and both[6:10, 2:].all()  # the short pause: no word, but the phrase
    assert text.phrase_features(np.zeros((0, 2), np.float32), [], 5).shape == (5, 2)


def test_a_phrase_longer_than_the_cap_is_split_at_its_longest_pauses():
    """Fluent speech that never pauses for 0.5 s is cut at its longest pauses into phrases of at
    most MAX_PHRASE_S; shorter phrases (every phrase of the training corpus) stay as they are."""
    from cgvu.speech.words import Word

    # 30 words of 0.8 s, 0.1 s apart, except a 0.3 s pause after word 9 and 0.2 s after word 19
    starts, t = [], 0.0
    for i in range(30):
        starts.append(t)
        t += 0.8 + (0.3 if i == 9 else 0.2 if i == 19 else 0.1)
    words = [Word(f"w{i}", s, s + 0.8) for i, s in enumerate(starts)]
    ids = text.phrase_ids(words)
    assert ids.tolist() == [0] * 10 + [1] * 10 + [2] * 10  # 28 s: cut after word 9, then after 19
    spans = [words[np.flatnonzero(ids == k)[-1]].end_s - words[np.flatnonzero(ids == k)[0]].start_s for k in range(3)]
    assert max(spans) <= text.MAX_PHRASE_S
    assert text.phrase_ids(words, max_s=100.0).tolist() == [0] * 30  # no cap: one phrase
    short = words[:12]  # 11.3 s: below the cap, one phrase
    assert text.phrase_ids(short).tolist() == [0] * 12
    assert text.phrase_ids([Word("long", 0.0, 20.0)]).tolist() == [0]  # one word: nothing to split
