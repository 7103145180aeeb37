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
