"""Objective evaluation of a checkpoint (and its ablations) against natural motion and baselines.

    evaluate(corpus_dir, out_dir, checkpoint, split="test", samples=3, seed=0, ablations={...})
        -> report dict; writes OUT/report.json, OUT/report.md, OUT/timings.json and PNG plots

Conditions (rows of the report; GENEA 2020's practice):

- ``N``: the natural motion of each recording of the split, paired with its own speech.
- ``M``: the same natural clips, each paired with the speech (audio onsets, gesture labels) of
  another recording of the split: a derangement of the recordings fixed by ``seed``. The motion
  clips are N's, unchanged and in N's order, so every metric that looks at motion alone (jerk,
  acceleration, speed histograms, FGD, L1 diversity) gives *exactly* N's value: such a metric
  cannot judge appropriateness, and the report says so. The speech side is cropped to the
  overlap of the two recordings (onsets after the motion's last frame and segments ending after
  it are dropped; :data:`SEGMENT_END_TOLERANCE`).
- ``static``: the training mean pose (mean pose vector, re-orthonormalised by the pose codec)
  held for every frame of each recording; a deterministic system, so its ``samples`` draws are
  identical (pairwise diversity 0).
- ``model`` and each ablation: the checkpoint run through :class:`cgvu.pipeline.Pipeline` on each
  recording's own audio and transcript (``Transcripts/<stem>.json``; without one the pipeline's
  aligner/recogniser runs, as for users), ``samples`` samples, request seed
  ``seed * 1000 + recording index`` (the pipeline then gives sample k its own Gumbel stream).

Every metric is computed per *draw* (one clip per recording: N, M have one draw, the model
conditions ``samples``) and averaged over the draws (``std`` over draws in report.json), so each
condition's value rests on the same number of clips, frames and windows as N's. Metrics, on
hip-centric upper-body joint positions (cm, 20 fps, :func:`cgvu.eval.metrics.upper_body_positions`):

- jerk, acceleration (cm/s^3, cm/s^2), pooled over all frames of the draw, and their ratio to N;
- Hellinger distance of speed histograms to N's: the wrists, and all upper-body joints but the
  Hips (mean over joints);
- FGD for windows of 30 and 60 frames, encoders trained once on the training split's natural
  motion (phase 0) and cached as ``CACHE/fgd_w{30,60}-<key>.pt``, the key a hash of the training
  clips and the training settings;
- beat consistency (BEAT): pooled over all audio onsets of the split; beside it the motion-beat
  rate (beats per second and joint), because jittery motion has beats everywhere and so scores
  high against any speech;
- pairwise diversity between the draws for the same speech (model conditions and static), and
  L1 diversity across the split;
- sample variety on the labelled segments (``manifest.json``; each segment's frames as for the
  classifier below): ``segment_sample_distance``, the mean distance between two samples for the
  same speech (mean per-frame, per-joint distance, over every sample pair, then over the
  segments); ``take_distance`` (N's row), the natural reference: the mean distance between two
  natural takes of the segment's label over every pair of the label's takes in the corpus (all
  splits; each take its segment without the held frames, time-normalised to :data:`TAKE_FRAMES`
  frames), averaged over the split's segments and cached as ``CACHE/take_distance-<key>.json``;
  their ratio ``sample_take_ratio`` (1: samples differ as much as two performances of a gesture,
  0: one gesture); ``best_of_s_distance`` and ``mean_of_s_distance``, the smallest and the mean
  distance from the S samples to the held-out natural take of the same frames (sample and take
  share the speech and the frames: no time normalisation), and their natural reference in the
  report's ``variety``: how near the nearest and the average other natural take of its label come to
  each of the split's takes (:func:`other_take_distances`). Not defined for N and M (one take per
  speech; M's segments belong to other speech);
- semantic appropriateness: a gesture-label classifier trained on the training split's labelled
  natural segments (``manifest.json`` of a SeG-built corpus: each segment's [start_s, end_s] cut
  out of the recording's 20 fps natural motion) scores the same segments cut from each
  condition's motion: top-1 / top-5 accuracy. N's accuracy is the classifier's ceiling. Without
  ``manifest.json`` the metric is skipped with a note.

Decisions (the field leaves them open):

- FGD encoders and the classifier use a fixed seed (0), not ``seed``: their values stay comparable
  between evaluation seeds. ``seed`` drives generation and the M derangement only.
- Classifier: multinomial logistic regression (scikit-learn, lbfgs, C = 1) on standardised
  features of the segment's upper-body positions: the clip linearly resampled to 16 frames, plus
  per-coordinate mean, std, min, max, mean |velocity| and velocity std. On the SeG-built corpus
  (208 labels, 828 training segments) this scored about 0.62 top-1 on the validation segments,
  above a 1-nearest-neighbour rule (0.59) and pooled statistics alone (0.59).
- Timings are not in report.json (two runs with one seed give identical report.json files);
  they go to timings.json and report.md.
"""

from __future__ import annotations

import json
import logging
import os
import time
import warnings
from collections import Counter
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np
import scipy.linalg

from cgvu import joints, paths, timeline
from cgvu.config import MAX_SAMPLES, TEMPERATURE_RANGE
from cgvu.errors import CorpusError, InputError
from cgvu.eval import fgd, metrics
from cgvu.eval.classifier import GestureClassifier, gesture_classifier
from cgvu.eval.report import plot_metrics, plot_speed_histograms, plot_temperature_sweep, render_markdown
from cgvu.eval.spec import BUILTIN, METRIC_KEYS, METRICS, Condition, Speech
from cgvu.io import atomic_write_text, content_hash
from cgvu.pipeline import GenerationRequest, Pipeline
from cgvu.skeleton import forward_kinematics
from cgvu.speech import audio
from cgvu.timeline import FPS

if TYPE_CHECKING:
    from cgvu.features import FeatureSet

log = logging.getLogger(__name__)

REPORT_VERSION = 1
FGD_WINDOWS = (30, 60)  # frames (1.5 s, 3 s): the field's windows (genea_numerical_evaluations)
FGD_EPOCHS = 60  # autoencoder epochs (cgvu.eval.fgd.train_fgd_autoencoder's default)
QUICK_FGD_EPOCHS = 2
QUICK_MAX_RECORDINGS = 2
AUX_SEED = 0  # FGD encoders and the classifier: fixed, see the module docstring
TOP_K = 5
CLF_MIN_FRAMES = 4  # shorter segments (< 0.2 s) are dropped
SEGMENT_END_TOLERANCE = 2  # frames: a segment ending this little after its clip is cut at the clip's end
#                           (the manifest's end times are rounded to frames and a natural clip is
#                           min(audio, motion) frames long: 24 SeG-built segments overshoot by 1 frame)
EQUAL_RTOL = 1e-9  # N and M values this close are "equal" (M's motion-only metrics are N's exactly)
TAKE_FRAMES = 80  # natural takes are time-normalised to this many frames (4 s at 20 fps, a SeG take's
#                  mean length) before two takes of one label are compared
TAKE_REF_FORMAT = "cgvu-take-distance-1"
TAKE_METHOD = (
    f"time normalisation: each natural take (its segment without the held frames) linearly resampled to "
    f"{TAKE_FRAMES} frames, then the mean per-frame, per-joint distance; mean over every pair of the label's "
    "takes (all splits), then over the split's segments"
)

# ---------------------------------------------------------------------------------------------
# Data for the evaluation
# ---------------------------------------------------------------------------------------------


def derangement(n: int, seed: int) -> np.ndarray:
    """A permutation (n,) of range(n) without fixed points, drawn with ``np.random.default_rng(seed)``
    (rejection sampling: a uniform derangement, e^-1 of the permutations). n >= 2."""
    if n < 2:
        raise ValueError(f"a derangement needs at least 2 items, got {n}")
    rng = np.random.default_rng(seed)
    while True:
        p = rng.permutation(n)
        if not (p == np.arange(n)).any():
            return p


def _recording_seed(seed: int, index: int) -> int:
    return int(seed) * 1000 + int(index)


def _segments_of(manifest: list[dict], stem: str) -> list[tuple[int, int, str]]:
    out = []
    for m in manifest:
        if m.get("recording") != stem:
            continue
        a, b = timeline.frame_span(float(m["start_s"]), float(m["end_s"]))  # the frames the gesture covers
        if b - a >= CLF_MIN_FRAMES:
            out.append((a, b, str(m["label"])))
    return out


def _read_manifest(corpus_dir: Path) -> list[dict] | None:
    path = corpus_dir / "manifest.json"
    if not path.is_file():
        return None
    data = json.loads(path.read_text())
    rows = data.get("segments") if isinstance(data, dict) else data
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise CorpusError(f"{path}: expected a list of segment objects")
    for k, r in enumerate(rows):
        missing = [key for key in ("recording", "start_s", "end_s", "label") if key not in r]
        if missing:
            raise CorpusError(f"{path}: segment {k} lacks {missing}")
    return rows


# ---------------------------------------------------------------------------------------------
# Cached trained helpers: FGD encoders, gesture classifier
# ---------------------------------------------------------------------------------------------


def fgd_encoder(
    train_clips: Sequence[np.ndarray], window: int, epochs: int, cache_dir: Path
) -> tuple[fgd.FGDEncoder, Path, bool]:
    """The FGD encoder for ``window``, trained on train_clips (list of (T, K, 3)) or loaded from
    ``cache_dir/fgd_w{window}-<key>.pt``. Returns (encoder, path, loaded_from_cache)."""
    key = content_hash(train_clips, fgd.FGD_FORMAT, window, epochs, AUX_SEED)
    path = Path(cache_dir) / f"fgd_w{window}-{key}.pt"
    if path.is_file():
        return fgd.FGDEncoder.load(path), path, True
    log.info("training the FGD autoencoder (window %d, %d epochs)", window, epochs)
    enc = fgd.train_fgd_autoencoder(list(train_clips), window, epochs=epochs, seed=AUX_SEED)
    enc.save(path)
    return fgd.FGDEncoder.load(path), path, False


# ---------------------------------------------------------------------------------------------
# Metrics of one draw
# ---------------------------------------------------------------------------------------------


def _pooled(values: list[float], weights: list[int]) -> float:
    w = np.asarray(weights, dtype=np.float64)
    return float(np.dot(values, w) / w.sum())


def _kinematics(draw: list[np.ndarray]) -> dict:
    jerk = _pooled([metrics.average_jerk(c) for c in draw], [len(c) - 3 for c in draw])
    acc = _pooled([metrics.average_acceleration(c) for c in draw], [len(c) - 2 for c in draw])
    return {"jerk": jerk, "acceleration": acc}


def _beat(draw: list[np.ndarray], speech_of: list[int], speech: list[Speech], joints: np.ndarray) -> tuple[float | None, int]:
    """Beat consistency pooled over all audio onsets inside the clips' spans; (score, n_onsets)."""
    total, n = 0.0, 0
    for clip, s in zip(draw, speech_of):
        T = min(len(clip), speech[s].n_frames)
        a = speech[s].onsets_s
        k = int(((a >= 0) & (a <= (T - 1) / FPS + 1e-9)).sum())
        if k == 0:
            continue
        per_joint = metrics.beat_alignment(a, metrics.motion_beats(clip[:T, joints]), FPS)
        total += k * float(per_joint.mean())
        n += k
    return (total / n if n else None), n


def _cut(clip: np.ndarray, a: int, b: int) -> np.ndarray | None:
    """Frames [a, b) of a clip; None if the segment ends more than SEGMENT_END_TOLERANCE frames
    after the clip (or keeps fewer than CLF_MIN_FRAMES frames)."""
    if b > len(clip) + SEGMENT_END_TOLERANCE or min(b, len(clip)) - a < CLF_MIN_FRAMES:
        return None
    return clip[a:b]


def _semantic(
    draw: list[np.ndarray], speech_of: list[int], speech: list[Speech], clf: GestureClassifier
) -> tuple[float | None, float | None, int]:
    """Top-1 / top-K accuracy of the classifier on the speech's labelled segments cut from the
    clips (see :func:`_cut` for the segments dropped); (top1, topk, n_segments)."""
    cuts, labels = [], []
    for clip, s in zip(draw, speech_of):
        for a, b, label in speech[s].segments:
            cut = _cut(clip, a, b)
            if cut is not None:
                cuts.append(cut)
                labels.append(label)
    if not cuts:
        return None, None, 0
    return (*top_k_accuracy(clf, cuts, labels), len(cuts))


def top_k_accuracy(clf: GestureClassifier, cuts: list[np.ndarray], labels: list[str]) -> tuple[float, float]:
    """Top-1 and top-:data:`TOP_K` accuracy of ``clf`` on segments ``cuts`` (each (T, K, 3)) whose
    true labels are ``labels`` (a label the classifier never saw counts as a miss)."""
    index = {n: i for i, n in enumerate(clf.labels)}
    y = np.array([index.get(lab, -1) for lab in labels])
    ranked = clf.ranked(cuts)
    k = min(TOP_K, len(clf.labels))
    return float((ranked[:, 0] == y).mean()), float((ranked[:, :k] == y[:, None]).any(1).mean())


def labelled_segments(manifest: list[dict], stems: list[str], clips: dict[str, np.ndarray]) -> tuple[list[np.ndarray], list[str]]:
    """The labelled segments of the recordings ``stems`` cut from ``clips`` (stem -> (T, K, 3)),
    and their labels: what the classifier is trained on (see :func:`_cut` for the ones dropped)."""
    cuts, labels = [], []
    for stem in stems:
        for a, b, label in _segments_of(manifest, stem):
            cut = _cut(clips[stem], a, b)
            if cut is not None:
                cuts.append(cut)
                labels.append(label)
    return cuts, labels


def _label_variety(
    draws: list[list[np.ndarray]], speech_of: list[int], speech: list[Speech], clf: GestureClassifier
) -> float | None:
    """How often two samples for the same speech make different gestures: over every labelled
    segment, the fraction of sample pairs whose classified top-1 labels differ (0: every sample
    shows the same gesture; jitter alone does not change a label)."""
    fractions = []
    for i, s in enumerate(speech_of):
        for a, b, _ in speech[s].segments:
            cuts = [_cut(d[i], a, b) for d in draws]
            if any(c is None for c in cuts):
                continue
            top = clf.ranked(cuts)[:, 0]
            pairs = [(j, k) for j in range(len(top)) for k in range(j + 1, len(top))]
            fractions.append(np.mean([top[j] != top[k] for j, k in pairs]))
    return float(np.mean(fractions)) if fractions else None


def _take_rows(manifest: list[dict], clips: dict[str, np.ndarray]) -> list[tuple[str, str, str, np.ndarray]]:
    """Every natural take once, as (label, take, recording, frames (T, K, 3)), from the recordings in
    ``clips`` (see :func:`natural_takes`); a row without a ``take`` is named by its recording and start."""
    from cgvu.corpus.seg import SEG_FPS

    seen: set[tuple[str, str]] = set()
    out = []
    for m in manifest:
        stem, label = m["recording"], str(m["label"])
        take = str(m["take"]) if m.get("take") is not None else f"{stem}@{m['start_s']}"
        if stem not in clips or (label, take) in seen or m.get("speech_take", take) != take:
            continue  # (the last: another take warped onto this one's speech, takes_per_speech: not natural)
        start = float(m["start_s"]) + int(m.get("pad_before", 0)) / SEG_FPS
        end = float(m["end_s"]) - int(m.get("pad_after", 0)) / SEG_FPS
        a, b = timeline.frame_span(start, end)
        cut = clips[stem][a : min(b, len(clips[stem]))]
        if len(cut) < CLF_MIN_FRAMES:
            continue
        seen.add((label, take))
        out.append((label, take, stem, cut))
    return out


def natural_takes(manifest: list[dict], clips: dict[str, np.ndarray]) -> dict[str, list[np.ndarray]]:
    """Every natural take of each label, once: label -> [(T, K, 3)], from the recordings in ``clips``.

    A manifest row with a ``take`` (SeG-built corpora: the take's file name; a training take appears
    once per pass) counts once per (label, take), its first row; a row without one is its own take;
    a row whose ``speech_take`` is another take (warped onto that take's speech, takes_per_speech) is
    not a natural take and is left out.
    The take's frames are the segment without the frames held before and after it (``pad_before``,
    ``pad_after``, counted at the corpus motion's 60 fps): the performance itself, not the hold that
    makes room for a longer sentence. Takes shorter than CLF_MIN_FRAMES frames are dropped."""
    out: dict[str, list[np.ndarray]] = {}
    for label, _, _, cut in _take_rows(manifest, clips):
        out.setdefault(label, []).append(cut)
    return out


def other_take_distances(manifest: list[dict], clips: dict[str, np.ndarray], stems: set[str]) -> dict | None:
    """How near a label's other natural takes come to each take of the recordings ``stems`` (a
    split's): per such take with another take of its label in the corpus (all splits), the distance
    to the nearest and the mean distance to all of them, each take time-normalised as for
    :func:`take_reference`; averaged over those takes. The reference for best-of-S and mean-of-S: what
    a sampler that drew the label's other real performances would score. None without such a take."""
    rows = _take_rows(manifest, clips)
    norm = [metrics.time_normalise(cut, TAKE_FRAMES) for *_, cut in rows]
    nearest, mean = [], []
    for (label, take, stem, _), own in zip(rows, norm):
        others = [x for (lab, t, _, _), x in zip(rows, norm) if lab == label and t != take] if stem in stems else []
        if not others:
            continue
        d = np.linalg.norm(np.stack(others) - own, axis=-1).mean(axis=(1, 2))
        nearest.append(float(d.min()))
        mean.append(float(d.mean()))
    if not nearest:
        return None
    return {"nearest_other_take_cm": float(np.mean(nearest)), "other_take_cm": float(np.mean(mean)), "takes_scored": len(nearest)}


def take_reference(takes: dict[str, list[np.ndarray]], cache_dir: Path) -> tuple[dict[str, dict], Path, bool]:
    """Per label the mean distance between two of its natural takes (cm), each take time-normalised
    to :data:`TAKE_FRAMES` frames (:func:`cgvu.eval.metrics.take_pair_distances`), over every pair
    of its takes: label -> {"cm": mean or None (one take), "takes": n, "pairs": n(n-1)/2}. Cached as
    ``cache_dir/take_distance-<key>.json``, the key a hash of the takes. Returns (per label, path,
    loaded_from_cache)."""
    labels = sorted(takes)
    key = content_hash([c for lab in labels for c in takes[lab]], TAKE_REF_FORMAT, TAKE_FRAMES, *labels)
    path = Path(cache_dir) / f"take_distance-{key}.json"
    if path.is_file():
        return json.loads(path.read_text())["labels"], path, True
    per_label = {}
    for lab in labels:
        d = metrics.take_pair_distances(takes[lab], TAKE_FRAMES)
        per_label[lab] = {"cm": float(d.mean()) if len(d) else None, "takes": len(takes[lab]), "pairs": len(d)}
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps({"format": TAKE_REF_FORMAT, "frames": TAKE_FRAMES, "labels": per_label}, indent=1))
    return per_label, path, False


def _segment_variety(draws: list[list[np.ndarray]], speech_of: list[int], ref: "_Reference") -> dict:
    """Sample variety on the speech's labelled segments (see :func:`_cut` for the ones dropped): per
    segment the mean distance between two samples (:func:`cgvu.eval.metrics.pairwise_diversity`,
    S >= 2) and the best-of-S and mean-of-S distance to the natural motion of the same frames
    (:func:`cgvu.eval.metrics.distances_to_reference`), each averaged over the segments."""
    apart, best, mean = [], [], []
    for i, s in enumerate(speech_of):
        for a, b, _ in ref.speech[s].segments:
            nat = _cut(ref.nat_clips[s], a, b)
            cuts = [_cut(d[i], a, b) for d in draws]
            if nat is None or any(c is None for c in cuts):
                continue
            n = min(len(nat), *(len(c) for c in cuts))  # a clip may end a frame or two early
            x = np.stack([c[:n] for c in cuts])  # (S, n, K, 3)
            d = metrics.distances_to_reference(x, nat[:n])
            best.append(float(d.min()))
            mean.append(float(d.mean()))
            if len(x) >= 2:
                apart.append(metrics.pairwise_diversity(x))
    return {
        "segment_sample_distance": float(np.mean(apart)) if apart else None,
        "best_of_s_distance": float(np.mean(best)) if best else None,
        "mean_of_s_distance": float(np.mean(mean)) if mean else None,
    }


def _fgd(encoder: fgd.FGDEncoder, draw: list[np.ndarray], nat_feats: np.ndarray) -> float | None:
    clips = [c for c in draw if len(c) >= encoder.window]
    if not clips:
        return None
    feats = encoder.features(clips)
    if len(feats) < 2 or len(nat_feats) < 2:
        return None
    with warnings.catch_warnings():  # a static pose has a singular covariance: frechet_distance copes
        warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
        d = fgd.frechet_distance(feats, nat_feats)
    return max(d, 0.0)  # a distance: negative values are round-off (N against itself gives ~ -1e-9)


@dataclass
class _Reference:
    """What every draw is compared with: N's clips, joint sets, FGD encoders, the speech, the classifier."""

    nat_clips: list[np.ndarray]
    wrists: np.ndarray  # (2,) indices into the upper-body joints
    speed_joints: np.ndarray  # (K-1,) upper-body joints without the Hips
    encoders: dict[int, fgd.FGDEncoder]
    speech: list[Speech]
    clf: GestureClassifier | None
    nat_feats: dict[int, np.ndarray] = field(default_factory=dict)
    take_distance: float | None = None  # the natural reference: two takes of a segment's label (cm)

    def __post_init__(self):
        for w, enc in self.encoders.items():
            clips = [c for c in self.nat_clips if len(c) >= w]
            self.nat_feats[w] = enc.features(clips) if clips else np.zeros((0, enc.config["latent_dim"]))


def _draw_metrics(draw: list[np.ndarray], speech_of: list[int], ref: _Reference) -> dict:
    """Every per-draw metric of one draw (one clip per recording); keys starting with _ are counts."""
    row = _kinematics(draw)
    row["hellinger_wrists"] = float(np.mean(metrics.hellinger_speed(draw, ref.nat_clips, ref.wrists)))
    row["hellinger_upper_body"] = float(np.mean(metrics.hellinger_speed(draw, ref.nat_clips, ref.speed_joints)))
    for w in FGD_WINDOWS:
        row[f"fgd_w{w}"] = _fgd(ref.encoders[w], draw, ref.nat_feats[w]) if w in ref.encoders else None
    row["beat_consistency"], row["_onsets"] = _beat(draw, speech_of, ref.speech, ref.speed_joints)
    n_beats = sum(int(metrics.motion_beats(c[:, ref.speed_joints]).sum()) for c in draw)
    row["motion_beat_rate"] = n_beats / (sum(len(c) for c in draw) / FPS) / len(ref.speed_joints)
    row["l1_diversity"] = metrics.l1_diversity(draw)
    row["_segments"] = 0
    if ref.clf is not None:
        row["semantic_top1"], row["semantic_top5"], row["_segments"] = _semantic(draw, speech_of, ref.speech, ref.clf)
    return row


def _condition_result(cond: Condition, ref: _Reference) -> dict:
    """Metrics averaged over the condition's draws, their std over draws, and the counts."""
    rows = [_draw_metrics(draw, cond.speech, ref) for draw in cond.draws]
    agg, std = {}, {}
    for key in METRIC_KEYS:
        vals = [r.get(key) for r in rows]
        ok = all(v is not None for v in vals)
        agg[key] = float(np.mean(vals)) if ok else None
        std[key] = float(np.std(vals)) if ok and len(rows) > 1 else None
    if len(cond.draws) >= 2:  # the draws for the same speech, per recording, frame-weighted
        div = [metrics.pairwise_diversity(np.stack([d[i] for d in cond.draws])) for i in range(len(cond.draws[0]))]
        agg["pairwise_diversity"] = _pooled(div, [len(c) for c in cond.draws[0]])
        if ref.clf is not None:
            agg["label_variety"] = _label_variety(cond.draws, cond.speech, ref.speech, ref.clf)
    if cond.kind == "natural":
        agg["take_distance"] = ref.take_distance
    elif cond.kind != "mismatched":  # M's segments belong to other speech: its natural take is not M's
        agg.update(_segment_variety(cond.draws, cond.speech, ref))
    return {"metrics": agg, "std_over_draws": std, "onsets": rows[0]["_onsets"], "segments": rows[0]["_segments"]}


# ---------------------------------------------------------------------------------------------
# The evaluation
# ---------------------------------------------------------------------------------------------


def _natural_clips(fs, stems: list[str]) -> dict[str, np.ndarray]:
    names = fs.skeleton.names
    out = {}
    for s in fs.sequences:
        if s.phase == 0 and s.stem in stems:
            root, rot = fs.codec.decode(s.pose)
            out[s.stem] = metrics.upper_body_positions(forward_kinematics(fs.skeleton, root, rot), names)
    missing = [s for s in stems if s not in out]
    if missing:
        raise CorpusError(f"no features for recordings {missing[:5]}")
    return out


def _model_condition(
    name: str, ckpt: Path, recs, fs, samples: int, seed: int, progress: bool, temperature: float | None = None
) -> Condition:
    from tqdm.auto import tqdm

    pipe = Pipeline(ckpt)
    sk = pipe.model.skeleton
    if list(sk.names) != list(fs.skeleton.names):
        raise ValueError(
            f"{ckpt}: the model's skeleton ({sk.n_joints} joints) is not the corpus skeleton "
            f"({fs.skeleton.n_joints} joints); evaluate a model on the corpus it was trained for"
        )
    draws: list[list[np.ndarray]] = [[] for _ in range(samples)]
    for i, rec in enumerate(tqdm(recs, desc=f"generate {name}", unit="rec", disable=not progress)):
        req = GenerationRequest(
            audio=rec.audio,
            transcript=rec.transcript,
            checkpoint=ckpt,
            samples=samples,
            seed=_recording_seed(seed, i),
            temperature=temperature,
        )
        result = pipe.generate(req)
        for k, smp in enumerate(result.samples):
            draws[k].append(metrics.upper_body_positions(smp.positions, sk.names))
    info = {
        "epochs_trained": pipe.model.info.get("epochs_trained"),
        "corpus": pipe.model.info.get("corpus"),
        "activation": pipe.model.config.model.activation,
        "use_states": pipe.model.config.model.use_states,
        # the sampling temperature the condition ran at (the model's own when none is asked for)
        "temperature": float(pipe.model.config.sampling_temperature if temperature is None else temperature),
    }
    at = "" if temperature is None else f", temperature {temperature:g}"
    return Condition(
        name,
        "model",
        f"checkpoint {Path(ckpt).name}, {samples} sample(s) per recording{at}",
        draws,
        list(range(len(recs))),
        str(ckpt),
        info,
    )


@dataclass(frozen=True)
class _Settings:
    """The settings of one evaluation run, checked (see :func:`evaluate`'s parameters)."""

    corpus_dir: Path
    out_dir: Path
    checkpoint: Path
    split: str
    samples: int
    seed: int
    ablations: dict[str, str | os.PathLike]
    epochs: int  # FGD autoencoder epochs, after ``quick``'s cap
    progress: bool
    quick: bool
    cache: Path
    temperatures: tuple[float, ...]


@dataclass
class _RunLog:
    """What a run records beside its metrics: notes for the report, step timings (s) and
    which trained helpers (file name -> bool) came from the cache."""

    notes: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    from_cache: dict[str, bool] = field(default_factory=dict)

    @contextmanager
    def timed(self, key: str):
        """Record the seconds the ``with`` block takes as ``timings[key]`` (set when it ends)."""
        t = time.perf_counter()
        yield
        self.timings[key] = time.perf_counter() - t


@dataclass
class _EvalData:
    """The split's recordings, their natural motion and speech, and the joint subsets the metrics use."""

    recs: list  # the split's recordings (cgvu.corpus.genea records), ``quick`` cut applied
    train_recs: list
    fs: FeatureSet  # the corpus features (cgvu.features.preprocess)
    ub_names: list[str]  # upper-body joint names
    speed_joints: np.ndarray  # indices into the upper body: all but the Hips
    wrists: np.ndarray  # (2,) indices into the upper body
    nat: dict[str, np.ndarray]  # stem -> (T, K, 3) natural upper-body positions, cm
    train_nat: dict[str, np.ndarray]
    manifest: list[dict] | None
    speech: list[Speech]  # one per recording of ``recs``

    @property
    def nat_clips(self) -> list[np.ndarray]:
        """The natural clips of ``recs``, in their order."""
        return [self.nat[r.stem] for r in self.recs]


def _check_settings(
    corpus_dir, out_dir, checkpoint, split, samples, seed, ablations, fgd_epochs, progress, quick, cache_dir, temperatures
) -> _Settings:
    """Check :func:`evaluate`'s arguments before any work (ValueError, FileNotFoundError,
    FileExistsError) and create ``out_dir``, so that an unwritable --out fails at once."""
    corpus_dir, out_dir = Path(corpus_dir), Path(out_dir)
    cache = Path(cache_dir) if cache_dir else corpus_dir / ".cgvu_cache"
    ablations = dict(ablations or {})
    if not 1 <= int(samples) <= MAX_SAMPLES:
        raise InputError(f"samples must be 1-{MAX_SAMPLES} (the pipeline's limit), got {samples}")
    if fgd_epochs < 1:
        raise InputError(f"fgd_epochs must be >= 1, got {fgd_epochs}")
    lo, hi = TEMPERATURE_RANGE
    bad = [t for t in temperatures if not lo <= float(t) <= hi]
    if bad:
        raise InputError(f"temperatures must be in {lo}-{hi}, got {bad}")
    counts = Counter(float(t) for t in temperatures)
    twice = sorted(t for t, n in counts.items() if n > 1)
    if twice:
        raise InputError(f"temperatures given more than once: {twice} (each names one condition)")
    clash = sorted(set(ablations) & (set(BUILTIN) | {"model"}))
    if clash:
        raise InputError(f"ablation names {clash} clash with the built-in conditions {BUILTIN + ('model',)}")
    checkpoint = Path(checkpoint) if checkpoint else paths.DEFAULT_CHECKPOINT
    for name, ck in [("model", checkpoint)] + list(ablations.items()):
        if not Path(ck).is_file():
            raise FileNotFoundError(f"checkpoint of condition {name!r} not found: {ck}")
    if out_dir.exists() and not out_dir.is_dir():
        raise FileExistsError(f"{out_dir} is a file; --out names the folder the report is written to")
    out_dir.mkdir(parents=True, exist_ok=True)
    epochs = min(fgd_epochs, QUICK_FGD_EPOCHS) if quick else int(fgd_epochs)
    return _Settings(
        corpus_dir, out_dir, checkpoint, split, samples, seed, ablations, epochs, progress, quick, cache, tuple(temperatures)
    )


def _load_data(s: _Settings) -> _EvalData:
    """Read the corpus, the split's and the training split's natural motion, the manifest and
    the split's speech (audio onsets, frame count, labelled segments per recording)."""
    from cgvu.corpus.genea import read_corpus
    from cgvu.features import preprocess

    corpus = read_corpus(s.corpus_dir)
    recs = corpus.split(s.split)
    if not recs:
        raise CorpusError(f"{s.corpus_dir}: split {s.split!r} has no recordings")
    if s.quick:
        recs = recs[:QUICK_MAX_RECORDINGS]
    train_recs = corpus.split("train")
    fs = preprocess(s.corpus_dir, cache_dir=s.cache, progress=s.progress)
    names = list(fs.skeleton.names)
    ub_names = [names[j] for j in joints.upper_body_indices(names)]
    manifest = _read_manifest(s.corpus_dir)
    speech = []
    for r in recs:
        y = audio.load(r.audio, audio.SAMPLE_RATE)
        speech.append(
            Speech(
                r.stem,
                metrics.audio_onsets(y, audio.SAMPLE_RATE),
                timeline.n_frames(len(y), audio.SAMPLE_RATE),
                _segments_of(manifest, r.stem) if manifest else [],
            )
        )
    return _EvalData(
        recs=recs,
        train_recs=train_recs,
        fs=fs,
        ub_names=ub_names,
        speed_joints=joints.upper_body_indices(ub_names, include_hips=False),
        wrists=joints.wrist_indices(ub_names),
        nat=_natural_clips(fs, [r.stem for r in recs]),
        train_nat=_natural_clips(fs, [r.stem for r in train_recs]),
        manifest=manifest,
        speech=speech,
    )


def _reference_conditions(s: _Settings, d: _EvalData, run: _RunLog) -> list[Condition]:
    """The conditions that need no model: N (natural), M (mismatched speech; needs 2 recordings)
    and static (the training mean pose held for every frame)."""
    n_rec = len(d.recs)
    nat_clips = d.nat_clips
    conditions = [Condition("N", "natural", "natural motion, its own speech", [nat_clips], list(range(n_rec)))]
    if n_rec >= 2:
        perm = derangement(n_rec, s.seed)
        conditions.append(
            Condition(
                "M",
                "mismatched",
                f"natural motion, another recording's speech (derangement, seed {s.seed})",
                [nat_clips],
                [int(p) for p in perm],
            )
        )
    else:
        run.notes.append(f"M (mismatched) needs at least 2 recordings; split {s.split!r} has {n_rec}: M omitted.")
    fs = d.fs
    root, rot = fs.codec.decode(fs.norm.pose_mean[None].astype(np.float64))  # (1, 3), (1, J, 3, 3)
    mean_pose = metrics.upper_body_positions(forward_kinematics(fs.skeleton, root, rot), list(fs.skeleton.names))  # (1, K, 3)
    static = [np.repeat(mean_pose, len(c), axis=0) for c in nat_clips]
    conditions.append(
        Condition("static", "static", "training mean pose held for every frame", [static] * s.samples, list(range(n_rec)))
    )
    return conditions


def _generated_conditions(s: _Settings, d: _EvalData, run: _RunLog) -> list[Condition]:
    """The model, each ablation, then the main model at each sweep temperature; each timed
    as ``generate_<name>``."""
    conditions = []
    for name, ck in [("model", s.checkpoint)] + list(s.ablations.items()):
        with run.timed(f"generate_{name}"):
            conditions.append(_model_condition(name, Path(ck), d.recs, d.fs, s.samples, s.seed, s.progress))
    for temp in s.temperatures:  # the temperature sweep of the main model: does it control variety?
        with run.timed(f"generate_model_T{temp:g}"):
            conditions.append(
                _model_condition(
                    f"model T={temp:g}", Path(s.checkpoint), d.recs, d.fs, s.samples, s.seed, s.progress, temperature=float(temp)
                )
            )
    return conditions


def _fgd_encoders(s: _Settings, d: _EvalData, run: _RunLog) -> tuple[dict[int, fgd.FGDEncoder], dict[str, dict]]:
    """One FGD encoder per window of :data:`FGD_WINDOWS` (trained or cached) and the report's
    ``fgd`` section (window -> encoder file, epochs, window counts)."""
    train_list = [d.train_nat[r.stem] for r in d.train_recs]
    encoders, fgd_info = {}, {}
    for w in FGD_WINDOWS:
        if not any(len(c) >= w for c in train_list):
            run.notes.append(f"FGD {w}: no training recording has {w} frames; skipped.")
            continue
        enc, path, cached = fgd_encoder(train_list, w, s.epochs, s.cache)
        encoders[w] = enc
        run.from_cache[path.name] = cached
        fgd_info[str(w)] = {
            "encoder": path.name,
            "epochs": s.epochs,
            "train_windows": int(sum(len(fgd.clip_windows(c, w)) for c in train_list)),
            "test_windows": int(sum(len(fgd.clip_windows(c, w)) for c in d.nat_clips)),
        }
    return encoders, fgd_info


def _semantic_classifier(s: _Settings, d: _EvalData, run: _RunLog) -> tuple[GestureClassifier | None, dict]:
    """The gesture-label classifier on the training split's labelled segments (trained or cached)
    and the report's ``semantic`` section; (None, {}) with a note without labels to score."""
    if d.manifest is None:
        run.notes.append("semantic appropriateness skipped: the corpus has no manifest.json (labelled segments).")
        return None, {}
    cuts, labels = labelled_segments(d.manifest, [r.stem for r in d.train_recs], d.train_nat)
    test_labels = [lab for sp in d.speech for _, _, lab in sp.segments]
    if len(set(labels)) < 2 or not test_labels:
        run.notes.append(
            f"semantic appropriateness skipped: {len(set(labels))} training label(s), {len(test_labels)} {s.split} segment(s)."
        )
        return None, {}
    clf, path, cached = gesture_classifier(cuts, labels, s.cache)
    unseen = sum(lab not in set(clf.labels) for lab in test_labels)
    run.from_cache[path.name] = cached
    return clf, {
        "classifier": path.name,
        "classes": len(clf.labels),
        "train_segments": len(cuts),
        "test_segments": len(test_labels),
        "test_segments_unseen_label": unseen,
        "chance_top1": 1.0 / len(clf.labels),
        "chance_top5": min(TOP_K, len(clf.labels)) / len(clf.labels),
    }


def _natural_take_reference(s: _Settings, d: _EvalData, run: _RunLog) -> tuple[float | None, dict | None]:
    """The natural reference of sample variety: the mean distance (cm) between two natural takes
    of a segment's label (every take of the label, all splits), averaged over the split's
    segments, and the report's ``variety`` section; (None, None) without a manifest."""
    if d.manifest is None:
        return None, None
    known = {sq.stem for sq in d.fs.sequences}
    clips = {**d.train_nat, **d.nat}
    rest = sorted(({str(m["recording"]) for m in d.manifest} & known) - set(clips))
    clips.update(_natural_clips(d.fs, rest) if rest else {})
    per_label, path, cached = take_reference(natural_takes(d.manifest, clips), s.cache)
    run.from_cache[path.name] = cached
    seg_labels = [lab for sp in d.speech for _, _, lab in sp.segments]
    covered = [per_label[lab]["cm"] for lab in seg_labels if (per_label.get(lab) or {}).get("cm") is not None]
    ref_labels = sorted({lab for lab in seg_labels if (per_label.get(lab) or {}).get("cm") is not None})
    take_ref = float(np.mean(covered)) if covered else None
    variety_info = {
        "take_distance_cm": take_ref,
        "method": TAKE_METHOD,
        "frames": TAKE_FRAMES,
        "segments": len(covered),
        "segments_total": len(seg_labels),
        "labels": len(ref_labels),
        "takes": sum(per_label[lab]["takes"] for lab in ref_labels),
        "pairs": sum(per_label[lab]["pairs"] for lab in ref_labels),
        "reference": path.name,
        **(other_take_distances(d.manifest, clips, {r.stem for r in d.recs}) or {}),
    }
    if len(covered) < len(seg_labels):
        run.notes.append(
            f"seg. takes apart: {len(seg_labels) - len(covered)} of the {len(seg_labels)} {s.split} segments have a "
            "label with fewer than 2 natural takes in the corpus and are left out of the natural reference."
        )
    return take_ref, variety_info


def _condition_results(conditions: list[Condition], ref: _Reference) -> dict[str, dict]:
    """Each condition's metrics (name -> result), with the ratios to N (jerk, acceleration) and to
    the natural take reference (sample variety) added and the keys put in :data:`METRIC_KEYS` order."""
    results = {cond.name: _condition_result(cond, ref) for cond in conditions}
    for res in results.values():
        m = res["metrics"]
        for key in ("jerk", "acceleration"):
            nat_value = results["N"]["metrics"][key]
            m[f"{key}_ratio"] = m[key] / nat_value if nat_value else None
        apart = m.get("segment_sample_distance")
        m["sample_take_ratio"] = apart / ref.take_distance if apart is not None and ref.take_distance else None
        res["metrics"] = {k: m.get(k) for k in METRIC_KEYS}
    return results


def _n_m_agreement(results: dict[str, dict]) -> tuple[list[str], list[str]]:
    """The metric keys on which N and M agree (within :data:`EQUAL_RTOL`: they cannot judge
    appropriateness) and those undefined for N or M; both empty without an M condition."""
    n_equals_m, undefined = [], []
    if "M" in results:
        for key in METRIC_KEYS:
            a, b = results["N"]["metrics"][key], results["M"]["metrics"][key]
            if a is None or b is None:
                undefined.append(key)
            elif np.isclose(a, b, rtol=EQUAL_RTOL, atol=1e-12):
                n_equals_m.append(key)
    return n_equals_m, undefined


def _report_dict(
    s: _Settings, d: _EvalData, conditions: list[Condition], results: dict[str, dict], info: dict, notes: list[str]
) -> dict:
    """The report.json dict; ``info`` holds the ``fgd``, ``semantic`` and ``variety`` sections."""
    nat_clips = d.nat_clips
    n_equals_m, undefined = _n_m_agreement(results)
    fgd_info = info["fgd"]
    counts = {
        "recordings": len(d.recs),
        "frames": int(sum(len(c) for c in nat_clips)),
        "duration_s": round(sum(len(c) for c in nat_clips) / FPS, 3),
        "onsets": results["N"]["onsets"],
        "segments": results["N"]["segments"],
        "train_recordings": len(d.train_recs),
        "upper_body_joints": len(d.ub_names),
        "fgd_windows": {w: i["test_windows"] for w, i in fgd_info.items()},
        "fgd_train_windows": {w: i["train_windows"] for w, i in fgd_info.items()},
    }
    return {
        "version": REPORT_VERSION,
        "corpus": s.corpus_dir.name,
        "split": s.split,
        "seed": int(s.seed),
        "samples": int(s.samples),
        "quick": bool(s.quick),
        "fps": FPS,
        "recordings": [r.stem for r in d.recs],
        "counts": counts,
        "metrics": [{"key": m.key, "header": m.header, "better": m.better} for m in METRICS],
        "conditions": [
            {
                "name": c.name,
                "kind": c.kind,
                "description": c.description,
                "draws": len(c.draws),
                "checkpoint": c.checkpoint,
                "info": c.info,
                "speech_of": [d.recs[i].stem for i in c.speech],
                **results[c.name],
            }
            for c in conditions
        ],
        "n_equals_m": n_equals_m,
        "undefined_for_n_or_m": undefined,
        "fgd": fgd_info,
        "semantic": info["semantic"] or None,
        "variety": info["variety"],
        "upper_body": d.ub_names,
        "notes": notes,
    }


def _write_outputs(s: _Settings, d: _EvalData, report: dict, conditions: list[Condition], run: _RunLog) -> None:
    """Write report.json, timings.json (seconds rounded to ms), the two plots and report.md."""
    # one set of numbers for timings.json and report.md (the report's 0.1 s figures rounded from
    # the unrounded seconds disagreed with the file's at a rounding edge: 0.0495 -> "0.0", 0.05 -> "0.1")
    timings = {k: round(v, 3) for k, v in run.timings.items()}
    out_dir = s.out_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "report.json", json.dumps(report, indent=1))
    atomic_write_text(out_dir / "timings.json", json.dumps({"timings_s": timings, "from_cache": run.from_cache}, indent=1))
    plot_speed_histograms(conditions, d.ub_names, d.wrists, d.speed_joints, out_dir / "speed_histograms.png")
    plot_metrics(report, out_dir / "metrics.png")
    if s.temperatures and s.samples >= 2:  # the sweep: variety and naturalness against the temperature
        plot_temperature_sweep(report, out_dir / "temperature.png")
    atomic_write_text(out_dir / "report.md", render_markdown(report, timings, run.from_cache))


def evaluate(
    corpus_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    checkpoint: str | os.PathLike | None = None,
    split: str = "test",
    samples: int = 3,
    seed: int = 0,
    ablations: dict[str, str | os.PathLike] | None = None,
    fgd_epochs: int = FGD_EPOCHS,
    progress: bool = True,
    quick: bool = False,
    cache_dir: str | os.PathLike | None = None,
    temperatures: Sequence[float] = (),
) -> dict:
    """Evaluate ``checkpoint`` (default :data:`cgvu.paths.DEFAULT_CHECKPOINT`) and ``ablations``
    (name -> checkpoint) on ``split`` of a GENEA-layout corpus; see the module docstring.

    ``cache_dir``: where features, FGD encoders and the classifier are cached (default
    ``CORPUS/.cgvu_cache``, the preprocessing cache). ``quick``: at most 2 recordings and 2 FGD
    epochs (tests). Writes report.json, report.md, timings.json, speed_histograms.png and
    metrics.png into ``out_dir``; returns the report.json dict.
    """
    t_start = time.perf_counter()
    s = _check_settings(
        corpus_dir, out_dir, checkpoint, split, samples, seed, ablations, fgd_epochs, progress, quick, cache_dir, temperatures
    )
    run = _RunLog()
    with run.timed("data"):
        d = _load_data(s)
    conditions = _reference_conditions(s, d, run)
    with run.timed("generation"):
        conditions += _generated_conditions(s, d, run)
    with run.timed("fgd_encoders"):
        encoders, fgd_info = _fgd_encoders(s, d, run)
    with run.timed("classifier"):
        clf, semantic_info = _semantic_classifier(s, d, run)
    with run.timed("take_reference"):
        take_ref, variety_info = _natural_take_reference(s, d, run)
    with run.timed("metrics"):
        ref = _Reference(d.nat_clips, d.wrists, d.speed_joints, encoders, d.speech, clf, take_distance=take_ref)
        results = _condition_results(conditions, ref)
    info = {"fgd": fgd_info, "semantic": semantic_info, "variety": variety_info}
    report = _report_dict(s, d, conditions, results, info, run.notes)
    run.timings["total"] = time.perf_counter() - t_start
    _write_outputs(s, d, report, conditions, run)
    return report


# ---------------------------------------------------------------------------------------------
