"""Word-timed transcripts: the GENEA 2020 JSON layout, plain text and Praat TextGrid.

A word *covers* the frames of its span ``[start_s, end_s)`` by ``cgvu.timeline``'s rule: the word
"deep" from 0.40 s to 0.80 s covers frames 8..15; frame 16 (0.80 s) belongs to the next word if one
starts there, otherwise to no word (``frame_word_index``).
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cgvu.errors import UserError
from cgvu.timeline import FPS, frame_times

WORDS_SOURCES = ("given", "aligned", "estimated", "recognised")


class TranscriptError(UserError, ValueError):
    """A transcript that cannot be used; the message names the file, field and what was expected."""


@dataclass(frozen=True)
class Word:
    """One word and its time span in the speech, in seconds from the start."""

    word: str
    start_s: float
    end_s: float

    def to_dict(self) -> dict:
        """The word as a JSON-able dict."""
        return asdict(self)


def _seconds(value, where: str) -> float:
    """GENEA / Google times look like "0.400s"; plain numbers are accepted too."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, str):
        m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*s?\s*", value)
        if m:
            return float(m.group(1))
    raise TranscriptError(f'{where}: expected a time like "0.400s", got {value!r}')


def read_genea_json(path: str | os.PathLike) -> list[Word]:
    """GENEA 2020 ``Transcripts/*.json``: a list of results, each ``alternatives[0].words`` holding
    ``{"start_time": "0.400s", "end_time": "0.800s", "word": "deep"}``."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise TranscriptError(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from None
    if isinstance(data, dict) and "results" in data:  # raw Google response wrapper
        data = data["results"]
    if not isinstance(data, list):
        raise TranscriptError(f"{path}: expected a JSON list of results, got {type(data).__name__}")
    words = []
    for r, result in enumerate(data):
        try:
            items = result["alternatives"][0]["words"]
        except (KeyError, IndexError, TypeError):
            raise TranscriptError(f"{path}: result {r} has no alternatives[0].words") from None
        for w, item in enumerate(items):
            where = f"{path}: result {r}, word {w}"
            if not isinstance(item, dict) or "word" not in item:
                raise TranscriptError(f"{where}: expected an object with 'word', 'start_time', 'end_time'")
            # GENEA 2020 files spell the keys start_time/end_time; Google's REST JSON startTime/endTime
            start = item.get("start_time", item.get("startTime"))
            end = item.get("end_time", item.get("endTime"))
            words.append(Word(str(item["word"]), _seconds(start, where + " start_time"), _seconds(end, where + " end_time")))
    return validate(words, str(path))


def write_genea_json(path: str | os.PathLike, words: list[Word]) -> Path:
    """Write ``words`` as a GENEA transcript JSON (times as "1.234s") at ``path``, atomically; returns the path."""
    from cgvu.io import atomic_write_text

    payload = [
        {
            "alternatives": [
                {
                    "transcript": " ".join(w.word for w in words),
                    "words": [{"start_time": f"{w.start_s:.3f}s", "end_time": f"{w.end_s:.3f}s", "word": w.word} for w in words],
                }
            ]
        }
    ]
    return atomic_write_text(path, json.dumps(payload, indent=1))


def read_textgrid(path: str | os.PathLike, tier: str | None = None) -> list[Word]:
    """Praat TextGrid (long or short text format). Uses the tier named ``tier``, else one named
    "words" (any case), else the first interval tier. Empty intervals are pauses and are skipped."""
    path = Path(path)
    raw = path.read_bytes()
    encoding = "utf-16" if raw[:2] in (b"\xff\xfe", b"\xfe\xff") else "utf-8-sig"  # Praat may write UTF-16
    try:
        text = raw.decode(encoding)
    except UnicodeDecodeError:
        raise TranscriptError(f"{path}: not a {encoding} text file") from None
    if "ooTextFile" not in text[:200]:
        raise TranscriptError(f"{path}: not a Praat TextGrid (no 'ooTextFile' header)")
    # Tokens: quoted strings ("" escapes a quote), numbers, <exists>, and the long format's "[k]"
    # indices, which are dropped so that they are not read as numbers.
    tokens = [
        t
        for t in re.findall(r'"(?:[^"]|"")*"|\[\s*\d*\s*\]|[-+]?\d*\.?\d+(?:[eE][-+]?\d+)?|<exists>', text)
        if not t.startswith("[")
    ]
    # Walk tokens: after the file header come xmin xmax <exists> ntiers, then per tier:
    # class name xmin xmax n, then n x (xmin xmax text) for an IntervalTier, n x (time mark) for a TextTier.
    starts = [k for k, t in enumerate(tokens) if t in ('"IntervalTier"', '"TextTier"')]
    if not starts:
        raise TranscriptError(f"{path}: no tiers found")
    i = starts[0]
    tiers = {}
    try:
        while i < len(tokens):
            cls = tokens[i].strip('"')
            name = tokens[i + 1][1:-1].replace('""', '"')
            n = int(float(tokens[i + 4]))
            i += 5
            if cls == "IntervalTier":
                items = [
                    (float(tokens[i + 3 * k]), float(tokens[i + 3 * k + 1]), _unquote(tokens[i + 3 * k + 2])) for k in range(n)
                ]
                i += 3 * n
                tiers.setdefault(name, items)
            else:  # TextTier: points, skip
                i += 2 * n
            while i < len(tokens) and tokens[i] not in ('"IntervalTier"', '"TextTier"'):
                i += 1
    except (IndexError, ValueError) as e:
        raise TranscriptError(f"{path}: malformed TextGrid tier near token {i} ({e})") from None
    if not tiers:
        raise TranscriptError(f"{path}: no interval tier found")
    if tier is not None:
        if tier not in tiers:
            raise TranscriptError(f"{path}: no tier named {tier!r}; tiers are {list(tiers)}")
        chosen = tiers[tier]
    else:
        named = [k for k in tiers if k.lower() in ("words", "word")]
        chosen = tiers[named[0] if named else next(iter(tiers))]
    words = [Word(t.strip(), a, b) for a, b, t in chosen if t.strip()]
    return validate(words, str(path))


def _unquote(token: str) -> str:
    if len(token) < 2 or token[0] != '"' or token[-1] != '"':
        raise ValueError(f"expected a quoted interval text, got {token!r}")
    return token[1:-1].replace('""', '"')


def write_textgrid(path: str | os.PathLike, words: list[Word], duration_s: float) -> Path:
    """Write ``words`` as a Praat TextGrid of one word tier (gaps as empty intervals) spanning ``duration_s`` seconds."""
    from cgvu.io import atomic_write_text

    ivs, t = [], 0.0
    for w in words:
        if w.start_s > t + 1e-9:
            ivs.append((t, w.start_s, ""))
        ivs.append((w.start_s, w.end_s, w.word))
        t = w.end_s
    if duration_s > t + 1e-9:
        ivs.append((t, duration_s, ""))
    lines = [
        'File type = "ooTextFile"',
        'Object class = "TextGrid"',
        "",
        "xmin = 0",
        f"xmax = {duration_s}",
        "tiers? <exists>",
        "size = 1",
        "item []:",
        "    item [1]:",
        '        class = "IntervalTier"',
        '        name = "words"',
        "        xmin = 0",
        f"        xmax = {duration_s}",
        f"        intervals: size = {len(ivs)}",
    ]
    for k, (a, b, txt) in enumerate(ivs, 1):
        lines += [
            f"        intervals [{k}]:",
            f"            xmin = {a}",
            f"            xmax = {b}",
            '            text = "{}"'.format(txt.replace('"', '""')),
        ]
    return atomic_write_text(path, "\n".join(lines) + "\n")


def read_plain_text(path: str | os.PathLike) -> str:
    """A plain transcript file: its words, whitespace-normalised (no timings)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise TranscriptError(f"{path}: not UTF-8 text") from None
    return normalise_text(text, str(path))


def normalise_text(text: str, source: str = "text") -> str:
    """``text`` with runs of whitespace collapsed to one space; raises TranscriptError when nothing is left."""
    text = " ".join(text.split())
    if not text:
        raise TranscriptError(f"{source}: the text is empty")
    return text


def tokenize(text: str) -> list[str]:
    """Words of a plain text: letters, digits and inner apostrophes; punctuation dropped."""
    return re.findall(r"[\w]+(?:['’][\w]+)*", text)


def read_transcript(path: str | os.PathLike) -> list[Word]:
    """A timed transcript by extension: ``.json`` (GENEA 2020) or ``.TextGrid``."""
    suffix = Path(path).suffix.lower()
    if suffix == ".json":
        return read_genea_json(path)
    if suffix == ".textgrid":
        return read_textgrid(path)
    raise TranscriptError(f"{path}: unknown transcript format {suffix!r}; expected .json (GENEA 2020) or .TextGrid")


def validate(words: list[Word], source: str, duration_s: float | None = None, tolerance_s: float = 0.25) -> list[Word]:
    """Check times are non-negative, each word ends after it starts, words are in order, and (with
    ``duration_s``) nothing runs past the audio by more than ``tolerance_s``."""
    prev_start = 0.0
    for k, w in enumerate(words):
        if not w.word:
            raise TranscriptError(f"{source}: word {k} is empty")
        if not (np.isfinite(w.start_s) and np.isfinite(w.end_s)) or w.start_s < 0 or w.end_s < w.start_s:
            raise TranscriptError(f"{source}: word {k} ({w.word!r}) has start {w.start_s} s and end {w.end_s} s")
        if w.start_s + 1e-6 < prev_start:
            raise TranscriptError(f"{source}: word {k} ({w.word!r}) starts before the previous word")
        prev_start = w.start_s
        if duration_s is not None and w.end_s > duration_s + tolerance_s:
            raise TranscriptError(
                f"{source}: word {k} ({w.word!r}) ends at {w.end_s:.2f} s, past the end of the audio ({duration_s:.2f} s)"
            )
    return words


def frame_word_index(words: list[Word], n_frames: int, fps: float = FPS) -> np.ndarray:
    """(n_frames,) index of the word covering each frame, -1 where none does (vectorised)."""
    t = frame_times(n_frames, fps)
    if not words:
        return np.full(n_frames, -1, dtype=np.int64)
    starts = np.array([w.start_s for w in words])
    ends = np.array([w.end_s for w in words])
    k = np.searchsorted(starts, t + 1e-9, side="right") - 1  # last word starting at or before t
    covered = (k >= 0) & (t < ends[np.clip(k, 0, None)] - 1e-9)
    return np.where(covered, k, -1)
