"""Objective gesture metrics on 3D joint positions.

Conventions (the field's, see GENEA 2020 ``genea_numerical_evaluations`` and BEAT/EMAGE):

- Input motion is joint positions ``(T, J, 3)`` in cm at 20 fps (``cgvu.skeleton.motion_positions``
  of a 20 fps motion), usually hip-centric (:func:`hip_centric`) and restricted to the upper body
  (``cgvu.joints.upper_body_indices``). Every function says which of these it assumes.
- Frame ``i`` stands for time ``i / fps`` seconds.
- Joint sets are found by exact joint names (``cgvu.joints``), never by substring.

Metrics:

- :func:`average_jerk`, :func:`average_acceleration`: cm/s^3, cm/s^2.
- :func:`speed_histograms`, :func:`hellinger`, :func:`hellinger_speed`: speed distributions.
- FGD (Frechet Gesture Distance, with its small conv autoencoder in torch): ``cgvu.eval.fgd``.
- :func:`beat_consistency`: audio onsets vs motion beats (local minima of joint speed).
- :func:`pairwise_diversity`, :func:`l1_diversity`: sample diversity in cm.
- :func:`distances_to_reference` (best-of-S / mean-of-S), :func:`take_pair_distances` (two takes of
  one gesture, time-normalised by :func:`time_normalise`): sample variety against natural takes, cm.

No per-frame Python loops: everything is vectorised over frames (loops run over joints, clips or
training batches only).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.ndimage import gaussian_filter1d

from cgvu.joints import upper_body_indices
from cgvu.timeline import FPS, last_frame_at

# ---------------------------------------------------------------------------------------------
# Input checks and basic kinematics
# ---------------------------------------------------------------------------------------------


def _check_positions(pos, min_frames: int = 1, name: str = "pos") -> np.ndarray:
    pos = np.asarray(pos, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[-1] != 3:
        raise ValueError(f"{name} must be (T, J, 3) joint positions, got shape {pos.shape}")
    if pos.shape[0] < min_frames:
        raise ValueError(f"{name} needs at least {min_frames} frames, got {pos.shape[0]}")
    if pos.shape[1] < 1:
        raise ValueError(f"{name} has no joints: shape {pos.shape}")
    if not np.isfinite(pos).all():
        raise ValueError(f"{name} contains NaN or inf")
    return pos


def _check_fps(fps: float) -> float:
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    return float(fps)


def hip_centric(pos: np.ndarray, joint_names: Sequence[str]) -> np.ndarray:
    """Positions (T, J, 3) relative to the ``Hips`` joint of the same frame (cm)."""
    pos = _check_positions(pos)
    names = list(joint_names)
    if len(names) != pos.shape[1]:
        raise ValueError(f"{len(names)} joint names for {pos.shape[1]} joints")
    if "Hips" not in names:
        raise ValueError("no joint named 'Hips'")
    h = names.index("Hips")
    return pos - pos[:, h : h + 1]


def upper_body_positions(pos: np.ndarray, joint_names: Sequence[str]) -> np.ndarray:
    """Hip-centric upper-body positions (T, K, 3), K from :func:`upper_body_indices` (with Hips).

    This is the input the FGD autoencoder expects.
    """
    return hip_centric(pos, joint_names)[:, upper_body_indices(joint_names)]


def average_jerk(pos: np.ndarray, fps: float = FPS) -> float:
    """Mean jerk magnitude in cm/s^3: third difference over time, L2 norm per joint, mean over
    the T-3 frames and the J joints, times fps^3. Needs T >= 4."""
    pos = _check_positions(pos, 4)
    fps = _check_fps(fps)
    return float(np.linalg.norm(np.diff(pos, n=3, axis=0), axis=-1).mean() * fps**3)


def average_acceleration(pos: np.ndarray, fps: float = FPS) -> float:
    """Mean acceleration magnitude in cm/s^2: second difference, L2 norm per joint, mean over the
    T-2 frames and J joints, times fps^2. Needs T >= 3."""
    pos = _check_positions(pos, 3)
    fps = _check_fps(fps)
    return float(np.linalg.norm(np.diff(pos, n=2, axis=0), axis=-1).mean() * fps**2)


def joint_speeds(pos: np.ndarray, fps: float = FPS) -> np.ndarray:
    """Per-frame joint speeds (T-1, J) in cm/s: |p[t+1] - p[t]| * fps."""
    pos = _check_positions(pos, 2)
    return np.linalg.norm(np.diff(pos, axis=0), axis=-1) * _check_fps(fps)


# ---------------------------------------------------------------------------------------------
# Speed histograms and the Hellinger distance
# ---------------------------------------------------------------------------------------------

# Default speed bins (cm/s): 60 bins of 5 cm/s on [0, 300); speeds >= 300 cm/s count in the last
# bin. 300 cm/s covers all but the fastest bursts of SeG wrist motion (natural test wrists peak near
# 680 cm/s at 20 fps, but only ~0.2 % of wrist frames exceed 300 cm/s); 5 cm/s keeps the
# histograms of pooled test sets (thousands of frames) well filled.
SPEED_BIN_EDGES_CM_S = np.arange(0.0, 300.0 + 1e-9, 5.0)


def _check_edges(bins) -> np.ndarray:
    edges = np.asarray(SPEED_BIN_EDGES_CM_S if bins is None else bins, dtype=np.float64)
    if edges.ndim != 1 or len(edges) < 2 or not np.all(np.diff(edges) > 0) or not np.isfinite(edges).all():
        raise ValueError(f"bins must be >= 2 finite, strictly increasing edges, got {edges!r}")
    return edges


def _histograms(speeds: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """speeds (N, J) -> normalised histograms (J, B); out-of-range values go to the end bins."""
    n_bins = len(edges) - 1
    idx = np.clip(np.searchsorted(edges, speeds, side="right") - 1, 0, n_bins - 1)  # (N, J)
    flat = idx + n_bins * np.arange(speeds.shape[1])[None, :]
    counts = np.bincount(flat.ravel(), minlength=speeds.shape[1] * n_bins).reshape(speeds.shape[1], n_bins)
    return counts / speeds.shape[0]


def speed_histograms(pos: np.ndarray, fps: float = FPS, bins=None) -> np.ndarray:
    """Normalised per-joint speed histograms (J, B), each row summing to 1.

    ``bins``: bin edges (B+1,) in cm/s, default :data:`SPEED_BIN_EDGES_CM_S`. Speeds below the first
    edge count in the first bin, speeds at or above the last edge in the last bin.
    """
    return _histograms(joint_speeds(pos, fps), _check_edges(bins))


def hellinger(p: np.ndarray, q: np.ndarray) -> np.ndarray | float:
    """Hellinger distance sqrt(1 - sum_b sqrt(p_b q_b)) between normalised histograms.

    p, q: (..., B), non-negative, each histogram summing to 1 (checked, not silently renormalised).
    Returns (...) in [0, 1] (a float for 1-D input): 0 for identical, 1 for disjoint histograms.
    """
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if p.shape != q.shape or p.ndim < 1:
        raise ValueError(f"histograms must have the same shape (..., B), got {p.shape} and {q.shape}")
    for name, h in (("p", p), ("q", q)):
        if not np.isfinite(h).all() or (h < 0).any():
            raise ValueError(f"{name} must be finite and non-negative")
        if not np.allclose(h.sum(-1), 1.0, atol=1e-6):
            raise ValueError(f"{name} must be normalised (each histogram sums to 1), sums {h.sum(-1)}")
    bc = np.sqrt(p * q).sum(-1)  # Bhattacharyya coefficient
    h = np.sqrt(np.clip(1.0 - bc, 0.0, 1.0))
    return float(h) if h.ndim == 0 else h


def hellinger_speed(
    gen_pos_list: Sequence[np.ndarray], nat_pos_list: Sequence[np.ndarray], joint_idx, fps: float = FPS, bins=None
) -> np.ndarray:
    """Per-joint Hellinger distances (K,) between the speed histograms of generated and natural
    motion, each pooled over the frames of all its clips (speeds never span two clips).

    gen_pos_list, nat_pos_list: sequences of (T_i, J, 3) positions (cm); joint_idx: (K,) joints to
    compare (GENEA reports the wrists: :func:`wrist_indices`; the field drops the Hips).
    """
    edges = _check_edges(bins)
    joint_idx = np.atleast_1d(np.asarray(joint_idx, dtype=np.int64))

    def pooled(clips, what):
        if len(clips) == 0:
            raise ValueError(f"{what}: no clips")
        sp = [joint_speeds(_check_positions(c, 2, f"{what}[{i}]"), fps) for i, c in enumerate(clips)]
        if len({s.shape[1] for s in sp}) != 1:
            raise ValueError(f"{what}: clips have different joint counts")
        if joint_idx.min() < -sp[0].shape[1] or joint_idx.max() >= sp[0].shape[1]:
            raise ValueError(f"joint_idx {joint_idx} out of range for {sp[0].shape[1]} joints")
        return _histograms(np.concatenate(sp)[:, joint_idx], edges)

    return hellinger(pooled(gen_pos_list, "gen_pos_list"), pooled(nat_pos_list, "nat_pos_list"))


# ---------------------------------------------------------------------------------------------
# Beat consistency (BEAT)
# ---------------------------------------------------------------------------------------------

BEAT_SIGMA_S = 0.3  # BEAT: Gaussian tolerance of the audio-beat to motion-beat distance
# Motion-beat detection (our documented choices; BEAT leaves them to the implementation):
BEAT_SMOOTH_FRAMES = 2.0  # Gaussian smoothing of positions before the speed, sigma in frames
#                           (0.1 s at 20 fps, a third of BEAT_SIGMA_S): removes frame-to-frame jitter
#                           (0.3 cm i.i.d. jitter on a still pose gives < 0.02 beats/s per joint; the
#                           SeG takes give ~0.3 beats/s per upper-body joint, ~0.5 at the wrists)
BEAT_MIN_ORDER = 2  # a minimum is strictly below the 2 frames on each side (0.1 s at 20 fps)
BEAT_RISE_FRAMES = 5  # ... and the speed rises on both sides within 5 frames (0.25 s) ...
BEAT_MIN_RISE_CM_S = 2.0  # ... by at least max(2 cm/s, 10% of the joint's 95th-percentile speed),
BEAT_REL_RISE = 0.1  # so that noise and near-still joints do not create minima everywhere


def audio_onsets(y: np.ndarray, sr: int) -> np.ndarray:
    """Onset times (K,) in seconds: ``librosa.onset.onset_detect(y=y, sr=sr, units='time')``."""
    import librosa

    y = np.asarray(y, dtype=np.float32)
    if y.ndim != 1:
        raise ValueError(f"audio must be mono (n,), got shape {y.shape}")
    if not sr > 0:
        raise ValueError(f"sr must be positive, got {sr}")
    return np.asarray(librosa.onset.onset_detect(y=y, sr=sr, units="time"), dtype=np.float64)


def smoothed_speeds(pos: np.ndarray, fps: float = FPS) -> np.ndarray:
    """Speeds (T, J) in cm/s at frame times i / fps: positions smoothed in time by a Gaussian of
    :data:`BEAT_SMOOTH_FRAMES` frames, then central differences (one-sided at the ends)."""
    pos = _check_positions(pos, 3)
    sm = gaussian_filter1d(pos, BEAT_SMOOTH_FRAMES, axis=0, mode="nearest")
    return np.linalg.norm(np.gradient(sm, axis=0), axis=-1) * _check_fps(fps)


def motion_beats(pos: np.ndarray, fps: float = FPS) -> np.ndarray:
    """Motion-beat mask (T, J) bool: local minima of :func:`smoothed_speeds`.

    Frame i of joint j is a beat when its speed is strictly below the :data:`BEAT_MIN_ORDER`
    frames on each side and the highest speed within :data:`BEAT_RISE_FRAMES` frames on *each*
    side exceeds it by at least max(:data:`BEAT_MIN_RISE_CM_S`, :data:`BEAT_REL_RISE` x the joint's
    95th-percentile speed). The first and last frames are never beats.
    """
    s = smoothed_speeds(pos, fps)  # (T, J)
    r, o = BEAT_RISE_FRAMES, BEAT_MIN_ORDER
    win = sliding_window_view(np.pad(s, ((r, r), (0, 0)), mode="edge"), 2 * r + 1, axis=0)  # (T, J, 2r+1)
    centre, left, right = win[..., r], win[..., :r], win[..., r + 1 :]
    is_min = centre < np.minimum(left[..., r - o :].min(-1), right[..., :o].min(-1))
    thresh = np.maximum(BEAT_MIN_RISE_CM_S, BEAT_REL_RISE * np.percentile(s, 95, axis=0))  # (J,)
    rise = np.minimum(left.max(-1), right.max(-1)) - centre
    beats = is_min & (rise >= thresh[None, :])
    beats[[0, -1]] = False
    return beats


def beat_alignment(onset_times_s: np.ndarray, beats: np.ndarray, fps: float = FPS, sigma_s: float = BEAT_SIGMA_S) -> np.ndarray:
    """Per-joint scores (J,): mean over audio onsets of exp(-d^2 / (2 sigma^2)), d (s) the distance
    from the onset to the joint's nearest motion beat (beats: (T, J) bool mask at times i / fps).

    Onsets outside the motion's time span [0, (T-1)/fps] are dropped (ValueError if none is left).
    A joint without any motion beat scores 0.
    """
    fps = _check_fps(fps)
    beats = np.asarray(beats, dtype=bool)
    if beats.ndim != 2:
        raise ValueError(f"beats must be a (T, J) mask, got shape {beats.shape}")
    T = len(beats)
    a = np.asarray(onset_times_s, dtype=np.float64).ravel()
    a = a[(a >= 0) & (a <= (T - 1) / fps + 1e-9)]
    if len(a) == 0:
        raise ValueError("no audio onsets inside the motion's time span")
    idx = np.arange(T)[:, None]
    prev = np.maximum.accumulate(np.where(beats, idx, -1), axis=0)  # (T, J) last beat <= i, -1 none
    nxt = np.minimum.accumulate(np.where(beats, idx, T)[::-1], axis=0)[::-1]  # first beat >= i, T none
    nxt = np.concatenate([nxt, np.full((1, beats.shape[1]), T)])  # row T: no beat after the end
    f = np.clip(last_frame_at(a, fps), 0, T - 1)  # frame at or before each onset
    p, n = prev[f], nxt[f + 1]  # (K, J)
    d_prev = np.where(p >= 0, a[:, None] - p / fps, np.inf)
    d_next = np.where(n < T, n / fps - a[:, None], np.inf)
    d = np.minimum(d_prev, d_next)
    return np.exp(-(d**2) / (2 * sigma_s**2)).mean(0)


def beat_consistency(
    y: np.ndarray, sr: int, pos: np.ndarray, fps: float = FPS, joint_idx=None, sigma_s: float = BEAT_SIGMA_S
) -> float:
    """BEAT beat-consistency score in [0, 1] (higher = motion beats closer to speech onsets).

    y: mono audio (n,) at sr Hz, starting at motion frame 0; pos: (T, J, 3) positions in cm,
    hip-centric upper body (pass ``joint_idx = upper_body_indices(names, include_hips=False)`` on
    a full skeleton; the hip-centric Hips never moves and would score 0). ``joint_idx=None``: all J
    joints. Audio onsets: :func:`audio_onsets`; motion beats: :func:`motion_beats`; the per-joint
    scores of :func:`beat_alignment` averaged over the joints.
    """
    pos = _check_positions(pos, 3)
    if joint_idx is not None:
        pos = pos[:, np.atleast_1d(np.asarray(joint_idx, dtype=np.int64))]
    return float(beat_alignment(audio_onsets(y, sr), motion_beats(pos, fps), fps, sigma_s).mean())


# ---------------------------------------------------------------------------------------------
# Diversity
# ---------------------------------------------------------------------------------------------


def pairwise_diversity(samples: np.ndarray) -> float:
    """Mean over the S(S-1)/2 sample pairs of the mean per-frame, per-joint L2 distance (cm).

    samples: (S, T, J, 3), S >= 2 samples drawn for the same speech (the paper's Fig. 3 claim).
    """
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim != 4 or x.shape[-1] != 3 or x.shape[0] < 2:
        raise ValueError(f"samples must be (S >= 2, T, J, 3), got shape {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError("samples contain NaN or inf")
    i, j = np.triu_indices(len(x), k=1)
    dist = np.linalg.norm(x[i] - x[j], axis=-1)  # (P, T, J)
    return float(dist.mean())


def distances_to_reference(samples: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Per-sample distances (S,) in cm: for each sample the mean per-frame, per-joint L2 distance to
    ``reference`` over the same frames (no time alignment: both are meant to cover the same span).

    samples: (S, T, J, 3), S >= 1; reference: (T, J, 3). ``.min()`` is the best-of-S distance,
    ``.mean()`` the mean-of-S distance.
    """
    x = np.asarray(samples, dtype=np.float64)
    ref = _check_positions(reference, 1, "reference")
    if x.ndim != 4 or x.shape[-1] != 3 or x.shape[0] < 1:
        raise ValueError(f"samples must be (S >= 1, T, J, 3), got shape {x.shape}")
    if x.shape[1:] != ref.shape:
        raise ValueError(f"samples {x.shape} and reference {ref.shape} must cover the same frames and joints")
    if not np.isfinite(x).all():
        raise ValueError("samples contain NaN or inf")
    return np.linalg.norm(x - ref[None], axis=-1).mean(axis=(1, 2))


def time_normalise(clip: np.ndarray, n_frames: int) -> np.ndarray:
    """A clip (T, J, 3), T >= 2, linearly resampled in time to (n_frames, J, 3): frame k of the result
    lies at the fraction k / (n_frames - 1) of the clip (first and last frames kept)."""
    clip = _check_positions(clip, 2, "clip")
    if n_frames < 2:
        raise ValueError(f"n_frames must be >= 2, got {n_frames}")
    t = np.linspace(0.0, len(clip) - 1, int(n_frames))
    i0 = np.minimum(np.floor(t).astype(np.int64), len(clip) - 2)
    w = (t - i0)[:, None, None]
    return clip[i0] * (1 - w) + clip[i0 + 1] * w


def take_pair_distances(takes: Sequence[np.ndarray], n_frames: int) -> np.ndarray:
    """Distances (P,) in cm between every pair of takes (P = N(N-1)/2, in ``np.triu_indices`` order):
    each take (T_i, J, 3), T_i >= 2, is time-normalised to ``n_frames`` frames
    (:func:`time_normalise`), then the mean per-frame, per-joint L2 distance. N < 2: no pairs."""
    if len(takes) < 2:
        return np.zeros(0)
    x = np.stack([time_normalise(t, n_frames) for t in takes])  # (N, n_frames, J, 3)
    i, j = np.triu_indices(len(x), k=1)
    return np.linalg.norm(x[i] - x[j], axis=-1).mean(axis=(1, 2))


def l1_diversity(clips: Sequence[np.ndarray] | np.ndarray) -> float:
    """Mean absolute deviation (cm) from the mean pose across a set of clips.

    clips: a list of (T_i, J, 3) or an array (N, T, J, 3). The mean pose (J, 3) is taken over all
    frames of all clips; the result is the mean of |p - mean pose| over frames, joints and the three
    axes (multiply by 3J for the per-frame L1 sum some implementations report).
    """
    if isinstance(clips, np.ndarray) and clips.ndim == 4:
        clips = list(clips)
    if isinstance(clips, np.ndarray) or len(clips) == 0:
        raise ValueError("clips must be a non-empty list of (T, J, 3) arrays or an (N, T, J, 3) array")
    arrs = [_check_positions(c, 1, f"clips[{i}]") for i, c in enumerate(clips)]
    if len({a.shape[1] for a in arrs}) != 1:
        raise ValueError("clips have different joint counts")
    allp = np.concatenate(arrs)  # (F, J, 3)
    return float(np.abs(allp - allp.mean(0)).mean())
