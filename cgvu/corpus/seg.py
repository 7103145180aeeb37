"""Build a speech + motion corpus in the GENEA 2020 layout from the SeG release.

SeG (MOCCA Semantic Gesture Dataset, Zhang et al. 2024) holds 544 isolated motion-capture takes of
208 semantic gestures (``bvh/<LABEL>-<k>.bvh``, 60 fps, 51 joints) and a sheet (``SeG_list.xlsx``)
with one row per gesture type and an example sentence. It has no audio. This module pairs every
take with synthesized speech of its label's example sentence (``cgvu.speech.tts``), word-times the speech
by forced alignment (``cgvu.speech.align``), and joins the segments into recordings of about a minute::

    OUT/Audio/<stem>.wav            16 kHz mono PCM16
    OUT/Motion/<stem>.bvh           60 fps, the SeG 51-joint skeleton unchanged
    OUT/Transcripts/<stem>.json     word timings, Google STT layout (cgvu.speech.words.write_genea_json)
    OUT/splits.json                 {"train": [...], "val": [...], "test": [...]}
    OUT/manifest.json               one entry per segment (see :func:`build_seg_corpus`)
    OUT/build_report.json           counts, durations, alignment success, unmapped takes, timing

Stems follow GENEA 2020: ``Recording_001`` ... (train first, then validation, numbered on) and
``TestSeq001`` ... for the test split. The data is under the MOCCA non-commercial license: the
corpus is a derived work, keep it in the cache and never commit it.

Rules (all deterministic given ``seed``)
---------------------------------------
**Take -> sheet row.** A label and a file name match when their *keys* match: upper case, citation
marks (``[1]``) removed, then every non-letter removed (``FOREFINGER-AND-MIDDLE-FINGER'SMOKE' [1]``
and ``FOREFINGER_AND_MIDDLE_FINGERSMOKE-1.bvh`` both give ``FOREFINGERANDMIDDLEFINGERSMOKE``). The
variant number is the trailing ``-<k>`` of the file name (none: variant 0, ``FOREFINGER_RAISE.bvh``).
All 544 takes map this way; :data:`TAKE_EXCEPTIONS` (file key -> label key) is empty and exists for
releases that need one. Takes that do not map are listed in the report and left out.

**Sentence.** The sheet's Example, cleaned: the first example when a cell holds several (first
non-empty line, numbering like ``1.`` removed), citation marks removed, typographic quotes made
plain, double quotes and quote marks that are not inner apostrophes removed, numbers 0-999 spelled
out (the voice says "five" for "5", and the aligner's dictionary has only words).

**Split.** Per label its takes are sorted by (variant, file name). A label with >= 3 takes gives its
last take to *test*; a label with >= 4 takes also gives its second-to-last take to *validation*;
all other takes are *train*. Every label therefore keeps >= 1 train take (>= 2 when it has >= 2).
On the full release (takes per label: 35x1, 82x2, 52x3, 25x4, 9x5, 4x6, 1x20): test 91 takes
(91 labels), validation 39 takes (39 labels), train 414 takes (all 208 labels). Test speech shares
its sentences with train (sentences are per label) but not its voice or its motion takes.
Measured (seed 0, recording_s 60, 2 train passes): 66 train recordings (828 segments, 65.8 min),
3 validation (2.8 min), 7 test (7.0 min); 1.26 h in all, 58 % of it speech.

**Voices.** Test uses ``tts.TEST_VOICE`` only (it is not one of ``tts.TRAIN_VOICES``), or the
``test_voice`` given (``tts.NeuralVoice()``: piper's neural voice; train and validation are then
byte for byte the corpus built without it, so a model trained on one is tested on the other's test
split with speech of a kind it never heard). Validation: one pass, one train voice per take
(``val_passes`` > 1: that many passes, each take spoken by another train voice in each, the first
pass the one-pass corpus's; train and test stay byte for byte), or the ``val_voice`` given (a
held-out voice, not the test's: then models can be chosen on speech no train voice speaks; train and
test stay byte for byte, though the validation motion is laid out anew around the other voice's
sentence lengths). Train: ``train_passes`` (default 2) passes; every take appears once per pass,
each time with a different train voice, the voices of one take chosen to differ from each other in
both rate and pitch where the voice set allows (checked in the report). With ``voices_by="label"``
the voices are drawn per label instead: in each pass every train take of a label says the sentence
in the same voice, so one speech comes with all of the label's performances (validation and test
unchanged, byte for byte).

**Takes per speech.** With ``takes_per_speech`` P > 1 every train recording is rendered P times:
render k (k = 0 .. P-1) puts on each segment the train take k places after the segment's own in its
label's sorted train takes (cycling; a label with one train take keeps it), time-warped onto the
segment by :func:`warp_take`, so its active part lies where the own take's did. The audio and the
word timings of every render are the first render's, byte for byte: one speech then comes with P
performances (as many as the label has), and nothing in the speech tells them apart. The renders
of a recording follow each other among the train recordings; validation and test do not change.

**Timing of speech in a segment.** The gesture's active part comes from motion energy: the speed of
both wrists (``LeftWrist``, ``RightWrist``, global positions, cm/s), the larger of the two per frame,
smoothed by a centred moving average of :data:`ENERGY_SMOOTH_S`; active frames are those at or
above :data:`ENERGY_FRACTION` of the smoothed peak, the active part runs from the first to the last
of them. The synthesized sentence (``tts.synthesize`` keeps at most 50 ms of silence at its edges) is
placed with its centre at the active part's centre, clamped so the speech stays inside the segment.
When the sentence is longer than the take, the take is extended by holding its first and last frames:
``E = ceil((speech - take) * 60)`` frames in all, ``round((speech / 2 - centre) * 60)`` of them
(clamped to ``[0, E]``) before the take, the rest after, so the centres still coincide when they can.

**Recordings.** Per split the segments of each pass are shuffled (``numpy.random.default_rng``
seeded by ``[seed, split, pass]``) and the passes are chained. Between consecutive segments lies a
pause drawn uniformly from :data:`PAUSE_RANGE_S` (seeded by ``[seed, split]``): silence in the
audio, and in the motion a transition over the whole pause: per joint a quaternion slerp from the end
pose of one take to the start pose of the next with smoothstep weights; the horizontal root position
(X, Z) is continued (each take has its initial horizontal root position subtracted and the running
position added, so the root never jumps), the root height is blended like the rotations. Segments
are added to a recording until the next one would take it past ``recording_s`` by more than half its
length; a last recording shorter than ``recording_s / 2`` joins the one before. Audio length is
``round(frames / 60 * 16000)`` samples, so motion and audio agree to within a sample.

**Word timings.** Each clip (sentence, voice) is force-aligned on its own (``align.force_align``);
when alignment fails the words are estimated (``align.estimate_timings``) and the segment says
``"estimated"``. Word times are offset to the clip's place in the recording.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import re
import shutil
import sys
import time
import warnings
import zlib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from cgvu import bvh, rotations
from cgvu.errors import CorpusError, InputError
from cgvu.io import atomic_write_text
from cgvu.joints import SEG_WRISTS
from cgvu.speech import tts
from cgvu.speech.audio import SAMPLE_RATE, write_wav
from cgvu.speech.readings import number_text
from cgvu.speech.words import Word, write_genea_json

SEG_FPS = 60  # SeG takes and GENEA 2020 training motion
HEADER_ROW = 3  # 1-based row of the sheet's header; data rows follow
SHEET_COLUMNS = ("Semantics-Aware Index", "Copyright Source", "Label", "Description", "Contextual Meaning", "Example")
TAKE_EXCEPTIONS: dict[str, str] = {}  # file key -> label key, for names the normalisation cannot match
SPLIT_NAMES = ("train", "val", "test")
TRAIN_PASSES = 2  # every train take appears this many times, each with another voice
# Who the train voices are drawn for (``build_seg_corpus(voices_by=...)``): "take": each take its
# own, so the voice tells a label's takes apart and no speech ever comes with two performances;
# "label": the takes of a label together, so in a pass they all say the sentence in one voice,
# the same clip placed on each take's active centre: one speech, several takes (a switch)
VOICES_BY = ("take", "label")
ENERGY_JOINTS = SEG_WRISTS
ENERGY_SMOOTH_S = 0.2  # moving-average window of the wrist speed; removes mocap jitter, keeps strokes
ENERGY_FRACTION = 0.2  # active = smoothed speed >= this fraction of its peak
PAUSE_RANGE_S = (0.3, 1.0)  # pause between consecutive sentences (and motion transition length)
SKELETON_OFFSET_TOL_CM = 0.1  # SeG offsets differ between takes by up to 0.006 cm (rounding); all use one
MIN_RECORDING_FRACTION = 0.5  # a last recording shorter than this x recording_s joins the previous one


# ---------------------------------------------------------------- sheet and take names


@dataclass(frozen=True)
class SheetRow:
    """One gesture type of SeG_list.xlsx. ``row`` is the spreadsheet row number (1-based, as Excel
    shows it: the first data row is 4)."""

    row: int
    index: str  # Semantics-Aware Index, e.g. "3110"
    source: str  # Copyright Source, e.g. "[1]"
    label: str  # e.g. "ARM RAISE HIGH-LEVEL [1]"
    description: str
    meaning: str
    example: str  # the Example cell as written
    sentence: str  # the example, cleaned (see clean_sentence)

    @property
    def key(self) -> str:
        """The label's normalised key (:func:`label_key`), which takes names refer to."""
        return label_key(self.label)


def _letters_key(s: str) -> str:
    s = re.sub(r"\[\s*\d+(?:\s*[,-]\s*\d+)*\s*\]", "", s.upper())
    return re.sub(r"[^A-Z]", "", s)


def label_key(label: str) -> str:
    """Matching key of a sheet label: upper case, citation marks removed, letters only."""
    return _letters_key(label)


def parse_take_name(name: str) -> tuple[str, int]:
    """``"ARM_RAISE_HIGH_LEVEL-2.bvh"`` -> (matching key, variant 2); no ``-<k>`` suffix: variant 0."""
    stem = Path(name).name
    if stem.lower().endswith(".bvh"):
        stem = stem[:-4]
    m = re.fullmatch(r"(.*?)-(\d+)", stem)
    base, variant = (m.group(1), int(m.group(2))) if m else (stem, 0)
    key = _letters_key(base)
    return TAKE_EXCEPTIONS.get(key, key), variant


def clean_sentence(example: str) -> str:
    """The sheet's Example cell -> one plain sentence (see the module docstring)."""
    text = str(example).replace("\u2019", "'").replace("\u2018", "'").replace("\u201c", '"').replace("\u201d", '"')
    lines = [ln.strip() for ln in re.split(r"[\r\n]+", text) if ln.strip()]
    if not lines:
        raise CorpusError(f"empty example sentence: {example!r}")
    first = re.sub(r"^\s*(?:\(?\d+[.)]|[-*\u2022])\s+", "", lines[0])  # "1. ..." / "(1) ..." / "- ..."
    first = re.sub(r"\[\s*\d+(?:\s*[,-]\s*\d+)*\s*\]", "", first)  # citation marks
    first = first.replace('"', " ")
    first = re.sub(r"(?<![A-Za-z])'|'(?![A-Za-z])", " ", first)  # quote marks, not inner apostrophes
    first = re.sub(r"(?<![\w.])(\d{1,3})(?![\w.,]?\d)", lambda m: number_text(int(m.group(1))), first)
    first = re.sub(r"\s+([,.;:!?])", r"\1", " ".join(first.split()))
    if not re.search(r"[A-Za-z]", first):
        raise CorpusError(f"example sentence has no words: {example!r}")
    return first


def read_sheet(path: str | os.PathLike) -> list[SheetRow]:
    """Rows of SeG_list.xlsx below its header (third row). Raises ValueError on a changed layout."""
    import openpyxl

    wb = openpyxl.load_workbook(path, read_only=True, data_only=True)
    try:
        ws = wb.worksheets[0]
        rows = list(ws.iter_rows(values_only=True))
    finally:
        wb.close()
    if len(rows) < HEADER_ROW:
        raise CorpusError(f"{path}: expected the header on row {HEADER_ROW}, the sheet has {len(rows)} rows")
    header = [str(c).strip() if c is not None else "" for c in rows[HEADER_ROW - 1]]
    col = {}
    for name in SHEET_COLUMNS:
        if name not in header:
            raise CorpusError(f"{path}: header row {HEADER_ROW} lacks column {name!r} (found {header})")
        col[name] = header.index(name)
    out = []
    for r, cells in enumerate(rows[HEADER_ROW:], start=HEADER_ROW + 1):

        def get(name):
            v = cells[col[name]] if col[name] < len(cells) else None
            return "" if v is None else str(v).strip()

        if not get("Label"):
            continue
        out.append(
            SheetRow(
                row=r,
                index=get("Semantics-Aware Index"),
                source=get("Copyright Source"),
                label=get("Label"),
                description=get("Description"),
                meaning=get("Contextual Meaning"),
                example=get("Example"),
                sentence=clean_sentence(get("Example")),
            )
        )
    keys = {}
    for row in out:
        if row.key in keys:
            raise CorpusError(f"{path}: labels on rows {keys[row.key]} and {row.row} have the same key {row.key!r}")
        keys[row.key] = row.row
    return out


def map_takes(take_names: list[str], rows: list[SheetRow]) -> tuple[dict[str, SheetRow], list[str]]:
    """-> ({take file name: its sheet row}, [take names that match no row])."""
    by_key = {r.key: r for r in rows}
    mapping, unmapped = {}, []
    for name in take_names:
        key, _ = parse_take_name(name)
        if key in by_key:
            mapping[name] = by_key[key]
        else:
            unmapped.append(name)
    return mapping, unmapped


# ---------------------------------------------------------------- split and voices


def split_takes(mapping: dict[str, SheetRow]) -> dict[str, list[str]]:
    """Per label: sorted by (variant, name); >= 3 takes: last -> test; >= 4: second-to-last -> val."""
    per_label: dict[str, list[str]] = {}
    for name, row in mapping.items():
        per_label.setdefault(row.key, []).append(name)
    out = {s: [] for s in SPLIT_NAMES}
    for key in sorted(per_label):
        takes = sorted(per_label[key], key=lambda n: (parse_take_name(n)[1], n))
        if len(takes) >= 3:
            out["test"].append(takes.pop())
        if len(takes) >= 3:  # the label had >= 4
            out["val"].append(takes.pop())
        out["train"].extend(takes)
    return {s: sorted(v) for s, v in out.items()}


def _voice_key(v) -> tuple:
    if isinstance(v, tts.NeuralVoice):
        return (v.label, float(v.length_scale), 0.0)
    return (v.name, float(v.rate_wpm), float(v.pitch))


def _take_rng(seed: int, *parts) -> np.random.Generator:
    return np.random.default_rng([seed] + [zlib.crc32(str(p).encode()) for p in parts])


def choose_voices(take: str, voices: tuple, n: int, seed: int) -> list:
    """``n`` distinct voices for one take (deterministic from seed and take name): the first at random,
    each next one preferring voices that differ in both rate and pitch from all chosen so far."""
    if n > len(voices):
        raise InputError(f"need {n} distinct voices for a take, tts offers {len(voices)}")
    order = [voices[i] for i in _take_rng(seed, "voices", take).permutation(len(voices))]
    chosen = [order[0]]
    while len(chosen) < n:
        left = [v for v in order if v not in chosen]
        both = [v for v in left if all(v.rate_wpm != c.rate_wpm and v.pitch != c.pitch for c in chosen)]
        chosen.append((both or left)[0])
    return chosen


def plan_voices(
    splits: dict[str, list[str]],
    train_voices: tuple,
    test_voice,
    *,
    seed: int = 0,
    train_passes: int = TRAIN_PASSES,
    val_voice=None,
    val_passes: int = 1,
    labels: dict[str, str] | None = None,
) -> list[tuple[str, str, int, object]]:
    """-> [(split, take, pass, voice)] for every segment of the corpus. ``val_voice`` None: each
    validation take speaks with ``val_passes`` train voices (the first one's pass is the corpus
    built with one pass); else every validation take with that voice (which, like the test voice,
    must not be a train voice; one pass). ``labels`` (take -> label key) None: each train take
    draws its own voices; given: the train takes of one label draw theirs together, so in every
    pass all of them speak with one voice (:data:`VOICES_BY`); validation and test as without."""
    for split, held in (("test", test_voice), ("validation", val_voice)):
        if held is not None and any(_voice_key(held)[0] == _voice_key(v)[0] for v in train_voices):
            raise InputError(f"the {split} voice {held} must not be one of the train voices")
    if val_voice is not None and _voice_key(val_voice)[0] == _voice_key(test_voice)[0]:
        raise InputError(f"the validation voice {val_voice} must not be the test voice: models are chosen on validation")
    if train_passes < 1:
        raise InputError(f"train_passes must be >= 1, got {train_passes}")
    if val_passes < 1:
        raise InputError(f"val_passes must be >= 1, got {val_passes}")
    if val_passes > 1 and val_voice is not None:
        raise InputError("val_passes > 1 needs the train voices (one validation voice speaks each take once)")
    plan = []
    for take in splits["train"]:
        # by label: one draw per label, keyed apart from any take name
        group = take if labels is None else "label:" + labels[take]
        for p, v in enumerate(choose_voices(group, train_voices, train_passes, seed)):
            plan.append(("train", take, p, v))
    for take in splits["val"]:
        # drawn in either case: the seeds' use stays the same (and the first voice whatever val_passes)
        voices = choose_voices(take, train_voices, val_passes, seed + 1)
        for p, v in enumerate(voices if val_voice is None else [val_voice]):
            plan.append(("val", take, p, v))
    for take in splits["test"]:
        plan.append(("test", take, 0, test_voice))
    return plan


# ---------------------------------------------------------------- motion


@dataclass
class Take:
    """One SeG motion take: its file name, gesture row, variant, motion (60 fps) and active frame range."""

    name: str
    row: SheetRow
    variant: int
    motion: bvh.Motion
    active: tuple[int, int]  # first and last active frame (inclusive)

    @property
    def n_frames(self) -> int:
        """Frames in the take (at 60 fps)."""
        return self.motion.n_frames


def active_part(motion: bvh.Motion) -> tuple[int, int]:
    """First and last frame of the gesture's active part (wrist-speed rule, module docstring)."""
    from cgvu.skeleton import motion_positions

    sk = motion.skeleton
    idx = [sk.index(j) for j in ENERGY_JOINTS]
    pos = motion_positions(motion)[:, idx]  # (T, 2, 3) cm
    if len(pos) < 2:
        return 0, max(len(pos) - 1, 0)
    speed = np.linalg.norm(np.diff(pos, axis=0), axis=-1).max(axis=1) * motion.fps  # (T-1,) cm/s
    speed = np.concatenate([speed[:1], speed])  # frame t: speed arriving at t
    w = max(1, int(round(ENERGY_SMOOTH_S * motion.fps)))
    smooth = np.convolve(np.pad(speed, (w // 2, w - 1 - w // 2), mode="edge"), np.ones(w) / w, mode="valid")
    if smooth.max() <= 0:
        return 0, len(smooth) - 1
    on = np.flatnonzero(smooth >= ENERGY_FRACTION * smooth.max())
    return int(on[0]), int(on[-1])


def load_take(path: Path, row: SheetRow) -> Take:
    """Read a take's BVH; raises CorpusError unless it is at 60 fps."""
    m = bvh.read(path)
    if abs(m.fps - SEG_FPS) > 0.01:
        raise CorpusError(f"{path}: {m.fps:.3f} fps, expected {SEG_FPS}")
    return Take(path.name, row, parse_take_name(path.name)[1], m, active_part(m))


# ---------------------------------------------------------------- speech (runs in worker processes)


def _speech_job(job: tuple[str, object]) -> tuple[np.ndarray, list[Word], str]:
    """(sentence, voice) -> (16 kHz speech, word timings in it, "aligned" | "estimated")."""
    from cgvu.speech import align

    sentence, voice = job
    y = tts.synthesize(sentence, voice, sr=SAMPLE_RATE)  # edge silence <= tts.EDGE_SILENCE_S
    words = align.force_align(y, SAMPLE_RATE, sentence)
    status = "aligned"
    if not words:
        words, status = align.estimate_timings(y, SAMPLE_RATE, sentence), "estimated"
    return y, list(words), status


def _run_speech_jobs(jobs: list, workers: int, progress: bool) -> list:
    from tqdm import tqdm

    bar = dict(total=len(jobs), desc="speech (tts + alignment)", disable=not progress, file=sys.stderr)
    if workers <= 1 or len(jobs) <= 1:
        return [_speech_job(j) for j in tqdm(jobs, **bar)]
    # spawn, not fork: the parent may hold torch / BLAS threads; results come back in job order
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        return list(tqdm(pool.map(_speech_job, jobs, chunksize=4), **bar))


# ---------------------------------------------------------------- segments and recordings


@dataclass
class Segment:
    """One take with its synthesized speech (16 kHz) and word timings, padded to fit a recording."""

    split: str
    take: Take
    pass_index: int
    voice: object
    audio: np.ndarray  # synthesized speech, 16 kHz (edge silence <= 50 ms)
    words: list[Word]  # relative to the clip start
    alignment: str
    pad_before: int = 0  # frames holding the take's first frame
    pad_after: int = 0
    speech_offset_s: float = 0.0  # speech start within the segment
    performer: Take | None = None  # another take of the label warped onto the segment (takes_per_speech)
    performance: int = 0  # the render of the recording this segment is in (0: its own take)

    @property
    def n_frames(self) -> int:
        """Frames of the padded segment (60 fps)."""
        return self.pad_before + self.take.n_frames + self.pad_after

    @property
    def speech_s(self) -> float:
        """Length of the synthesized speech in seconds."""
        return len(self.audio) / SAMPLE_RATE


def place_speech(n_take_frames: int, active: tuple[int, int], speech_s: float) -> tuple[int, int, float]:
    """-> (pad_before, pad_after, speech start in the padded segment, s). Module docstring: timing."""
    take_s = n_take_frames / SEG_FPS
    centre = (active[0] + active[1] + 1) / 2 / SEG_FPS  # the active part's centre, s into the take
    extra = max(0, math.ceil((speech_s - take_s) * SEG_FPS - 1e-9))
    before = int(np.clip(round((speech_s / 2 - centre) * SEG_FPS), 0, extra))
    seg_s = (n_take_frames + extra) / SEG_FPS
    start = float(np.clip(before / SEG_FPS + centre - speech_s / 2, 0.0, max(0.0, seg_s - speech_s)))
    return before, extra - before, start


def _segment_values(seg: Segment) -> np.ndarray:
    if seg.performer is not None:
        a0 = seg.pad_before + seg.take.active[0]
        return warp_take(seg.performer, seg.n_frames, (a0, seg.pad_before + seg.take.active[1]))
    v = seg.take.motion.values
    return np.concatenate([np.repeat(v[:1], seg.pad_before, 0), v, np.repeat(v[-1:], seg.pad_after, 0)])


def _rotation_channels(sk: bvh.Skeleton) -> list[tuple[int, list[int], str]]:
    """Per joint with 3 rotation channels: (joint, channel columns in order of its Euler order, order)."""
    out = []
    for j, sl in enumerate(sk.channel_slices()):
        cols = [sl.start + k for k, c in enumerate(sk.channels[j]) if c in bvh.ROTATION_CHANNELS]
        if len(cols) == 3:
            out.append((j, cols, sk.rotation_order(j)))
    return out


def _root_position_columns(sk: bvh.Skeleton) -> list[int]:
    sl = sk.channel_slices()[0]
    cols = []
    for axis in bvh.POSITION_CHANNELS:
        if axis not in sk.channels[0]:
            raise CorpusError(f"root joint {sk.names[0]!r} has no {axis} channel")
        cols.append(sl.start + sk.channels[0].index(axis))
    return cols  # X, Y, Z columns


def transition(prev: np.ndarray, nxt: np.ndarray, n: int, sk: bvh.Skeleton) -> np.ndarray:
    """``n`` frames of channel values from frame ``prev`` to frame ``nxt`` (both excluded): per joint a
    quaternion slerp with smoothstep weights; positions blended with the same weights. Euler angles
    of the new frames are unwrapped against ``prev`` so no channel jumps by 360 degrees."""
    if n <= 0:
        return np.zeros((0, prev.shape[0]))
    t = np.arange(1, n + 1) / (n + 1)
    w = t * t * (3 - 2 * t)  # smoothstep: the blend leaves and reaches the two poses with zero speed
    out = prev[None] + w[:, None] * (nxt - prev)[None]  # positions (and a placeholder for rotations)
    for _, cols, order in _rotation_channels(sk):
        m0 = rotations.euler_to_matrix(np.deg2rad(prev[cols]), order)
        m1 = rotations.euler_to_matrix(np.deg2rad(nxt[cols]), order)
        ang = np.rad2deg(rotations.matrix_to_euler(rotations.slerp(m0, m1, w), order))
        out[:, cols] = np.unwrap(np.concatenate([prev[None, cols], ang]), period=360.0, axis=0)[1:]
    return out


def warp_take(take: Take, n_frames: int, active: tuple[int, int]) -> np.ndarray:
    """Channel values (``n_frames``, C) of ``take`` played over ``n_frames`` frames with its active
    part on frames ``active`` (first, last): time warped piecewise linearly (the rest before the
    active part, the active part, the rest after it each stretched on its own), each new frame a
    quaternion slerp between the take's two nearest frames (positions interpolated linearly).
    Euler angles are unwrapped along time, starting at the take's own range."""
    v = take.motion.values
    m = len(v)
    (a0, a1), (b0, b1) = active, take.active
    if a1 <= a0 or b1 <= b0 or m < 2:
        xs, ys = [0, n_frames - 1], [0, m - 1]  # no active part to align: stretch the whole take
    else:
        xs, ys = [a0, a1], [b0, b1]
        if a0 > 0:
            xs, ys = [0] + xs, [0] + ys
        if a1 < n_frames - 1:
            xs, ys = xs + [n_frames - 1], ys + [m - 1]
    src = np.interp(np.arange(n_frames), xs, ys) if n_frames > 1 else np.zeros(1)
    i0 = np.minimum(np.floor(src).astype(int), m - 2) if m >= 2 else np.zeros(n_frames, int)
    i1 = np.minimum(i0 + 1, m - 1)
    w = src - i0
    out = v[i0] + w[:, None] * (v[i1] - v[i0])  # positions (and a placeholder for rotations)
    for _, cols, order in _rotation_channels(take.motion.skeleton):
        mats = rotations.euler_to_matrix(np.deg2rad(v[:, cols]), order)  # (m, 3, 3)
        ang = np.rad2deg(rotations.matrix_to_euler(rotations.slerp(mats[i0], mats[i1], w), order))
        ang = np.unwrap(ang, period=360.0, axis=0)
        out[:, cols] = ang + 360.0 * np.round((v[i0[0], cols] - ang[0]) / 360.0)
    return out


@dataclass
class RecordingPlan:
    """How one built recording is laid out: its segments, the pauses (s) between them and each one's start frame."""

    stem: str
    split: str
    segments: list[Segment]
    pauses_s: list[float]  # before segment k (k >= 1)
    start_frames: list[int] = field(default_factory=list)
    n_frames: int = 0


def chunk_recordings(segments: list[Segment], pauses_s: list[float], recording_s: float) -> list[list[int]]:
    """Group consecutive segment indices into recordings of about ``recording_s`` (module docstring)."""
    groups: list[list[int]] = []
    cur: list[int] = []
    cur_s = 0.0
    for i, seg in enumerate(segments):
        d = seg.n_frames / SEG_FPS
        if cur and cur_s + pauses_s[i] + d / 2 > recording_s:
            groups.append(cur)
            cur, cur_s = [], 0.0
        cur_s += (pauses_s[i] if cur else 0.0) + d
        cur.append(i)
    if cur:
        if groups and cur_s < MIN_RECORDING_FRACTION * recording_s:
            groups[-1].extend(cur)
        else:
            groups.append(cur)
    return groups


def render_recording(rec: RecordingPlan, sk: bvh.Skeleton) -> tuple[bvh.Motion, np.ndarray, list[Word]]:
    """-> (motion in skeleton ``sk``, audio at 16 kHz, words) of one recording; fills
    rec.start_frames / rec.n_frames."""
    first = rec.segments[0].take.motion
    root_cols = _root_position_columns(sk)
    hcols = [root_cols[0], root_cols[2]]  # horizontal: X, Z (Y is up in SeG)
    blocks, starts = [], []
    running = np.zeros(2)
    frame = 0
    prev_last = None
    for k, seg in enumerate(rec.segments):
        vals = _segment_values(seg).copy()
        vals[:, hcols] += running - vals[0, hcols]
        if k:
            n_gap = int(round(rec.pauses_s[k] * SEG_FPS))
            gap = transition(prev_last, vals[0], n_gap, sk)
            blocks.append(gap)
            frame += n_gap
        starts.append(frame)
        blocks.append(vals)
        frame += len(vals)
        running = vals[-1, hcols]
        prev_last = vals[-1]
    values = np.concatenate(blocks)
    rec.start_frames, rec.n_frames = starts, len(values)
    n_samples = int(round(len(values) / SEG_FPS * SAMPLE_RATE))
    y = np.zeros(n_samples, dtype=np.float32)
    words: list[Word] = []
    for seg, f0 in zip(rec.segments, starts):
        a = int(round((f0 / SEG_FPS + seg.speech_offset_s) * SAMPLE_RATE))
        clip = seg.audio[: max(0, n_samples - a)]
        y[a : a + len(clip)] = clip
        off = a / SAMPLE_RATE
        words.extend(Word(w.word, round(w.start_s + off, 4), round(w.end_s + off, 4)) for w in seg.words)
    motion = bvh.Motion(sk, values, first.frame_time, decimals=first.decimals, frame_time_text=first.frame_time_text)
    return motion, y, words


# ---------------------------------------------------------------- the build


def _list_takes(seg_dir: Path, takes: list[str] | None) -> list[str]:
    bdir = seg_dir / "bvh"
    if not bdir.is_dir():
        raise FileNotFoundError(f"{bdir}: not found (expected the unpacked SeG release, see cgvu.paths.seg_dir)")
    present = sorted(p.name for p in bdir.iterdir() if p.suffix.lower() == ".bvh")
    if not present:
        raise FileNotFoundError(f"{bdir}: no .bvh file (expected the SeG release's takes, see cgvu.paths.seg_dir)")
    if takes is None:
        return present
    want = [t if t.lower().endswith(".bvh") else t + ".bvh" for t in takes]
    missing = sorted(set(want) - set(present))
    if missing:
        raise FileNotFoundError(f"{bdir}: no take(s) {missing[:5]}")
    return sorted(set(want))


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _prepare_out(out_dir: Path, overwrite: bool) -> Path:
    if out_dir.exists():
        if not out_dir.is_dir():
            raise FileExistsError(f"{out_dir} exists and is not a folder")
        if any(out_dir.iterdir()) and not overwrite:
            raise FileExistsError(f"{out_dir} is not empty; pass --overwrite (overwrite=True) to replace it")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    for stale in out_dir.parent.glob(f".{out_dir.name}.partial-*"):  # left by a killed build
        pid = stale.name.rsplit("-", 1)[-1]
        if pid.isdigit() and not _pid_alive(int(pid)):
            shutil.rmtree(stale, ignore_errors=True)
    tmp = out_dir.with_name(f".{out_dir.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    return tmp


def _finish_out(tmp: Path, out_dir: Path) -> None:
    old = None
    if out_dir.exists():
        old = out_dir.with_name(f".{out_dir.name}.old-{os.getpid()}")
        shutil.rmtree(old, ignore_errors=True)
        out_dir.rename(old)
    tmp.rename(out_dir)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@dataclass(frozen=True)
class _BuildSettings:
    """The settings of one :func:`build_seg_corpus` run (see its parameters), checked."""

    seg_dir: Path
    out_dir: Path
    seed: int
    recording_s: float
    train_passes: int
    val_passes: int
    workers: int | None  # None: resolved by _build_settings
    progress: bool
    test_voice: tts.Voice | tts.NeuralVoice
    val_voice: tts.Voice | tts.NeuralVoice | None
    voices_by: str
    takes_per_speech: int = 1


def build_seg_corpus(
    seg_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    seed: int = 0,
    takes: list[str] | None = None,
    recording_s: float = 60.0,
    progress: bool = True,
    overwrite: bool = False,
    train_passes: int = TRAIN_PASSES,
    workers: int | None = None,
    test_voice: tts.Voice | tts.NeuralVoice = tts.TEST_VOICE,
    val_voice: tts.Voice | tts.NeuralVoice | None = None,
    val_passes: int = 1,
    voices_by: str = "take",
    takes_per_speech: int = 1,
) -> dict:
    """Build the SeG speech + motion corpus into ``out_dir`` (GENEA 2020 layout) and return the report.

    seg_dir:      the unpacked release (``bvh/``, ``SeG_list.xlsx``), e.g. ``cgvu.paths.seg_dir()``
    takes:        a subset of take file names (tests); the split rule then applies within the subset
    recording_s:  target recording length
    overwrite:    replace a non-empty ``out_dir`` (else FileExistsError)
    train_passes: times each train take appears (each time with another voice), >= 2 recommended
    val_passes:   times each validation take appears (each time with another train voice): more
                  speech to choose models on, the same validation motion; train and test unchanged
    voices_by:    "take" (each train take draws its voices) or "label" (a label's train takes share
                  them: one clip for all its takes in a pass; :data:`VOICES_BY`); validation and
                  test do not change
    takes_per_speech: renders of every train recording, each with the label's next train take
                  warped onto each segment (module docstring: takes per speech); 1: each take its own
    workers:      processes for TTS + alignment (default min(2, CPUs)); results do not depend on it.
                  Workers are spawned: a script calling this needs ``if __name__ == "__main__":``

    The corpus is built in a hidden sibling folder and renamed onto ``out_dir`` at the end, so a
    failure leaves no half-built corpus. ``manifest.json`` has one entry per segment: recording stem,
    split, pass, start_s / end_s (segment in the recording), speech_start_s / speech_end_s, take file
    name (the motion's), speech_take (the take the speech was laid out on), performance (the
    render), label, sheet row, semantic index, sentence, voice name / rate_wpm / pitch, alignment
    ("aligned" | "estimated"), active_start_s / active_end_s (the gesture's active part in the
    recording), pad_before / pad_after (held frames), pause_before_s.
    """
    t0 = time.time()
    speech_opts = (test_voice, val_voice, voices_by, takes_per_speech)
    s = _build_settings(seg_dir, out_dir, seed, recording_s, train_passes, val_passes, workers, progress, *speech_opts)
    names, mapping, unmapped = _read_takes(s.seg_dir, takes)
    splits = split_takes(mapping)
    plan = _voice_plan(s, splits, mapping)
    tmp = _prepare_out(s.out_dir, overwrite)
    try:
        loaded, sk0, max_offset_diff = _load_takes(s.seg_dir, mapping, progress)
        jobs = sorted({(mapping[take].sentence, v) for _, take, _, v in plan}, key=lambda j: (j[0], _voice_key(j[1])))
        results = dict(zip(jobs, _run_speech_jobs(jobs, s.workers, progress)))
        recordings = _plan_recordings(_segments_by_pass(plan, mapping, loaded, results), seed, recording_s)
        recordings = _other_performances(recordings, takes_per_speech)
        manifest, max_mismatch = _write_recordings(tmp, recordings, sk0, progress)
        split_stems = {sp: [r.stem for r in recordings if r.split == sp] for sp in SPLIT_NAMES}
        atomic_write_text(tmp / "splits.json", json.dumps(split_stems, indent=1))
        atomic_write_text(tmp / "manifest.json", json.dumps(manifest, indent=1))
        report = {
            **_report_inputs(s, names, mapping, unmapped),
            **_report_outcome(s, splits, plan, results, recordings, manifest),
            "max_audio_motion_mismatch_s": round(max_mismatch, 6),
            "max_bone_offset_difference_cm": round(max_offset_diff, 6),
            "workers": s.workers,
        }
        report["build_time_s"] = round(time.time() - t0, 1)
        atomic_write_text(tmp / "build_report.json", json.dumps(report, indent=1))
        _finish_out(tmp, s.out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return report


def _build_settings(*fields) -> _BuildSettings:
    """A :class:`_BuildSettings` from its fields in order, checked (ValueError, RuntimeError inside a
    spawned worker), the paths made Paths and the worker count resolved."""
    s = _BuildSettings(*fields)
    if s.recording_s <= 0:
        raise InputError(f"recording_s must be positive, got {s.recording_s}")
    if s.voices_by not in VOICES_BY:
        raise InputError(f"voices_by must be one of {', '.join(VOICES_BY)}, got {s.voices_by!r}")
    if not isinstance(s.takes_per_speech, int) or s.takes_per_speech < 1:
        raise InputError(f"takes_per_speech must be a whole number >= 1, got {s.takes_per_speech!r}")
    n_workers = s.workers if s.workers is not None else min(2, os.cpu_count() or 1)
    if n_workers > 1 and multiprocessing.parent_process() is not None:
        # a spawned worker re-runs an unguarded main script: fail at once instead of building again
        raise RuntimeError(
            "build_seg_corpus with workers > 1 was called inside a worker process; call it "
            "under `if __name__ == '__main__':` in scripts, or pass workers=1"
        )
    return replace(s, seg_dir=Path(s.seg_dir), out_dir=Path(s.out_dir), workers=n_workers)


def _voice_plan(s: _BuildSettings, splits: dict[str, list[str]], mapping: dict[str, SheetRow]) -> list:
    """:func:`plan_voices` with the build's settings (the train voices drawn per label or per take)."""
    return plan_voices(
        splits,
        tuple(tts.TRAIN_VOICES),
        s.test_voice,
        seed=s.seed,
        train_passes=s.train_passes,
        val_voice=s.val_voice,
        val_passes=s.val_passes,
        labels={t: r.key for t, r in mapping.items()} if s.voices_by == "label" else None,
    )


def _read_takes(seg_dir: Path, takes: list[str] | None) -> tuple[list[str], dict[str, SheetRow], list[str]]:
    """The take file names found (or the ``takes`` subset), their sheet rows (take -> row) and the
    takes no row matches (warned about and left out); ValueError if none matches."""
    names = _list_takes(seg_dir, takes)
    rows = read_sheet(seg_dir / "SeG_list.xlsx")
    mapping, unmapped = map_takes(names, rows)
    if not mapping:
        raise CorpusError(
            f"none of the {len(names)} take(s) in {seg_dir / 'bvh'} matches a row of {seg_dir / 'SeG_list.xlsx'} "
            f"(first: {names[:3]}); expected the SeG release's file names"
        )
    if unmapped:
        warnings.warn(f"{len(unmapped)} SeG take(s) match no sheet row and are left out: {unmapped}")
    return names, mapping, unmapped


def _load_takes(seg_dir: Path, mapping: dict[str, SheetRow], progress: bool) -> tuple[dict[str, Take], bvh.Skeleton, float]:
    """Load every mapped take; returns them (name -> Take), the corpus skeleton (the first take's)
    and the largest bone offset difference from it (cm). ValueError if a take's joint hierarchy
    differs or an offset differs by more than :data:`SKELETON_OFFSET_TOL_CM`."""
    from tqdm import tqdm

    loaded = {
        n: load_take(seg_dir / "bvh" / n, mapping[n])
        for n in tqdm(sorted(mapping), desc="takes", disable=not progress, file=sys.stderr)
    }
    sk0 = loaded[min(loaded)].motion.skeleton  # one skeleton for the whole corpus
    max_offset_diff = 0.0
    for t in loaded.values():
        sk = t.motion.skeleton
        if sk.names != sk0.names or sk.channels != sk0.channels or not np.array_equal(sk.parents, sk0.parents):
            raise CorpusError(f"{t.name}: joint hierarchy differs from {min(loaded)}")
        max_offset_diff = max(max_offset_diff, float(np.abs(sk.offsets - sk0.offsets).max()))
    if max_offset_diff > SKELETON_OFFSET_TOL_CM:
        raise CorpusError(
            f"bone offsets differ between takes by up to {max_offset_diff:.3f} cm (tolerance {SKELETON_OFFSET_TOL_CM} cm)"
        )
    return loaded, sk0, max_offset_diff


def _segments_by_pass(
    plan, mapping: dict[str, SheetRow], loaded: dict[str, Take], results: dict
) -> dict[str, list[list[Segment]]]:
    """The plan's segments (take + voice + its speech, placed in the take) per split and pass:
    split -> pass -> segments, in plan order."""
    per_split: dict[str, list[list[Segment]]] = {s: [] for s in SPLIT_NAMES}
    for split, take, p, v in plan:
        y, words, status = results[(mapping[take].sentence, v)]
        seg = Segment(split, loaded[take], p, v, y, words, status)
        seg.pad_before, seg.pad_after, seg.speech_offset_s = place_speech(seg.take.n_frames, seg.take.active, seg.speech_s)
        passes = per_split[split]
        while len(passes) <= p:
            passes.append([])
        passes[p].append(seg)
    return per_split


def _plan_recordings(per_split: dict[str, list[list[Segment]]], seed: int, recording_s: float) -> list[RecordingPlan]:
    """Order each split's segments (each pass shuffled by ``seed``), draw the pauses between them
    (whole frames) and chunk them into recordings of about ``recording_s`` seconds; the recordings
    are named ``TestSeq<k>`` (test) and ``Recording_<k>`` (the others), numbered in split order."""
    recordings: list[RecordingPlan] = []
    split_ids = {s: i for i, s in enumerate(SPLIT_NAMES)}
    for split in SPLIT_NAMES:
        ordered: list[Segment] = []
        for p, segs in enumerate(per_split[split]):
            segs = sorted(segs, key=lambda s: s.take.name)
            perm = np.random.default_rng([seed, split_ids[split], p]).permutation(len(segs))
            ordered.extend(segs[i] for i in perm)
        if not ordered:
            continue
        pauses = np.random.default_rng([seed, split_ids[split], 1000]).uniform(*PAUSE_RANGE_S, len(ordered))
        pauses = np.round(pauses * SEG_FPS) / SEG_FPS  # whole frames
        pauses[0] = 0.0
        for g in chunk_recordings(ordered, list(pauses), recording_s):
            recordings.append(RecordingPlan("", split, [ordered[i] for i in g], [0.0] + [float(pauses[i]) for i in g[1:]]))
    _name_recordings(recordings)
    return recordings


def _name_recordings(recordings: list[RecordingPlan]) -> None:
    """Stems in list order: ``TestSeq<k>`` for the test split, ``Recording_<k>`` for the others."""
    n_rec = n_test = 0
    for rec in recordings:
        if rec.split == "test":
            n_test += 1
            rec.stem = f"TestSeq{n_test:03d}"
        else:
            n_rec += 1
            rec.stem = f"Recording_{n_rec:03d}"


def _other_performances(recordings: list[RecordingPlan], takes_per_speech: int) -> list[RecordingPlan]:
    """The recordings with each train recording followed by its ``takes_per_speech - 1`` other
    renders (module docstring: takes per speech), renamed; the other splits' unchanged."""
    if takes_per_speech == 1:
        return recordings
    by_label: dict[str, list[Take]] = {}
    for take in {sg.take.name: sg.take for r in recordings if r.split == "train" for sg in r.segments}.values():
        by_label.setdefault(take.row.key, []).append(take)
    for takes in by_label.values():
        takes.sort(key=lambda t: (t.variant, t.name))
    place = {t.name: i for takes in by_label.values() for i, t in enumerate(takes)}  # a take's place in its label's
    out = []
    for rec in recordings:
        out.append(rec)
        if rec.split != "train":
            continue
        for k in range(1, takes_per_speech):
            segs = []
            for sg in rec.segments:
                takes = by_label[sg.take.row.key]
                other = takes[(place[sg.take.name] + k) % len(takes)]
                segs.append(replace(sg, performer=None if other is sg.take else other, performance=k))
            out.append(RecordingPlan("", "train", segs, list(rec.pauses_s)))
    _name_recordings(out)
    return out


def _write_recordings(tmp: Path, recordings: list[RecordingPlan], sk0: bvh.Skeleton, progress: bool) -> tuple[list[dict], float]:
    """Render and write every recording (Audio/*.wav, Motion/*.bvh, Transcripts/*.json under ``tmp``);
    returns the manifest (one entry per segment) and the largest audio / motion length mismatch (s)."""
    from tqdm import tqdm

    for sub in ("Audio", "Motion", "Transcripts"):
        (tmp / sub).mkdir()
    manifest = []
    max_mismatch = 0.0
    for rec in tqdm(recordings, desc="recordings", disable=not progress, file=sys.stderr):
        motion, y, words = render_recording(rec, sk0)
        write_wav(tmp / "Audio" / f"{rec.stem}.wav", y, SAMPLE_RATE)
        bvh.write(motion, tmp / "Motion" / f"{rec.stem}.bvh")
        write_genea_json(tmp / "Transcripts" / f"{rec.stem}.json", words)
        max_mismatch = max(max_mismatch, abs(motion.n_frames / SEG_FPS - len(y) / SAMPLE_RATE))
        manifest.extend(_manifest_entries(rec))
    return manifest, max_mismatch


def _manifest_entries(rec: RecordingPlan) -> list[dict]:
    """The manifest entries of one rendered recording (``rec.start_frames`` filled), one per
    segment; times in seconds in the recording, rounded to 0.1 ms."""
    entries = []
    for k, (seg, f0) in enumerate(zip(rec.segments, rec.start_frames)):
        t_take = (f0 + seg.pad_before) / SEG_FPS
        sp0 = round(round((f0 / SEG_FPS + seg.speech_offset_s) * SAMPLE_RATE) / SAMPLE_RATE, 4)
        entries.append(
            {
                "recording": rec.stem,
                "split": rec.split,
                "pass": seg.pass_index,
                "start_s": round(f0 / SEG_FPS, 4),
                "end_s": round((f0 + seg.n_frames) / SEG_FPS, 4),
                "speech_start_s": sp0,
                "speech_end_s": round(sp0 + seg.speech_s, 4),
                "take": (seg.performer or seg.take).name,  # the performance in the motion
                "speech_take": seg.take.name,  # the take the speech was laid out on (takes per speech)
                "performance": seg.performance,
                "label": seg.take.row.label,
                "sheet_row": seg.take.row.row,
                "semantic_index": seg.take.row.index,
                "sentence": seg.take.row.sentence,
                **_voice_dict(seg.voice, "voice"),
                "alignment": seg.alignment,
                "active_start_s": round(t_take + seg.take.active[0] / SEG_FPS, 4),  # a performer's lies there too
                "active_end_s": round(t_take + (seg.take.active[1] + 1) / SEG_FPS, 4),
                "pad_before": seg.pad_before,
                "pad_after": seg.pad_after,
                "pause_before_s": round(rec.pauses_s[k], 4),
            }
        )
    return entries


def _report_inputs(s: _BuildSettings, names: list[str], mapping: dict[str, SheetRow], unmapped: list[str]) -> dict:
    """The build report's first part: the settings and the takes found and mapped."""
    return {
        "seg_dir": str(s.seg_dir),
        "out_dir": str(s.out_dir),
        "seed": s.seed,
        "recording_s": s.recording_s,
        "train_passes": s.train_passes,
        "val_passes": s.val_passes,
        "voices_by": s.voices_by,
        "takes_per_speech": s.takes_per_speech,
        "takes_found": len(names),
        "takes_mapped": len(mapping),
        "unmapped_takes": unmapped,
        "labels": len({r.key for r in mapping.values()}),
    }


def _report_outcome(
    s: _BuildSettings, splits, plan, results: dict, recordings: list[RecordingPlan], manifest: list[dict]
) -> dict:
    """The build report's counts: per split, durations, speech alignment, voices and held frames."""
    n_aligned_clips = sum(r[2] == "aligned" for r in results.values())
    seg_status = [m["alignment"] for m in manifest]
    pair_ok = all(len({_voice_key(v) for v in _voices_of(plan, t)}) >= min(2, s.train_passes) for t in splits["train"])
    counts = {}
    for sp in SPLIT_NAMES:
        recs = [r for r in recordings if r.split == sp]
        counts[sp] = {
            "takes": len(splits[sp]),
            "segments": sum(len(r.segments) for r in recs),
            "recordings": len(recs),
            "duration_s": round(sum(r.n_frames for r in recs) / SEG_FPS, 2),
        }
    total_s = sum(r.n_frames for r in recordings) / SEG_FPS
    all_segs = [sg for r in recordings for sg in r.segments]
    speech_s = sum(sg.speech_s for sg in all_segs)
    return {
        "splits": counts,
        "total_duration_s": round(total_s, 2),
        "total_hours": round(total_s / 3600, 4),
        "speech_fraction": round(speech_s / total_s, 4) if total_s else 0.0,
        "clips": len(results),
        "clips_aligned": n_aligned_clips,
        "alignment_success_rate": round(n_aligned_clips / len(results), 4) if results else None,
        "segments_aligned": seg_status.count("aligned"),
        "segments_estimated": seg_status.count("estimated"),
        "estimated_clips": sorted({f"{st} | {_voice_dict(v)['name']}" for (st, v), r in results.items() if r[2] != "aligned"}),
        "train_takes_with_distinct_voices": pair_ok,
        "train_labels_with_one_speech_for_several_takes": _labels_sharing_speech(plan, splits),
        "train_voices": [_voice_dict(v) for v in tts.TRAIN_VOICES],
        "test_voice": _voice_dict(s.test_voice),
        "val_voice": None if s.val_voice is None else _voice_dict(s.val_voice),
        "sentences_longer_than_take": sum(1 for sg in all_segs if sg.pad_before + sg.pad_after),
        "held_frames_s": round(sum(sg.pad_before + sg.pad_after for sg in all_segs) / SEG_FPS, 2),
        **_warp_extent(all_segs),
    }


def _warp_extent(segs: list[Segment]) -> dict:
    """How far :func:`warp_take` stretched the performers' active parts (their length over the
    own take's: > 1 played faster); empty without performers."""
    r = [
        (sg.performer.active[1] - sg.performer.active[0]) / max(1, sg.take.active[1] - sg.take.active[0])
        for sg in segs
        if sg.performer is not None
    ]
    if not r:
        return {}
    return {
        "performers": len(r),
        "performer_speed_median": round(float(np.median(r)), 3),
        "performer_speed_range": [round(float(np.min(r)), 3), round(float(np.max(r)), 3)],
    }


def _voice_dict(v, name_key: str = "name") -> dict:
    if isinstance(v, tts.NeuralVoice):
        return {name_key: v.label, "length_scale": v.length_scale}
    return {name_key: v.name, "rate_wpm": v.rate_wpm, "pitch": v.pitch}


def _voices_of(plan, take):
    return [v for s, t, _, v in plan if t == take and s == "train"]


def _labels_sharing_speech(plan, splits) -> int:
    """Labels whose train takes (two or more) speak with the same voices, pass by pass: with
    ``voices_by="label"`` every label with two train takes, with "take" (nearly) none."""
    by_label: dict[str, list[tuple]] = {}
    for take in splits["train"]:
        by_label.setdefault(parse_take_name(take)[0], []).append(tuple(_voice_key(v) for v in _voices_of(plan, take)))
    return sum(len(v) >= 2 and len(set(v)) == 1 for v in by_label.values())
