"""cgvu.speech.prealign: the text aligned in a child process (the cold CLI's start-up), used only
when it aligned exactly the samples the pipeline read; anything else falls back to aligning here."""

import numpy as np
import pytest

from cgvu.speech import audio, prealign
from cgvu.speech.align import word_timings
from cgvu.speech.tts import TRAIN_VOICES, synthesize

TEXT = "The weather is lovely today, please open the window!"


@pytest.fixture(scope="module")
def speech_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("prealign") / "speech.wav"
    return audio.write_wav(path, synthesize(TEXT, TRAIN_VOICES[0]), audio.SAMPLE_RATE)


def test_the_child_aligns_as_the_pipeline_does(speech_file):
    job = prealign.start(speech_file, TEXT)
    y, _ = audio.load_speech(speech_file, audio.SAMPLE_RATE)  # what the pipeline reads
    got = job.result(y, TEXT)
    want = word_timings(y, audio.SAMPLE_RATE, text=TEXT, check=False)
    assert got is not None and job.seconds > 0
    assert (got.words, got.source, got.note) == (want.words, want.source, want.note)
    assert got.source == "aligned" and len(got.words) == 9
    assert job.result(y, TEXT) is got  # asked again: the same answer, the child is not run twice


def test_other_samples_a_failed_child_or_a_long_text_give_none(speech_file, tmp_path):
    job = prealign.start(speech_file, TEXT)
    y, _ = audio.load_speech(speech_file, audio.SAMPLE_RATE)
    other = y.copy()
    other[100] += np.float32(1e-3)  # one sample differs: not the speech the child aligned
    assert job.result(other, TEXT) is None and job.result(y, TEXT + " ") is None
    assert job.result(y, TEXT) is not None
    missing = prealign.start(tmp_path / "nope.wav", TEXT)  # the child fails: the pipeline aligns and reports
    assert missing is not None and missing.result(y, TEXT) is None
    assert prealign.start(speech_file, "word " * (prealign.MAX_TEXT_BYTES // 5 + 1)) is None


def test_the_pipeline_uses_the_childs_words_and_makes_the_same_gestures(speech_file, tmp_path):
    from cgvu.pipeline import GenerationRequest, Pipeline
    from tests.random_model import random_checkpoint

    pipe = Pipeline(random_checkpoint(tmp_path / "model.pt"))
    req = GenerationRequest(audio=speech_file, text=TEXT, samples=2, seed=3, check_text=False)
    here = pipe.generate(req)
    child = pipe.generate(req, prealigned=prealign.start(speech_file, TEXT))
    assert "alignment_in_child" in child.timings_s and "alignment_in_child" not in here.timings_s
    assert child.words == here.words and child.words_source == here.words_source == "aligned"
    for a, b in zip(here.samples, child.samples):
        np.testing.assert_array_equal(a.pose, b.pose)
    wrong = pipe.generate(req, prealigned=prealign.start(speech_file, "something else entirely was said"))
    assert wrong.words == here.words and "alignment_in_child" not in wrong.timings_s  # its words do not fit: aligned here


def test_with_a_child_aligning_the_pipeline_builds_the_aligner_only_if_it_aligns_itself(speech_file, tmp_path):
    from cgvu.pipeline import GenerationRequest, Pipeline
    from cgvu.speech import align
    from tests.random_model import random_checkpoint

    ckpt = random_checkpoint(tmp_path / "model.pt")
    align._aligner.cache_clear()
    pipe = Pipeline(ckpt, preload_aligner=False)  # what generate_to_dir does when a child aligns
    assert align._aligner.cache_info().currsize == 0
    req = GenerationRequest(audio=speech_file, text=TEXT, samples=1, seed=0, check_text=False)
    used = pipe.generate(req, prealigned=prealign.start(speech_file, TEXT))
    assert "alignment_in_child" in used.timings_s and align._aligner.cache_info().currsize == 0
    other = pipe.generate(req, prealigned=prealign.start(speech_file, "something else entirely was said"))
    assert other.words == used.words and align._aligner.cache_info().currsize == 1  # built when needed
    align._aligner.cache_clear()
    Pipeline(ckpt)
    assert align._aligner.cache_info().currsize == 1  # by default it is built with the model
