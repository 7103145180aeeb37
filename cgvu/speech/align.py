"""Word timings for speech: given, forced-aligned to a transcript, estimated, or recognised.

``word_timings`` is the one entry point; it says where the timings came from (``WordTiming.source``,
one of ``cgvu.speech.words.WORDS_SOURCES``) and, in ``note``, why when it had to fall back:

1. ``given``: timed words the caller already has (a GENEA JSON / TextGrid), checked against the audio.
2. ``aligned``: forced alignment of a plain transcript with pocketsphinx (en-us acoustic model and
   CMU dictionary bundled in its wheel; nothing is downloaded).
   The recogniser (Whisper, ``cgvu.speech.asr``) then listens to up to ``CHECK_WINDOWS`` stretches of about
   ``CHECK_WINDOW_S`` seconds and compares what it hears with the aligned words there; when more
   than ``MISMATCH_WER`` of them differ, the note says that the text does not match the speech
   (the timings are still used: the user's text is the user's choice).
3. When alignment fails, the recogniser hears the whole clip and the text's tokens take the times
   of the recognised words they match (``timings_from_recognition``; tokens in between share the
   gaps); still ``aligned``, and the note says so. When too few tokens match
   (``MIN_MATCHED_FRACTION``), the text is not what was said: ``estimated``, the words are spread
   over the voiced stretches of the audio in proportion to their lengths. Always available for
   non-silent audio.
4. ``recognised``: no text at all: Whisper tiny.en (``cgvu.speech.asr``; word error rates in
   docs/speech.md).

Conventions. Times are seconds from the start of the audio. pocketsphinx works at 16 kHz and 100
frames/s: frame ``k`` starts at ``k / 100`` s, and a word over frames ``a..b`` (inclusive) becomes
``Word(start_s=a/100, end_s=(b+1)/100)``. Returned words follow the text's tokens
(``cgvu.speech.words.tokenize``) one to one, in order, with the text's own spelling ("Hello," -> "Hello").

How the transcript becomes a grammar. Each token gets one or more *readings*, each a sequence of
dictionary words: "hello" -> [hello]; "42" -> [forty two]; "1999" -> [nineteen ninety nine],
[nineteen hundred ninety nine], [one thousand nine hundred (and) ninety nine]; "GPT" ->
[g p t] and a letter-to-sound guess. The readings form a finite-state grammar (one path per
reading, optional silences and noises between words, pronunciation variants like ``the(2)``
allowed), which pocketsphinx searches with very wide beams (``ALIGN_BEAMS``) over the whole clip at
once, after a faint fixed-seed dither (``DITHER_REL``; digital silence otherwise breaks long clips).
Words not in the dictionary are added to it with the rule-based guess of
``cgvu.speech.readings.guess_phones``. Measured
on espeak-ng speech (2 shared CPU cores): ~55 ms for a 3 s sentence, 6-10 s for a 230 s clip.

Known limitation: a short word right after a pause ("I", "The", "Can") is sometimes put before the
pause, straight after the previous word (up to ~0.7 s early; seen with the accented test voice).

Rejecting a bad alignment. With wide beams a wrong transcript usually still "aligns" (most of the
wrong sentence pairs we tried). Such an alignment is rejected when most of the voiced audio went into
silences (``MAX_VOICED_SILENCE_FRACTION``), or when its *match score* is below ``MIN_MATCH_SCORE``:
the mean acoustic score per word frame (pocketsphinx scores are relative to the best senone of each
frame, in log base 1.0001 units, shifted by 10 bits) minus ``SILENCE_WEIGHT`` times the share of
voiced audio aligned to silence. The constants were calibrated on espeak-ng speech; a transcript
that covers only part of the speech may therefore be rejected too, which is the safe side.

pocketsphinx and PortAudio: ``from pocketsphinx import Decoder`` works without PortAudio (checked with
pocketsphinx 5.1.1); only ``pocketsphinx.AudioFile``/live capture imports ``sounddevice``, which we
never use. The decoders are built once per process and guarded by locks (they are not thread-safe).
"""

from __future__ import annotations

import functools
import logging
import re
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from cgvu.speech import asr
from cgvu.speech.audio import SAMPLE_RATE, AudioError, check_not_silent, duration_s, resample, voiced_intervals
from cgvu.speech.readings import token_readings
from cgvu.speech.words import WORDS_SOURCES, Word, tokenize, validate

log = logging.getLogger(__name__)

PS_SAMPLE_RATE = 16000  # the bundled en-us acoustic model is trained on 16 kHz speech
PS_FPS = 100  # pocketsphinx frame rate (10 ms shift)
# Digital silence (exact zeros, as between synthesised phrases) gives degenerate log-energy features
# that skew the utterance's cepstral mean: a 232 s espeak-ng clip with 0.4 s zero gaps did not align
# with beams from 1e-80 to 1e-200, and aligned in 8 s once noise 70 dB below the peak was added.
DITHER_REL = 3e-4
# Very wide beams: pocketsphinx's defaults prune the right path on long audio, and the 1e-80 of
# the recipe verified for pocketsphinx 5.1.1 still lost it on 1 of 120 espeak-ng sentences (20 of 120 without the dither above);
# 1e-200 lost none. Scores are relative to the best *active* senone, so MIN_MATCH_SCORE below holds
# for these beams only: recalibrate it if they change.
ALIGN_BEAMS = dict(beam=1e-200, wbeam=1e-200, pbeam=1e-200, maxhmmpf=-1)  # -1: no cap on HMMs/frame
# Rejecting wrong transcripts (module docstring). match score = acoustic score per word frame
# - SILENCE_WEIGHT x (share of the voiced audio aligned to silence). Calibrated on espeak-ng speech
# (32 sentences, 9 voices): all 192 right transcripts passed, 3 of 288 wrong ones too. Real speech
# fits the acoustic model better than formant synthesis, so right transcripts should score higher.
MIN_MATCH_SCORE = -58.0
SILENCE_WEIGHT = 40.0
MAX_VOICED_SILENCE_FRACTION = 0.35  # right transcripts: <= 0.19 on espeak-ng speech
FILLER_RE = re.compile(r"^(<.*>|\[.*\]|\+\+.*\+\+|\(NULL\))$")  # <sil>, </s>, [NOISE], ++NOISE++, (NULL)
VARIANT_RE = re.compile(r"\(\d+\)$")  # "the(2)" -> "the"
# Checking given text against the speech (module docstring, 2). Decisions: at most 3 stretches of
# ~10 s (start, middle, end) are heard, so the cost stays bounded (on one core about 0.5 s for
# 10 s of speech and a few seconds for 10 minutes; no word timestamps are asked for); a text
# counts as not matching when the word error rate of what is heard against it exceeds 0.5
# (Whisper tiny.en, scripts/measure_asr.py: 0.02 on a neural voice, 0.15-0.21 on espeak-ng
# training voices, 0.42 on the unseen one; an unrelated text in the tests: above 0.7).
CHECK_WINDOWS = 3
CHECK_WINDOW_S = 10.0
CHECK_WORKERS = 2  # windows heard at once (check_text), CHECK_THREADS CPU threads each
CHECK_THREADS = 1
MISMATCH_WER = 0.5
MIN_MATCHED_FRACTION = 0.5  # alignment fallback: at least half the tokens must be heard


@dataclass
class WordTiming:
    """Timed words plus where they came from (``source`` in ``cgvu.speech.words.WORDS_SOURCES``) and a
    human-readable ``note`` (e.g. why they had to be estimated)."""

    words: list[Word]
    source: str
    note: str = ""
    details: dict = field(default_factory=dict)  # e.g. {"score_per_frame": -31.2, "guessed": ["zorblax"]}

    def __post_init__(self):
        if self.source not in WORDS_SOURCES:
            raise ValueError(f"source must be one of {WORDS_SOURCES}, got {self.source!r}")


# ----------------------------------------------------------------------------------------------
# the pocketsphinx alignment decoder (one per process)
# ----------------------------------------------------------------------------------------------
_align_lock = threading.Lock()
_GUESSED: set[str] = set()  # words this process added to the aligner's dictionary (guarded by _align_lock)


def _quiet_config() -> dict:
    return dict(samprate=PS_SAMPLE_RATE, loglevel="FATAL")  # our own logging reports what matters


@functools.lru_cache(maxsize=1)
def _aligner():
    """Decoder for alignment: acoustic model + dictionary, no language model (~0.1 s to build)."""
    from pocketsphinx import Decoder  # does not import sounddevice (see module docstring)

    return Decoder(lm=None, bestpath=False, **ALIGN_BEAMS, **_quiet_config())


def preload() -> None:
    """Build the alignment decoder now (once per process, ~0.1-1 s)."""
    with _align_lock:
        _aligner()


def _pcm16(y: np.ndarray, sr: int) -> bytes:
    """(n_samples,) float audio at ``sr`` -> 16 kHz little-endian int16 bytes (clipped, not wrapped),
    with a fixed-seed dither of ``DITHER_REL`` x peak added (see its comment; deterministic)."""
    y = np.asarray(y, dtype=np.float32)
    if y.ndim != 1:
        raise ValueError(f"audio must be mono (n_samples,), got shape {y.shape}")
    if sr != PS_SAMPLE_RATE:
        y = resample(y, sr, PS_SAMPLE_RATE)
    peak = float(np.abs(y).max()) if y.size else 0.0
    y = y + np.random.default_rng(0).normal(0.0, DITHER_REL * peak, y.shape).astype(np.float32)
    return (np.clip(y, -1.0, 1.0) * 32767.0).astype("<i2").tobytes()


def _is_filler(word: str) -> bool:
    return bool(FILLER_RE.match(word))


def _base(word: str) -> str:
    return VARIANT_RE.sub("", word)


# ----------------------------------------------------------------------------------------------
# Forced alignment
# ----------------------------------------------------------------------------------------------


def _grammar(readings: list[list[tuple[str, ...]]]) -> tuple[list[tuple], int]:
    """FSG transitions (from, to, prob, word): token k spans states S_k -> S_{k+1}, one chain of
    states per reading. Returns (transitions, final state)."""
    transitions, n_states, cur = [], 1, 0
    for alts in readings:
        end = n_states
        n_states += 1
        for alt in alts:
            state = cur
            for i, w in enumerate(alt):
                if i == len(alt) - 1:
                    nxt = end
                else:
                    nxt, n_states = n_states, n_states + 1
                transitions.append((state, nxt, 1.0 / len(alts), w))
                state = nxt
        cur = end
    return transitions, cur


def _parse(words: list[str], readings: list[list[tuple[str, ...]]]) -> list[tuple[int, int]] | None:
    """Split the decoded word sequence back into tokens: (first, last) word index per token, or
    None when the words are not a sequence of the tokens' readings. Dynamic programme over
    positions (iterative: transcripts can have thousands of tokens)."""
    reach = [{0: -1}]  # reach[k][pos]: start position of token k-1 on a parse reaching pos
    for alts in readings:
        nxt = {}
        for pos in reach[-1]:
            for alt in alts:
                if tuple(words[pos : pos + len(alt)]) == alt:
                    nxt.setdefault(pos + len(alt), pos)
        if not nxt:
            return None
        reach.append(nxt)
    if len(words) not in reach[-1]:
        return None
    spans, end = [], len(words)
    for k in range(len(readings), 0, -1):
        start = reach[k][end]
        spans.append((start, end - 1))
        end = start
    return spans[::-1]


def _decode(dec, pcm: bytes, readings) -> list[tuple[str, int, int, float]] | None:
    """Run the grammar of ``readings`` over ``pcm``: [(word, first frame, last frame, ascore)] or None."""
    transitions, final = _grammar(readings)
    dec.add_fsg("cgvu_align", dec.create_fsg("cgvu_align", 0, final, transitions))
    dec.activate_search("cgvu_align")
    dec.start_utt()
    dec.process_raw(pcm, full_utt=True)
    dec.end_utt()
    segs = dec.seg()
    return None if segs is None else [(s.word, s.start_frame, s.end_frame, s.ascore) for s in segs]


def _align(y: np.ndarray, sr: int, text: str) -> tuple[list[Word] | None, dict]:
    """Forced alignment with diagnostics: (words or None, {"reason", "match_score", ...})."""
    tokens = tokenize(text)
    info: dict = {"n_tokens": len(tokens)}
    if not tokens:
        info["reason"] = "the text has no words"
        return None, info
    pcm = _pcm16(y, sr)
    t0 = time.perf_counter()
    with _align_lock:
        dec = _aligner()
        # The decoder's feature state (cepstral mean) carries over between utterances: without a
        # reset the same clip scores differently after different predecessors, so results would
        # depend on what this process aligned before. reinit_feat gives a fresh decoder's result.
        dec.reinit_feat()
        readings, guessed = [], {}

        def lookup(word: str) -> str | None:  # the dictionary as shipped, without our earlier guesses
            return None if word in _GUESSED else dec.lookup_word(word)

        for tok in tokens:
            alts, new = token_readings(tok, lookup)
            if not alts:
                info["reason"] = f"no pronunciation for {tok!r} (not English letters or digits)"
                return None, info
            readings.append(alts)
            guessed.update(new)
        for w, phones in guessed.items():
            if w not in _GUESSED:
                dec.add_word(w, phones, False)  # the search is rebuilt below: no update needed
                _GUESSED.add(w)
        logmath = dec.get_logmath()
        try:
            segs = _decode(dec, pcm, readings)
        except (RuntimeError, ValueError, KeyError) as e:  # pocketsphinx's documented failures
            _aligner.cache_clear()  # it may be stuck inside an utterance: build a fresh one next time
            _GUESSED.clear()
            info["reason"] = f"pocketsphinx failed: {e}"
            return None, info
    info["align_s"] = time.perf_counter() - t0
    if not segs:
        info["reason"] = "the speech does not match the text (no alignment found)"
        return None, info
    spoken = [(_base(w), a, b, sc) for w, a, b, sc in segs if not _is_filler(w)]
    spans = _parse([w for w, *_ in spoken], readings)
    if spans is None:
        info["reason"] = "the alignment did not produce every word of the text"
        return None, info
    used = {w for w, *_ in spoken}
    info["guessed"] = sorted(w for w in guessed if w in used)
    # Quality: acoustic score per word frame (the bindings exp() the scores: log them back).
    n_frames = sum(b - a + 1 for _, a, b, _ in spoken)
    score = sum(logmath.log(sc) if sc > 0 else -1e9 for *_, sc in spoken)
    info["score_per_frame"] = score / max(n_frames, 1)
    voiced = _voiced_mask(y, sr, len(pcm) // 2)
    sil = np.zeros_like(voiced)
    for w, a, b, _ in segs:
        if _is_filler(w):
            sil[a : b + 1] = True
    info["voiced_silence_fraction"] = float((sil & voiced).sum() / max(voiced.sum(), 1))
    info["match_score"] = info["score_per_frame"] - SILENCE_WEIGHT * info["voiced_silence_fraction"]
    if info["voiced_silence_fraction"] > MAX_VOICED_SILENCE_FRACTION:
        info["reason"] = (
            f"the speech does not match the text ({info['voiced_silence_fraction']:.0%} of the speech was left out of the words)"
        )
        return None, info
    if info["match_score"] < MIN_MATCH_SCORE:
        info["reason"] = f"the speech does not match the text (match score {info['match_score']:.0f} < {MIN_MATCH_SCORE:.0f})"
        return None, info
    words = [Word(tok, spoken[i][1] / PS_FPS, (spoken[j][2] + 1) / PS_FPS) for tok, (i, j) in zip(tokens, spans)]
    return words, info


def _voiced_mask(y: np.ndarray, sr: int, n_samples_16k: int) -> np.ndarray:
    """(n_frames + 1,) bool at 100 fps: inside ``voiced_intervals`` of the audio."""
    n = n_samples_16k * PS_FPS // PS_SAMPLE_RATE + 1
    mask = np.zeros(n, dtype=bool)
    for a, b in voiced_intervals(y, sr):
        mask[int(a * PS_FPS) : int(np.ceil(b * PS_FPS))] = True
    return mask


def force_align(y: np.ndarray, sr: int, text: str) -> list[Word] | None:
    """Forced alignment of ``text`` to the speech ``y`` (n_samples,) at ``sr`` Hz.

    Returns one Word per token of ``tokenize(text)``, in order and in the text's spelling, with
    times in seconds; None when the speech and the text do not fit together (pocketsphinx found no
    path, the path is implausible, or a token cannot be pronounced). Raises AudioError for empty or
    silent audio. Words not in the dictionary are guessed (``guess_phones``), digits read aloud.
    """
    check_not_silent(np.asarray(y), "audio to align")
    words, info = _align(y, sr, text)
    if words is None:
        log.info("forced alignment failed: %s", info.get("reason"))
    return words


# ----------------------------------------------------------------------------------------------
# Estimated timings
# ----------------------------------------------------------------------------------------------
def _weight(token: str) -> float:
    """Relative spoken length of a token: its letters and digits (digits count 3: "7" is "seven")."""
    return float(max(1, sum(3 if c.isdigit() else 1 for c in token if c.isalnum())))


def estimate_timings(y: np.ndarray, sr: int, text: str) -> list[Word]:
    """Spread the tokens of ``text`` over the voiced stretches of the speech (``voiced_intervals``).

    Each token gets a share of the total voiced time proportional to ``_weight`` (its character
    count); a token goes wholly into the voiced interval holding the centre of its share, and the
    tokens of one interval divide that interval in proportion to their weights. So every word lies
    inside voiced audio, words are in order, and none straddles a pause. Never fails for text with
    words and non-silent audio (raises AudioError for silent audio); [] for text without words.
    """
    y = np.asarray(y, dtype=np.float32)
    check_not_silent(y, "audio")
    tokens = tokenize(text)
    if not tokens:
        return []
    iv = voiced_intervals(y, sr)
    if len(iv) == 0:  # cannot happen for non-silent audio, but never fail: use the whole clip
        iv = np.array([[0.0, duration_s(y, sr)]])
    lengths = iv[:, 1] - iv[:, 0]  # (N,)
    w = np.array([_weight(t) for t in tokens])  # (W,)
    centres = (np.cumsum(w) - w / 2) / w.sum() * lengths.sum()  # (W,) in voiced time
    which = np.searchsorted(np.cumsum(lengths), centres, side="right").clip(0, len(iv) - 1)  # (W,)
    words = []
    for k in np.unique(which):
        idx = np.flatnonzero(which == k)
        edges = iv[k, 0] + np.concatenate([[0.0], np.cumsum(w[idx])]) / w[idx].sum() * lengths[k]
        words += [Word(tokens[i], float(edges[j]), float(edges[j + 1])) for j, i in enumerate(idx)]
    return words


# ----------------------------------------------------------------------------------------------
# Recognition
# ----------------------------------------------------------------------------------------------
def recognise(y: np.ndarray, sr: int) -> list[Word]:
    """Speech recognition without text: Whisper (``cgvu.speech.asr.recognise``, the model it names)."""
    return asr.recognise(y, sr)


def timings_from_recognition(tokens: list[str], heard: list[Word], duration: float) -> tuple[list[Word], int]:
    """Times for ``tokens`` from recognised words: a token matched to a heard word (the matching
    blocks of ``difflib.SequenceMatcher`` over the normalised words) takes its times; each run of unmatched tokens
    shares the gap between its matched neighbours in proportion to ``_weight``. Returns the words
    (one per token, in order) and the number of matched tokens."""
    import difflib

    a = [asr.normalise(t) for t in tokens]
    b = [asr.normalise(w.word) for w in heard]
    match = {}
    for blk in difflib.SequenceMatcher(None, a, b, autojunk=False).get_matching_blocks():
        for k in range(blk.size):
            match[blk.a + k] = heard[blk.b + k]
    out: list[Word | None] = [Word(t, match[i].start_s, match[i].end_s) if i in match else None for i, t in enumerate(tokens)]
    i = 0
    while i < len(out):
        if out[i] is not None:
            i += 1
            continue
        j = i
        while j < len(out) and out[j] is None:
            j += 1
        lo = out[i - 1].end_s if i > 0 else 0.0
        hi = out[j].start_s if j < len(out) else duration
        w = np.array([_weight(t) for t in tokens[i:j]])
        edges = lo + np.concatenate([[0.0], np.cumsum(w)]) / w.sum() * max(hi - lo, 0.0)
        for k in range(i, j):
            out[k] = Word(tokens[k], float(edges[k - i]), float(edges[k - i + 1]))
        i = j
    # zero-length words (a run squeezed into no gap) get a minimal span, kept in order
    fixed, end = [], 0.0
    for w in out:
        start = max(w.start_s, end)
        stop = min(max(w.end_s, start + asr.MIN_WORD_S), duration)
        start = min(start, stop - 1e-3)
        fixed.append(Word(w.word, start, stop))
        end = stop
    return fixed, len(match)


def _check_windows(words: list[Word], duration: float) -> list[tuple[float, float, list[Word]]]:
    """Up to CHECK_WINDOWS stretches of about CHECK_WINDOW_S s (start, middle, end of the speech),
    each cut between words: (start_s, end_s, the words inside)."""
    chunks, cur = [], []
    for w in words:
        if cur and w.end_s - cur[0].start_s > CHECK_WINDOW_S:
            chunks.append(cur)
            cur = []
        cur.append(w)
    if cur:
        chunks.append(cur)
    pick = sorted(set(np.linspace(0, len(chunks) - 1, min(CHECK_WINDOWS, len(chunks))).round().astype(int)))
    out = []
    for k in pick:
        c = chunks[k]
        lo = (chunks[k - 1][-1].end_s + c[0].start_s) / 2 if k > 0 else 0.0
        hi = (c[-1].end_s + chunks[k + 1][0].start_s) / 2 if k + 1 < len(chunks) else duration
        # at most a second around the words: a long intro, outro or pause is not heard (cost, and
        # Whisper invents words in silence and music)
        out.append((max(lo, c[0].start_s - 1.0), min(hi, c[-1].end_s + 1.0), c))
    return out


def check_text(y: np.ndarray, sr: int, words: list[Word], second_after: threading.Event | None = None) -> dict:
    """Hear parts of the speech and compare them with the aligned ``words`` (module docstring, 2).
    Returns {"wer": float, "heard": str, "expected": str, "window_s": [a, b], "matches": bool}.

    The windows are heard by two workers, one CPU thread each (CHECK_WORKERS): this thread at once,
    a second one once ``second_after`` is set (the pipeline sets it when the sampling, which runs on
    the other core meanwhile, is done; None: at once). Each window is decoded alone on one thread,
    so what is heard does not depend on which worker heard it or when (tested)."""
    duration = duration_s(np.asarray(y), sr)
    windows = _check_windows(words, duration)
    heard_in = _hear_windows(np.asarray(y), sr, [(lo, hi) for lo, hi, _ in windows], second_after)
    errors = total = 0
    worst = None
    for (lo, hi, expected), heard in zip(windows, heard_in):
        ref = [w.word for w in expected]
        e = asr.edit_distance([asr.normalise(w) for w in ref], [asr.normalise(w.word) for w in heard])
        errors, total = errors + e, total + len(ref)
        if worst is None or e / max(1, len(ref)) > worst[0]:
            worst = (e / max(1, len(ref)), " ".join(w.word for w in heard), " ".join(ref), [round(lo, 2), round(hi, 2)])
    wer = errors / max(1, total)
    return {
        "wer": wer,
        "heard": worst[1] if worst else "",
        "expected": worst[2] if worst else "",
        "window_s": worst[3] if worst else [0.0, 0.0],
        "matches": wer <= MISMATCH_WER,
    }


def preload_check() -> None:
    """Load the recogniser check_text uses (Whisper's import and load, ~0.7 s cold), now: the
    pipeline runs it beside the alignment so the check that follows starts at once."""
    asr.preload(None, CHECK_THREADS, CHECK_WORKERS)


def _hear_windows(y: np.ndarray, sr: int, spans: list[tuple[float, float]], second_after) -> list[list[Word]]:
    """The words heard in each (start_s, end_s) span of ``y``, in order (see check_text)."""
    heard: list = [None] * len(spans)
    order = iter(range(len(spans)))
    take = threading.Lock()

    def work() -> None:
        while True:
            with take:
                i = next(order, None)
            if i is None:
                return
            lo, hi = spans[i]
            try:
                heard[i] = asr.recognise(  # only the words count here, not their times
                    y[int(lo * sr) : int(np.ceil(hi * sr))],
                    sr,
                    offset_s=lo,
                    threads=CHECK_THREADS,
                    workers=CHECK_WORKERS,
                    word_times=False,
                )
            except AudioError:  # a silent stretch: nothing is heard there
                heard[i] = []
            except Exception as e:  # noqa: BLE001 - raised again on the calling thread
                heard[i] = e
                with take:  # the check has failed: nothing more is heard
                    for _ in order:
                        pass
                return

    done = threading.Event()  # this thread found nothing left: the helper need not wait

    def second() -> None:
        while second_after is not None and not second_after.wait(0.05) and not done.is_set():
            pass
        work()

    helper = (
        threading.Thread(target=second, name="cgvu-text-check-2", daemon=True) if len(spans) > 1 and CHECK_WORKERS > 1 else None
    )
    if helper is not None:
        helper.start()
    work()
    done.set()
    if helper is not None:
        helper.join()
    for h in heard:
        if isinstance(h, Exception):
            raise h
    return heard


def add_text_check(wt: WordTiming, check: dict) -> WordTiming:
    """Record a ``check_text`` result in ``wt`` (details and, when the text does not match, the note).
    Callers that run the check concurrently with other work (the pipeline) call this when it is done."""
    wt.details["text_check"] = check
    if not check["matches"]:
        wt.note += "; " + _mismatch_note(check)
    return wt


def needs_text_check(wt: WordTiming) -> bool:
    """Whether ``wt`` holds text forced-aligned without the check (a failed alignment was already
    compared with recognised words)."""
    return wt.source == "aligned" and "text_check" not in wt.details and "recognised" not in wt.details


def _mismatch_note(check: dict) -> str:
    a, b = check["window_s"]
    heard = check["heard"] or "no words"
    return (
        f"the given text does not match what is heard ({check['wer']:.0%} of the checked words differ; "
        f'at {a:.1f}-{b:.1f} s the speech says "{_clip(heard)}", the text "{_clip(check["expected"])}"); '
        "the gestures follow the text as given"
    )


def _clip(s: str, n: int = 80) -> str:
    return s if len(s) <= n else s[: n - 3] + "..."


# ----------------------------------------------------------------------------------------------
# Entry point
# ----------------------------------------------------------------------------------------------
def word_timings(
    y: np.ndarray, sr: int = SAMPLE_RATE, text: str | None = None, words: list[Word] | None = None, check: bool = True
) -> WordTiming:
    """Word timings for the speech ``y`` (n_samples,) at ``sr`` Hz, from the best source available.

    ``words`` given -> ``given`` (validated: in order and inside the audio, else TranscriptError).
    ``text`` given -> ``aligned`` by forced alignment (with ``check``, the recogniser tells when the
    text does not match the speech); when alignment fails, ``aligned`` from recognised words, or
    ``estimated`` when the text is not what was said, with a note saying why. Neither (or blank
    text) -> ``recognised`` ([] with a note if nothing is heard). ``details`` holds the measured
    figures (alignment score, text-check word error rate, matched tokens).
    Raises AudioError for empty or silent audio (except with ``words``, which need no audio).
    """
    if words is not None:
        words = validate(list(words), "given words", duration_s=duration_s(np.asarray(y), sr))
        return WordTiming(words, "given", f"{len(words)} timed words given")
    check_not_silent(np.asarray(y), "audio")
    if text is not None and text.strip():
        tokens = tokenize(text)
        if not tokens:
            return WordTiming([], "estimated", "the text has no words (only punctuation); no word timings")
        aligned, info = _align(y, sr, text)
        if aligned is not None:
            note = f"forced alignment of {len(aligned)} words (pocketsphinx)"
            if info.get("guessed"):
                note += f"; pronunciation guessed for {', '.join(info['guessed'])}"
            wt = WordTiming(aligned, "aligned", note, info)
            if check:
                try:
                    add_text_check(wt, check_text(y, sr, aligned))
                except asr.RecognitionError as e:
                    wt.note += f"; the text was not checked against the speech ({e})"
            return wt
        reason = info.get("reason", "alignment failed")
        log.info("forced alignment failed (%s); timing the text from recognised words", reason)
        try:
            heard = asr.recognise(y, sr)
        except asr.RecognitionError as e:
            return WordTiming(
                estimate_timings(y, sr, text),
                "estimated",
                f"forced alignment failed ({reason}) and the recogniser is unavailable ({e}); "
                "word times estimated from the voiced parts of the audio and word lengths",
                info,
            )
        timed, matched = timings_from_recognition(tokens, heard, duration_s(np.asarray(y), sr))
        info.update(recognised=" ".join(w.word for w in heard), matched_tokens=matched)
        if heard and matched >= MIN_MATCHED_FRACTION * len(tokens):
            return WordTiming(
                timed,
                "aligned",
                f"forced alignment failed ({reason}); {matched} of {len(tokens)} words timed "
                "by speech recognition, the others placed between them",
                info,
            )
        heard_s = " ".join(w.word for w in heard) or "no words"
        return WordTiming(
            estimate_timings(y, sr, text),
            "estimated",
            f"forced alignment failed ({reason}) and the given text does not match what is "
            f'heard ({matched} of {len(tokens)} words found; the speech says "{_clip(heard_s)}"); '
            "word times estimated from the voiced parts of the audio and word lengths",
            info,
        )
    try:
        heard = recognise(y, sr)
    except asr.RecognitionError as e:
        raise asr.RecognitionError(
            f"no text given and the recogniser is unavailable ({e}); give the words as text or a timed transcript"
        ) from None
    if not heard:
        return WordTiming([], "recognised", "no text given and no words were recognised in the speech")
    return WordTiming(
        heard,
        "recognised",
        f"no text given: {len(heard)} words recognised by Whisper ({asr.model_label()}); give the text for exact words",
    )
