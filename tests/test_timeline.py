"""cgvu.timeline: the one frame rule (frame i is time i / 20 s; a span [a, b) covers the frames whose
time lies in it), the sample-to-frame count, and the look-ahead padding of the speech features."""

import numpy as np
import pytest

from cgvu import timeline
from cgvu.speech import words as words_mod
from cgvu.speech.words import Word


def test_sample_count_rule():
    assert timeline.FPS == 20
    assert timeline.n_frames(16000, 16000) == 20 and timeline.n_frames(15999, 16000) == 19
    assert timeline.n_frames(44100, 44100) == 20 and timeline.n_frames(44099, 44100) == 19
    assert timeline.n_frames(0, 16000) == 0


@pytest.mark.parametrize(
    "t, first, last",
    [(0.0, 0, 0), (0.05, 1, 1), (0.051, 2, 1), (0.8, 16, 16), (0.7999999999, 16, 15), (0.8 - 1e-15, 16, 16), (1.02, 21, 20)],
)
def test_frames_at_a_time(t, first, last):
    assert timeline.first_frame_at(t) == first and timeline.last_frame_at(t) == last
    assert isinstance(timeline.first_frame_at(t), int)


def test_frames_at_many_times_are_arrays():
    t = np.array([0.0, 0.8, 0.8 + 1e-12, 0.81])
    np.testing.assert_array_equal(timeline.first_frame_at(t), [0, 16, 16, 17])
    np.testing.assert_array_equal(timeline.last_frame_at(t), [0, 16, 16, 16])


def test_span_covers_the_frames_a_word_covers():
    # the worked example: "deep" from 0.40 to 0.80 s covers frames 8..15, and frame_word_index agrees
    assert timeline.frame_span(0.40, 0.80) == (8, 16)
    ws = [Word("deep", 0.40, 0.80), Word("breath", 0.80, 1.13)]
    idx = words_mod.frame_word_index(ws, 30)
    a, b = timeline.frame_span(0.80, 1.13)
    assert set(np.flatnonzero(idx == 0)) == set(range(8, 16))
    assert set(np.flatnonzero(idx == 1)) == set(range(a, b)) == set(range(16, 23))


def test_frame_times_and_duration():
    np.testing.assert_allclose(timeline.frame_times(4), [0, 0.05, 0.1, 0.15])
    assert timeline.duration_s(30) == 1.5


def test_pad_speech_appends_silence_for_the_look_ahead():
    mel = np.arange(5 * 27, dtype=np.float32).reshape(5, 27)
    wf = np.ones((5, 32), np.float32)
    sil = np.full(27, -3.0, np.float32)
    m, w = timeline.pad_speech(mel, wf, 20, sil)
    assert m.shape == (5 + 19, 27) and w.shape == (5 + 19, 32) == (5 + timeline.speech_padding(20), 32)
    assert m.dtype == np.float32 and w.dtype == np.float32
    np.testing.assert_array_equal(m[:5], mel)
    np.testing.assert_array_equal(m[5:], np.broadcast_to(sil, (19, 27)))
    assert (w[5:] == 0).all() and (w[:5] == 1).all()
