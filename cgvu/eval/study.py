"""Analysis helpers for the state study (``notebooks/state_study.ipynb``): what the SRRFC states
select, measured against the motion, the speech and the words.

Conventions: per-frame series at 20 fps, frame ``i`` is time ``i / fps`` s (``cgvu.speech.audio``); joint
positions ``(T, J, 3)`` in cm with Y up (``cgvu.skeleton.forward_kinematics``). Discrete series are
integer arrays ``(T,)``; any integer values are allowed (they are relabelled internally).

- :func:`mutual_information_bits`, :func:`entropy_bits`: plug-in estimates in bits.
- :func:`mi_against_shifts`: MI between a state sequence and a feature, with a chance level from
  circularly time-shifted copies of the states (keeps each series' autocorrelation, breaks their
  alignment), so an MI that is only estimator bias or slow drift shows up as "at chance".
- :func:`quantile_bins`: equal-count bins of a continuous feature.
- :func:`wrist_speed_height`: hand speed and hand height of a motion.
- :func:`per_state_means`: mean of a feature over the frames where each state is selected.
- :func:`frame_annotations`: per-frame speech on/off, gesture phase and label of a recording of a
  SeG-built corpus, from its ``manifest.json`` (``cgvu.corpus.seg``).
- :func:`speech_energy_db`: frame energy of speech from the 27-band log-mel.
- :func:`forcing_study`: every (module, state) forced over a time range against free samples of the
  same seed: how far the forced motion moves inside the range and after it (:class:`ForcingStudy`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from cgvu import joints, timeline
from cgvu.errors import InputError
from cgvu.eval import metrics
from cgvu.speech import audio

FPS = timeline.FPS
PHASES = ("pause", "hold", "active")  # frame_annotations: between segments / in a segment / active part
NO_LABEL = "(pause)"  # label of frames between segments


def _as_codes(x, name: str) -> np.ndarray:
    x = np.asarray(x)
    if x.ndim != 1:
        raise ValueError(f"{name} must be a 1-D sequence of discrete values (T,), got shape {x.shape}")
    if x.dtype.kind not in "iub":
        raise ValueError(f"{name} must hold integers (discrete codes), got dtype {x.dtype}")
    return np.unique(x, return_inverse=True)[1].ravel()


def entropy_bits(x) -> float:
    """Plug-in entropy (bits) of a discrete sequence (T,)."""
    c = np.bincount(_as_codes(x, "x"))
    p = c[c > 0] / c.sum()
    return float(-(p * np.log2(p)).sum())


def mutual_information_bits(x, y) -> float:
    """Plug-in mutual information I(X; Y) in bits between two discrete sequences of equal length (T,).

    Equals :func:`entropy_bits` of ``x`` when ``y`` is a relabelling of ``x``; >= 0 always, and
    biased upwards for short sequences with many values (compare with :func:`mi_against_shifts`)."""
    a, b = _as_codes(x, "x"), _as_codes(y, "y")
    if len(a) != len(b):
        raise ValueError(f"x and y must have the same length, got {len(a)} and {len(b)}")
    if len(a) == 0:
        raise ValueError("x and y are empty")
    return _mi_codes(a, b, a.max() + 1, b.max() + 1)


def _mi_codes(a: np.ndarray, b: np.ndarray, na: int, nb: int) -> float:
    joint = np.bincount(a * nb + b, minlength=na * nb).reshape(na, nb) / len(a)  # (na, nb)
    pa, pb = joint.sum(1, keepdims=True), joint.sum(0, keepdims=True)
    nz = joint > 0
    return float(max(0.0, (joint[nz] * np.log2(joint[nz] / (pa @ pb)[nz])).sum()))


@dataclass(frozen=True)
class MIResult:
    """Observed MI and its chance level (bits). ``p_value``: fraction of shifted copies (plus one)
    whose MI reaches the observed one; ``excess_bits`` = observed - chance mean."""

    mi_bits: float
    null_mean_bits: float
    null_p95_bits: float
    p_value: float
    n_frames: int
    n_shifts: int
    feature_entropy_bits: float

    @property
    def excess_bits(self) -> float:
        """Observed MI above the chance mean, in bits."""
        return self.mi_bits - self.null_mean_bits


def mi_against_shifts(
    states: Sequence[np.ndarray], features: Sequence[np.ndarray], n_shifts: int = 200, min_shift_frames: int = 100, seed: int = 0
) -> MIResult:
    """MI between states and a feature pooled over several sequences, against a shifted-time baseline.

    states, features: lists of discrete sequences, pair ``i`` of equal length ``T_i`` (one pair per
    recording and sample). The observed MI pools all frames. Chance: ``n_shifts`` times, every state
    sequence is rolled by its own random offset in ``[min_shift_frames, T_i - min_shift_frames]``
    (default 5 s at 20 fps) and the pooled MI recomputed. Values are relabelled jointly over all
    sequences, so state k means the same state everywhere. Raises ValueError for a sequence shorter
    than ``2 * min_shift_frames + 1`` frames.
    """
    if len(states) != len(features) or not states:
        raise ValueError(f"need the same, non-zero number of state and feature sequences, got {len(states)} and {len(features)}")
    if n_shifts < 1 or min_shift_frames < 1:
        raise ValueError(f"n_shifts and min_shift_frames must be >= 1, got {n_shifts}, {min_shift_frames}")
    lengths = [len(s) for s in states]
    for i, (s, f) in enumerate(zip(states, features)):
        if len(s) != len(f):
            raise ValueError(f"pair {i}: states have {len(s)} frames, the feature {len(f)}")
        if len(s) < 2 * min_shift_frames + 1:
            raise ValueError(
                f"pair {i}: {len(s)} frames is too short for shifts of at least {min_shift_frames} frames; lower min_shift_frames"
            )
    a_all = _as_codes(np.concatenate([np.asarray(s) for s in states]), "states")
    b_all = _as_codes(np.concatenate([np.asarray(f) for f in features]), "features")
    na, nb = a_all.max() + 1, b_all.max() + 1
    bounds = np.cumsum([0] + lengths)
    a_parts = [a_all[bounds[i] : bounds[i + 1]] for i in range(len(lengths))]
    observed = _mi_codes(a_all, b_all, na, nb)
    rng = np.random.default_rng(seed)
    null = np.empty(n_shifts)
    for k in range(n_shifts):  # loops over shifts and sequences; each MI is vectorised over frames
        shifted = np.concatenate([np.roll(p, rng.integers(min_shift_frames, len(p) - min_shift_frames + 1)) for p in a_parts])
        null[k] = _mi_codes(shifted, b_all, na, nb)
    return MIResult(
        observed,
        float(null.mean()),
        float(np.quantile(null, 0.95)),
        float((1 + (null >= observed - 1e-12).sum()) / (1 + n_shifts)),
        int(len(a_all)),
        int(n_shifts),
        entropy_bits(b_all),
    )


def quantile_bins(values, n_bins: int, reference=None) -> np.ndarray:
    """Equal-count bins (T,) int in [0, n_bins) of a continuous series; edges are the quantiles of
    ``reference`` (default ``values`` itself; pass the pooled series to bin several recordings alike)."""
    v = np.asarray(values, dtype=np.float64)
    ref = v if reference is None else np.asarray(reference, dtype=np.float64)
    if n_bins < 2:
        raise ValueError(f"n_bins must be >= 2, got {n_bins}")
    if not (np.isfinite(v).all() and np.isfinite(ref).all()) or ref.size == 0:
        raise ValueError("values and reference must be finite and non-empty")
    edges = np.quantile(ref, np.linspace(0, 1, n_bins + 1)[1:-1])  # (n_bins - 1,) inner edges
    return np.searchsorted(edges, v, side="right").astype(np.int64)


def wrist_speed_height(positions: np.ndarray, joint_names: Sequence[str], fps: float = FPS) -> tuple[np.ndarray, np.ndarray]:
    """Hand speed (T,) in cm/s and hand height (T,) in cm of a motion ``(T, J, 3)``.

    Both are hip-centric (``cgvu.eval.metrics.hip_centric``), so walking or swaying of the whole body does
    not count: speed is the mean of the two wrists' speeds |p[t] - p[t-1]| * fps (frame 0 repeats
    frame 1's value), height the mean of the two wrists' Y above the Hips.
    """
    rel = metrics.hip_centric(positions, joint_names)
    if rel.shape[0] < 2:
        raise ValueError(f"need at least 2 frames, got {rel.shape[0]}")
    w = joints.wrist_indices(joint_names)
    sp = metrics.joint_speeds(rel[:, w], fps).mean(axis=1)  # (T-1,)
    return np.concatenate([sp[:1], sp]), rel[:, w, 1].mean(axis=1)


def per_state_means(states, values, n_states: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean of ``values`` (T,) over the frames where ``states`` (T,) == k, for k < n_states.

    Returns (means (K,), counts (K,)); the mean is NaN for a state never selected."""
    s = np.asarray(states)
    v = np.asarray(values, dtype=np.float64)
    if s.shape != v.shape or s.ndim != 1:
        raise ValueError(f"states and values must be (T,) of equal length, got {s.shape} and {v.shape}")
    if s.size and (s.min() < 0 or s.max() >= n_states):
        raise ValueError(f"states must lie in [0, {n_states}), got {s.min()}..{s.max()}")
    counts = np.bincount(s, minlength=n_states)
    sums = np.bincount(s, weights=v, minlength=n_states)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return means, counts


@dataclass
class FrameAnnotations:
    """Per-frame facts of one recording of a SeG-built corpus, from its manifest.

    speech (T,) bool: inside the synthesized sentence; phase (T,) int: index into :data:`PHASES`
    (0 pause between segments, 1 in a segment outside the gesture's active part, 2 active part);
    label (T,) int: index into ``labels`` (``labels[0]`` is :data:`NO_LABEL`, for pauses)."""

    speech: np.ndarray
    phase: np.ndarray
    label: np.ndarray
    labels: list[str]


def frame_annotations(manifest: Sequence[dict], recording: str, n_frames: int, fps: float = FPS) -> FrameAnnotations:
    """Speech on/off, gesture phase and gesture label per frame of ``recording`` (see the class).

    manifest: the entries of the corpus's ``manifest.json`` (``cgvu.corpus.seg.build_seg_corpus``);
    those of other recordings are ignored. Frame i (time i / fps) is inside [start, end) intervals."""
    entries = [e for e in manifest if e["recording"] == recording]
    if not entries:
        raise ValueError(f"the manifest has no segment of recording {recording!r}")
    t = timeline.frame_times(n_frames, fps)
    speech = np.zeros(n_frames, bool)
    phase = np.zeros(n_frames, np.int64)
    label = np.zeros(n_frames, np.int64)
    labels = [NO_LABEL]
    for e in entries:
        seg = (t >= e["start_s"]) & (t < e["end_s"])
        if e["label"] not in labels:
            labels.append(e["label"])
        label[seg] = labels.index(e["label"])
        phase[seg] = 1
        phase[(t >= e["active_start_s"]) & (t < e["active_end_s"]) & seg] = 2
        speech |= (t >= e["speech_start_s"]) & (t < e["speech_end_s"])
    return FrameAnnotations(speech, phase, label, labels)


def speech_energy_db(y: np.ndarray, sr: int = audio.SAMPLE_RATE) -> np.ndarray:
    """Frame energy (n_frames,) in dB of speech samples: 10 log10 of the summed 27-band mel power
    of ``cgvu.speech.audio.log_mel`` (same frames and frame-count rule)."""
    mel = audio.log_mel(y, sr)  # (T, 27) natural log of power
    return (10.0 * np.log10(np.exp(mel.astype(np.float64)).sum(axis=1))).astype(np.float64)


@dataclass(frozen=True)
class ForcingStudy:
    """What forcing each state did (:func:`forcing_study`): distances in cm, mean upper-body joint
    distance (hip-centric, ``metrics.upper_body_positions``) between a forced sample and its free
    twin (the same seed), averaged over the samples."""

    span_s: tuple[float, float]  # the forced range
    inside_cm: np.ndarray  # (M, K) inside the forced range
    after_cm: np.ndarray  # (M, K) in the second after it
    free_apart_cm: float  # two free samples apart inside the range (metrics.pairwise_diversity)
    samples: int

    def modules_moved(self, reference_cm: float) -> np.ndarray:
        """(M,) bool: the modules with at least one state that moves the motion inside the range by
        ``reference_cm`` or more (e.g. the natural take-pair distance: forcing makes another performance)."""
        return (self.inside_cm >= reference_cm).any(axis=1)


def forcing_study(pipe, request, span_s: tuple[float, float]) -> ForcingStudy:
    """Force every (module, state) of ``pipe``'s model over ``span_s`` (seconds) for the speech of
    ``request`` (a GenerationRequest; its samples, seed and temperature are used, its forcing
    replaced), each against the free samples of the same seed: M x K + 1 generations."""
    from cgvu.pipeline import ForceState

    a, b = span_s
    fr = slice(*timeline.frame_span(a, b))
    after = slice(fr.stop, fr.stop + FPS)
    names = pipe.model.skeleton.names

    def upper(req):
        r = pipe.generate(req)
        return r, np.stack([metrics.upper_body_positions(smp.positions, names) for smp in r.samples])  # (S, T, J, 3)

    # at the model's rate, on its own skeleton, without the text check (the speech is the same M x K + 1 times)
    request = replace(request, fps=FPS, render=False, target_skeleton=None, joint_map=None, check_text=False)
    first, free = upper(replace(request, force=[]))
    request = replace(request, text=None, transcript=list(first.words))  # the words timed once, not M x K more times
    if fr.stop > free.shape[1] or fr.stop <= fr.start:
        raise InputError(f"the forced range {a:g}-{b:g} s must lie inside the speech ({free.shape[1] / FPS:g} s)")
    cfg = pipe.model.config.model
    inside, later = np.zeros((cfg.n_modules, cfg.n_states)), np.zeros((cfg.n_modules, cfg.n_states))
    for m in range(cfg.n_modules):
        for k in range(cfg.n_states):
            forced = upper(replace(request, force=[ForceState(m, k, a, b)]))[1]
            d = np.linalg.norm(forced - free, axis=-1).mean(-1)  # (S, T) cm
            inside[m, k] = d[:, fr].mean()
            later[m, k] = d[:, after].mean() if d[:, after].size else 0.0
    apart = metrics.pairwise_diversity(free[:, fr]) if len(free) > 1 else 0.0
    return ForcingStudy((a, b), inside, later, float(apart), len(free))
