"""cgvu.speech.words: GENEA JSON and Praat TextGrid transcripts, validation, and the word-to-frame rule."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cgvu.speech import words as W
from cgvu.speech.words import Word

SHORT_TEXTGRID = '''File type = "ooTextFile"
Object class = "TextGrid"

0
2.5
<exists>
2
"IntervalTier"
"phones"
0
2.5
1
0
2.5
"x"
"IntervalTier"
"Words"
0
2.5
4
0
0.3
""
0.3
1.25
"hello"
1.25
2.0
"say ""hi"""
2.0
2.5
""
'''


def test_genea_json_jeremy_howard(genea_format):
    ws = W.read_genea_json(genea_format / "jeremy_howard.json")
    assert len(ws) == 77
    assert ws[0] == Word("deep", 0.4, 0.8)
    assert ws[-1].end_s <= 26.0
    assert all(a.start_s <= b.start_s for a, b in zip(ws, ws[1:]))
    W.validate(ws, "jeremy_howard", duration_s=26.0)
    # the words are the plain transcript's words (the JSON words carry punctuation, e.g. "do.")
    plain = W.tokenize(W.read_plain_text(genea_format / "jeremy_howard.txt"))
    assert [t.lower() for w in ws for t in W.tokenize(w.word)] == [p.lower() for p in plain]


def test_genea_json_round_trip(tmp_path):
    ws = [Word("deep", 0.4, 0.8), Word("learning", 0.8, 1.3), Word("it's", 1.5, 1.75)]
    path = W.write_genea_json(tmp_path / "t.json", ws)
    data = json.loads(path.read_text())
    assert data[0]["alternatives"][0]["words"][0] == {"start_time": "0.400s", "end_time": "0.800s", "word": "deep"}
    assert W.read_genea_json(path) == ws
    assert W.read_transcript(path) == ws


def test_genea_json_variants(make_file):
    """The raw Google wrapper {"results": [...]}, camelCase keys, and plain-number times."""
    payload = {
        "results": [
            {
                "alternatives": [
                    {
                        "words": [
                            {"startTime": "0s", "endTime": "0.5s", "word": "a"},
                            {"start_time": 0.5, "end_time": 1, "word": "b"},
                        ]
                    }
                ]
            }
        ]
    }
    assert W.read_genea_json(make_file("g.json", json.dumps(payload))) == [Word("a", 0.0, 0.5), Word("b", 0.5, 1.0)]


@pytest.mark.parametrize(
    "payload, field",
    [
        (
            [
                {
                    "alternatives": [
                        {
                            "words": [
                                {"start_time": "0.1s", "end_time": "0.2s", "word": "a"},
                                {"start_time": "abc", "end_time": "0.4s", "word": "b"},
                            ]
                        }
                    ]
                }
            ],
            "result 0, word 1 start_time",
        ),
        ([{"alternatives": [{"words": [{"start_time": "0.1s", "word": "a"}]}]}], "result 0, word 0 end_time"),
        ([{"alternatives": [{"words": [{"start_time": "0.1s", "end_time": "0.2s"}]}]}], "result 0, word 0"),
        ([{"alternatives": [{"words": []}]}, {"nope": []}], "result 1 has no alternatives"),
        ([{"alternatives": []}], "result 0 has no alternatives"),
        ({"words": []}, "expected a JSON list"),
        ([{"alternatives": [{"words": [{"start_time": "-1s", "end_time": "0.2s", "word": "a"}]}]}], "start_time"),
        ([{"alternatives": [{"words": [{"start_time": True, "end_time": "0.2s", "word": "a"}]}]}], "start_time"),
    ],
)
def test_malformed_json_names_file_and_field(make_file, payload, field):
    path = make_file("bad.json", json.dumps(payload))
    with pytest.raises(W.TranscriptError) as e:
        W.read_genea_json(path)
    assert str(path) in str(e.value) and field in str(e.value), str(e.value)


def test_invalid_json_syntax(make_file):
    path = make_file("broken.json", '[{"alternatives": [')
    with pytest.raises(W.TranscriptError, match=r"broken\.json: not valid JSON"):
        W.read_genea_json(path)


def test_textgrid_round_trip(tmp_path):
    ws = [Word("hello", 0.25, 0.7), Word('say "hi"', 0.7, 1.125), Word("again", 1.5, 2.0)]
    path = W.write_textgrid(tmp_path / "t.TextGrid", ws, duration_s=2.5)
    text = path.read_text()
    assert "intervals [1]:" in text and 'text = "say ""hi"""' in text  # long format, quotes doubled
    assert W.read_textgrid(path) == ws
    assert W.read_transcript(path) == ws


def test_textgrid_short_format_and_tier_choice(make_file):
    path = make_file("short.TextGrid", SHORT_TEXTGRID)
    assert W.read_textgrid(path) == [Word("hello", 0.3, 1.25), Word('say "hi"', 1.25, 2.0)]  # tier "Words"
    assert W.read_textgrid(path, tier="phones") == [Word("x", 0.0, 2.5)]
    with pytest.raises(W.TranscriptError, match="no tier named 'nope'"):
        W.read_textgrid(path, tier="nope")


def test_textgrid_utf16(tmp_path):
    path = tmp_path / "u16.TextGrid"
    path.write_bytes(SHORT_TEXTGRID.replace("hello", "héllo").encode("utf-16"))
    assert W.read_textgrid(path)[0] == Word("héllo", 0.3, 1.25)


@pytest.mark.parametrize(
    "text, pattern",
    [
        ("just some text\n", "not a Praat TextGrid"),
        ('File type = "ooTextFile"\nObject class = "TextGrid"\n0\n1\n<exists>\n0\n', "no tiers"),
        (SHORT_TEXTGRID.split('"Words"')[0] + '"Words"\n0\n2.5\n4\n0\n0.3\n', "malformed"),
    ],
)
def test_textgrid_malformed(make_file, text, pattern):
    path = make_file("bad.TextGrid", text)
    with pytest.raises(W.TranscriptError, match=pattern) as e:
        W.read_textgrid(path)
    assert str(path) in str(e.value)


def test_unknown_transcript_extension(make_file):
    with pytest.raises(W.TranscriptError, match="unknown transcript format"):
        W.read_transcript(make_file("t.srt", "1"))


def test_frame_word_index_worked_example():
    """The docstring's example: "deep" 0.40-0.80 s covers frames 8..15; frame 16 (0.80 s) belongs to
    the next word if one starts there, otherwise to none."""
    deep = Word("deep", 0.4, 0.8)
    idx = W.frame_word_index([deep], 20)
    assert idx.dtype == np.int64 and idx.shape == (20,)
    assert idx.tolist() == [-1] * 8 + [0] * 8 + [-1] * 4
    idx = W.frame_word_index([deep, Word("learning", 0.8, 1.3)], 30)
    assert idx.tolist() == [-1] * 8 + [0] * 8 + [1] * 10 + [-1] * 4
    # a gap between words and a word shorter than a frame
    idx = W.frame_word_index([Word("a", 0.0, 0.1), Word("b", 0.32, 0.34), Word("c", 0.5, 0.6)], 14)
    assert idx.tolist() == [0, 0, -1, -1, -1, -1, -1, -1, -1, -1, 2, 2, -1, -1]
    assert W.frame_word_index([], 5).tolist() == [-1] * 5


def test_frame_word_index_on_real_transcript(genea_format):
    ws = W.read_genea_json(genea_format / "jeremy_howard.json")
    idx = W.frame_word_index(ws, 520)  # 26 s at 20 fps, like the BVH files
    assert idx[8] == 0 and idx[16] == 1 and idx[0] == -1
    covered = {int(k) for k in idx if k >= 0}
    assert max(covered) == 76
    for k, w in enumerate(ws):  # every word of at least one frame's length gets its frames
        frames = np.flatnonzero(idx == k)
        if frames.size:
            assert frames[0] / 20 >= w.start_s - 1e-9 and frames[-1] / 20 < w.end_s


@pytest.mark.parametrize(
    "ws, kwargs, pattern",
    [
        ([Word("a", 0.0, 0.5), Word("b", 0.5, 1.5)], {"duration_s": 1.0}, "past the end of the audio"),
        ([Word("a", 0.5, 0.6), Word("b", 0.2, 0.3)], {}, "starts before the previous word"),
        ([Word("a", -0.1, 0.3)], {}, "start -0.1"),
        ([Word("a", 0.5, 0.4)], {}, "end 0.4"),
        ([Word("a", float("nan"), 0.4)], {}, "start nan"),
        ([Word("", 0.1, 0.4)], {}, "empty"),
    ],
)
def test_validate_rejects(ws, kwargs, pattern):
    with pytest.raises(W.TranscriptError, match=pattern) as e:
        W.validate(ws, "src.json", **kwargs)
    assert "src.json" in str(e.value)


def test_validate_accepts_within_tolerance():
    ws = [Word("a", 0.0, 1.2)]
    assert W.validate(ws, "s", duration_s=1.0) == ws  # 0.2 s over, tolerance 0.25 s
    with pytest.raises(W.TranscriptError):
        W.validate(ws, "s", duration_s=1.0, tolerance_s=0.1)


def test_plain_text_helpers(make_file):
    assert W.read_plain_text(make_file("p.txt", "  Hello,\n world!  \n")) == "Hello, world!"
    assert W.tokenize("It's a test, isn't it? 42!") == ["It's", "a", "test", "isn't", "it", "42"]
    with pytest.raises(W.TranscriptError, match="empty"):
        W.read_plain_text(make_file("e.txt", " \n "))
    with pytest.raises(W.TranscriptError, match="UTF-8"):
        W.read_plain_text(make_file("b.txt", b"\xff\xfe\xfa"))
