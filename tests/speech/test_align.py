"""Word timings: forced alignment of espeak-ng speech, its fall-backs, estimation and recognition."""

import numpy as np
import pytest

from cgvu.speech import align
from cgvu.speech.align import WordTiming, estimate_timings, force_align, recognise, word_timings
from cgvu.speech.audio import AudioError, voiced_intervals
from cgvu.speech.readings import guess_phones
from cgvu.speech.tts import TEST_VOICE, TRAIN_VOICES, Voice, synthesize
from cgvu.speech.words import TranscriptError, Word, tokenize

SR = 16000
PHRASE_A = "The weather is lovely today,"
PHRASE_B = "please open the window!"
GAP_S = 1.0
CMU_PHONES = set("AA AE AH AO AW AY B CH D DH EH ER EY F G HH IH IY JH K L M N NG OW OY P R S SH T TH UH UW V W Y Z ZH".split())


@pytest.fixture(scope="module")
def two_phrases():
    """PHRASE_A, 1.0 s of silence, PHRASE_B: (audio, seconds where PHRASE_B starts, text)."""
    a = synthesize(PHRASE_A, TRAIN_VOICES[0])
    b = synthesize(PHRASE_B, TRAIN_VOICES[0])
    y = np.concatenate([a, np.zeros(int(GAP_S * SR), np.float32), b])
    return y, len(a) / SR + GAP_S, f"{PHRASE_A} {PHRASE_B}"


def check_words(words: list[Word], text: str, duration_s: float):
    assert [w.word for w in words] == tokenize(text)  # one per token, in order, original spelling
    for prev, w in zip(words, words[1:]):
        assert prev.end_s <= w.start_s + 1e-9
    for w in words:
        assert 0 <= w.start_s < w.end_s <= duration_s + 1e-9


def test_alignment_recovers_words_and_the_pause(two_phrases):
    y, b_start_s, text = two_phrases
    wt = word_timings(y, SR, text)
    assert isinstance(wt, WordTiming) and wt.source == "aligned", wt.note
    check_words(wt.words, text, len(y) / SR)
    words = wt.words
    n_a = len(tokenize(PHRASE_A))
    assert words[0].word == "The" and words[n_a - 1].word == "today" and words[n_a].word == "please"
    assert abs(words[n_a - 1].end_s - (b_start_s - GAP_S)) < 0.3  # "today" ends where phrase A does
    assert abs(words[n_a].start_s - b_start_s) < 0.3  # "please" starts after the 1.0 s gap
    assert words[n_a].start_s - words[n_a - 1].end_s > GAP_S - 0.3
    assert force_align(y, SR, text) == words


def test_alignment_at_another_sample_rate(two_phrases):
    y, _, text = two_phrases
    y22 = synthesize(PHRASE_A, TRAIN_VOICES[0], sr=22050)
    words16 = force_align(synthesize(PHRASE_A, TRAIN_VOICES[0]), SR, PHRASE_A)
    words22 = force_align(y22, 22050, PHRASE_A)
    assert words22 is not None and words16 is not None
    assert np.allclose([w.start_s for w in words22], [w.start_s for w in words16], atol=0.05)


@pytest.mark.parametrize("voice", [TEST_VOICE, TRAIN_VOICES[-1]], ids=lambda v: v.name)
def test_alignment_of_held_out_and_fast_voices(voice):
    text = "Remember to lock the door when you leave the house tonight."
    y = synthesize(text, voice)
    words = force_align(y, SR, text)
    assert words is not None
    check_words(words, text, len(y) / SR)


def test_out_of_dictionary_word_is_guessed():
    text = "The zorblax ate my homework."
    y = synthesize(text, TRAIN_VOICES[1])
    wt = word_timings(y, SR, text)
    assert wt.source == "aligned" and "zorblax" in wt.note, wt.note
    check_words(wt.words, text, len(y) / SR)
    assert wt.words[1].end_s - wt.words[1].start_s > 0.2  # a two-syllable word, not squeezed
    assert guess_phones("zorblax") == "Z AO R B L AE K S"
    for word in ["zorblax", "knight", "phoneme", "Café", "rhythm", "xylophone", "queue"]:
        phones = guess_phones(word).split()
        assert phones and set(phones) <= CMU_PHONES, word
    assert guess_phones("日本") == ""


def test_numbers_and_punctuation():
    text = "I paid 105 dollars in 1999 -- didn't I?"
    y = synthesize(text, Voice("en-us", 170, 50))  # espeak-ng says "nineteen hundred ninety nine"
    wt = word_timings(y, SR, text)
    assert wt.source == "aligned", wt.note
    check_words(wt.words, text, len(y) / SR)
    assert [w.word for w in wt.words][2:6] == ["105", "dollars", "in", "1999"]


def test_mismatched_text_is_estimated_with_a_note(two_phrases):
    y, _, _ = two_phrases
    wrong = "Nobody expected the little team to win the championship."
    assert force_align(y, SR, wrong) is None
    wt = word_timings(y, SR, wrong)
    assert wt.source == "estimated" and "alignment failed" in wt.note and "does not match" in wt.note
    check_words(wt.words, wrong, len(y) / SR)


def test_other_language_is_estimated():
    y = synthesize("Ich habe heute leider keine Zeit, weil ich noch arbeiten muss.", Voice("de"))
    text = "I have no time today because I still have to work."
    wt = word_timings(y, SR, text)
    assert wt.source == "estimated" and wt.note
    check_words(wt.words, text, len(y) / SR)
    wt = word_timings(y, SR, "今日は時間がありません")  # not Latin letters: cannot be aligned
    assert wt.source == "estimated" and "no pronunciation" in wt.note
    assert len(wt.words) == 1


def test_estimate_covers_only_voiced_audio(two_phrases):
    y, b_start_s, text = two_phrases
    words = estimate_timings(y, SR, text)
    check_words(words, text, len(y) / SR)
    iv = voiced_intervals(y, SR)
    for w in words:  # each word lies wholly inside one voiced interval
        assert np.any((iv[:, 0] <= w.start_s + 1e-9) & (w.end_s <= iv[:, 1] + 1e-9)), w
    gap = (b_start_s - GAP_S + 0.1, b_start_s - 0.1)
    assert not any(w.start_s < gap[1] and w.end_s > gap[0] for w in words)
    assert words[len(tokenize(PHRASE_A))].start_s > gap[0]  # phrase B's words after the gap
    assert estimate_timings(y, SR, "!?") == []


def test_recognition_without_text(two_phrases):
    y, _, _ = two_phrases
    wt = word_timings(y, SR)
    assert wt.source == "recognised" and wt.words and "recognised" in wt.note
    assert wt.words == recognise(y, SR)
    for w in wt.words:
        assert w.word.isascii() and not align._is_filler(w.word) and "(" not in w.word
        assert 0 <= w.start_s < w.end_s <= len(y) / SR + 1e-9


def test_given_words_are_validated(two_phrases):
    y, _, _ = two_phrases
    given = [Word("hello", 0.1, 0.5), Word("world", 0.6, 1.0)]
    wt = word_timings(y, SR, text="ignored when words are given", words=given)
    assert wt.source == "given" and wt.words == given
    with pytest.raises(TranscriptError, match="past the end"):
        word_timings(y, SR, words=[Word("late", 1.0, len(y) / SR + 5.0)])


def test_bad_audio_and_empty_text():
    with pytest.raises(AudioError, match="silent"):
        word_timings(np.zeros(SR, np.float32), SR, "hello world")
    y = synthesize("hello world", TRAIN_VOICES[0])
    wt = word_timings(y, SR, "...")
    assert wt.source == "estimated" and wt.words == [] and "no words" in wt.note
    with pytest.raises(ValueError, match="source"):
        WordTiming([], "made-up")


def test_parse_maps_multiword_readings_back_to_tokens():
    readings = [[("i",)], [("one", "hundred", "five"), ("one", "hundred", "and", "five")], [("dollars",)]]
    assert align._parse(["i", "one", "hundred", "and", "five", "dollars"], readings) == [(0, 0), (1, 4), (5, 5)]
    assert align._parse(["i", "one", "hundred", "dollars"], readings) is None


def test_alignment_does_not_depend_on_what_was_aligned_before():
    """One decoder per process: its feature state must not carry over between utterances."""
    from cgvu.speech import align, tts

    a_text, b_text = "the weather is lovely today", "seven green bottles hanging on the wall"
    a = tts.synthesize(a_text, tts.TRAIN_VOICES[0])
    b = tts.synthesize(b_text, tts.TEST_VOICE)
    first = align.force_align(a, 16000, a_text)
    align.force_align(b, 16000, b_text)
    align.force_align(b, 16000, b_text)
    again = align.force_align(a, 16000, a_text)
    assert first is not None and first == again
