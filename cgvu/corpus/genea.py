"""The GENEA 2020 corpus layout, our canonical training input.

    CORPUS/Audio/<stem>.wav          speech (any rate, 44.1 / 48 kHz in GENEA 2020)
    CORPUS/Motion/<stem>.bvh         motion (60 fps in GENEA 2020; any rate is resampled to 20 fps)
    CORPUS/Transcripts/<stem>.json   word timings, Google speech-to-text layout (optional per stem:
                                     without it a recording is aligned/recognised at preprocessing)
    CORPUS/splits.json               optional {"train": [stems], "val": [...], "test": [...]}; each
                                     stem must be in the corpus and in at most one split

Without ``splits.json`` the split is deterministic: stems sorted, every 10th (index 9, 19, ...) is
validation, GENEA's ``TestSeq*`` stems are test, the rest train.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import soundfile as sf

from cgvu import bvh
from cgvu.errors import CorpusError

AUDIO_EXTS = (".wav", ".flac", ".ogg", ".mp3", ".m4a")
LENGTH_TOLERANCE_S = 0.5  # audio and motion of one recording may differ by at most this much
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class Recording:
    """One recording of a corpus: its speech, motion and (optional) transcript files and its length in seconds."""

    stem: str
    audio: Path
    motion: Path
    transcript: Path | None
    duration_s: float


@dataclass
class Corpus:
    """A GENEA-layout corpus: its folder, recordings and the stems of each split."""

    root: Path
    recordings: list[Recording]
    splits: dict[str, list[str]] = field(default_factory=dict)

    def split(self, name: str) -> list[Recording]:
        """The recordings of split ``name``; raises ValueError for a name not in SPLITS."""
        if name not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {name!r}")
        keep = set(self.splits.get(name, []))
        return [r for r in self.recordings if r.stem in keep]

    def by_stem(self, stem: str) -> Recording:
        """The recording called ``stem``; raises KeyError if there is none."""
        for r in self.recordings:
            if r.stem == stem:
                return r
        raise KeyError(f"no recording {stem!r} in {self.root}")


def _bvh_duration(path: Path) -> float:
    """Duration from the header alone (Frames x Frame Time); the full parse happens in preprocessing."""
    n = ft = None
    with open(path, encoding="utf-8-sig", errors="replace") as f:
        first = next((ln.strip() for ln in f if ln.strip()), "")
        if first != "HIERARCHY":
            raise bvh.BVHError(f"{path}: not a BVH file (first line {first[:40]!r}, expected 'HIERARCHY')")
        for line in f:  # the same header lines cgvu.bvh.parse accepts ("Frames:100" too)
            if m := bvh.FRAMES_LINE.match(line):
                n = int(m.group(1))
            elif m := bvh.FRAME_TIME_LINE.match(line):
                ft = float(m.group(1))
                break
    if n is None or ft is None:
        raise bvh.BVHError(f"{path}: no 'Frames:' / 'Frame Time:' header")
    if not ft > 0:
        raise bvh.BVHError(f"{path}: Frame Time must be positive, got {ft}")
    return n * ft


def default_splits(stems: list[str]) -> dict[str, list[str]]:
    """Splits when the corpus names none: TestSeq* recordings are test, every 10th of the rest (sorted) val, the others train."""
    stems = sorted(stems)
    test = [s for s in stems if re.match(r"(?i)testseq", s)]
    rest = [s for s in stems if s not in test]
    val = [s for k, s in enumerate(rest) if k % 10 == 9]
    train = [s for s in rest if s not in val]
    return {"train": train, "val": val, "test": test}


def read_corpus(root: str | os.PathLike) -> Corpus:
    """Validate a GENEA-layout corpus and index it. Raises CorpusError listing every problem."""
    root = Path(root)
    if not root.is_dir():
        raise CorpusError(f"corpus folder not found: {root}")
    problems: list[str] = []
    for sub in ("Audio", "Motion"):
        if not (root / sub).is_dir():
            problems.append(f"missing folder {root / sub} (GENEA 2020 layout: Audio/, Motion/, Transcripts/)")
    if problems:
        raise CorpusError("; ".join(problems))
    audio_files = [p for p in sorted((root / "Audio").iterdir()) if p.suffix.lower() in AUDIO_EXTS]
    audio = {p.stem: p for p in audio_files}
    by_stem: dict[str, list[str]] = {}
    for p in audio_files:
        by_stem.setdefault(p.stem, []).append(p.name)
    for s, names in sorted(by_stem.items()):
        if len(names) > 1:
            problems.append(f"{root / 'Audio'}: several audio files for recording {s!r}: {names}")
    motion = {p.stem: p for p in sorted((root / "Motion").iterdir()) if p.suffix.lower() == ".bvh"}
    tdir = root / "Transcripts"
    trans = {p.stem: p for p in sorted(tdir.iterdir()) if p.suffix.lower() == ".json"} if tdir.is_dir() else {}
    for s in sorted(set(audio) - set(motion)):
        problems.append(f"{audio[s]}: no partner motion file Motion/{s}.bvh")
    for s in sorted(set(motion) - set(audio)):
        problems.append(f"{motion[s]}: no partner audio file Audio/{s}.wav")
    for s in sorted(set(trans) - set(audio)):
        problems.append(f"{trans[s]}: transcript without audio Audio/{s}.wav")
    recordings = []
    for s in sorted(set(audio) & set(motion)):
        try:
            info = sf.info(audio[s])
            a_dur = info.frames / info.samplerate
        except (sf.SoundFileError, RuntimeError) as e:  # libsndfile cannot open it
            if audio[s].suffix.lower() in (".wav", ".flac", ".ogg"):
                problems.append(f"{audio[s]}: unreadable audio ({e})")
                continue
            a_dur = None  # mp3/m4a: checked when decoded
        try:
            m_dur = _bvh_duration(motion[s])
        except (OSError, ValueError) as e:
            problems.append(f"{motion[s]}: unreadable BVH ({e})")
            continue
        if a_dur is not None and abs(a_dur - m_dur) > LENGTH_TOLERANCE_S:
            problems.append(f"{s}: audio lasts {a_dur:.2f} s but motion {m_dur:.2f} s (tolerance {LENGTH_TOLERANCE_S} s)")
            continue
        recordings.append(Recording(s, audio[s], motion[s], trans.get(s), min(a_dur or m_dur, m_dur)))
    if not recordings and not problems:
        problems.append(f"{root}: no recordings (no Audio/*.wav with a matching Motion/*.bvh)")
    if problems:
        raise CorpusError(f"{len(problems)} problem(s) in corpus {root}:\n  " + "\n  ".join(problems))
    stems = [r.stem for r in recordings]
    split_file = root / "splits.json"
    if split_file.is_file():
        try:
            splits = json.loads(split_file.read_text())
        except json.JSONDecodeError as e:
            raise CorpusError(f"{split_file}: not valid JSON ({e.msg})") from None
        if not (
            isinstance(splits, dict) and all(isinstance(v, list) and all(isinstance(x, str) for x in v) for v in splits.values())
        ):
            raise CorpusError(f'{split_file}: expected {{"train": [stems], "val": [...], "test": [...]}}')
        bad = sorted(set(splits) - set(SPLITS))
        if bad:
            raise CorpusError(f"{split_file}: unknown split name(s) {bad}; expected {SPLITS}")
        unknown = sorted({s for v in splits.values() for s in v} - set(stems))
        if unknown:
            raise CorpusError(f"{split_file}: names {len(unknown)} stem(s) that are not in the corpus: {unknown[:5]}")
        seen: dict[str, str] = {}
        for name in SPLITS:
            for s in splits.get(name, []):
                if s in seen and seen[s] != name:
                    raise CorpusError(f"{split_file}: stem {s!r} is in both {seen[s]!r} and {name!r}")
                seen[s] = name
    else:
        splits = default_splits(stems)
    return Corpus(root, recordings, {k: list(splits.get(k, [])) for k in SPLITS})
