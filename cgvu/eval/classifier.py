"""The gesture classifier behind the semantic accuracy: logistic regression on hip-centric upper-body
segments resampled to CLF_FRAMES frames, trained on natural motion of the training split and cached
by content (cgvu.eval.evaluate)."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from cgvu.io import atomic_path, content_hash
from cgvu.timeline import FPS

log = logging.getLogger(__name__)

CLF_FRAMES = 16  # classifier: segments resampled to this many frames (~0.25 s apart for a 4 s segment)
CLF_C = 1.0  # inverse L2 strength of the logistic regression (chosen on the SeG validation split)
CLF_FORMAT = "cgvu-gesture-clf-1"


def clip_features(clip: np.ndarray, n_frames: int = CLF_FRAMES) -> np.ndarray:
    """Classifier features (F,) of a segment (T, K, 3), T >= 2: the clip linearly resampled to
    ``n_frames`` frames (n_frames * 3K values), then per coordinate mean, std, min, max of the
    positions and mean |v|, std of the velocity (cm/s): F = 3K (n_frames + 6)."""
    clip = np.asarray(clip, dtype=np.float64)
    if clip.ndim != 3 or clip.shape[0] < 2:
        raise ValueError(f"segment must be (T >= 2, K, 3), got shape {clip.shape}")
    flat = clip.reshape(len(clip), -1)  # (T, 3K)
    t = np.linspace(0.0, len(flat) - 1, n_frames)
    i0 = np.minimum(np.floor(t).astype(np.int64), len(flat) - 2)
    w = (t - i0)[:, None]
    resampled = flat[i0] * (1 - w) + flat[i0 + 1] * w  # (n_frames, 3K)
    v = np.diff(flat, axis=0) * FPS  # (T-1, 3K)
    return np.concatenate([resampled.ravel(), flat.mean(0), flat.std(0), flat.min(0), flat.max(0), np.abs(v).mean(0), v.std(0)])


@dataclass
class GestureClassifier:
    """Linear softmax classifier on standardised :func:`clip_features` (see the module docstring)."""

    labels: list[str]
    mean: np.ndarray  # (F,)
    scale: np.ndarray  # (F,)
    coef: np.ndarray  # (C, F)
    intercept: np.ndarray  # (C,)

    def scores(self, segments: Sequence[np.ndarray]) -> np.ndarray:
        """Class scores (N, C) of segments, each (T, K, 3)."""
        x = (np.stack([clip_features(s) for s in segments]) - self.mean) / self.scale
        return x @ self.coef.T + self.intercept

    def ranked(self, segments: Sequence[np.ndarray]) -> np.ndarray:
        """Label indices (N, C), best first (ties: the lower index first)."""
        return np.argsort(-self.scores(segments), axis=1, kind="stable")

    def save(self, path: Path) -> Path:
        """Write the classifier as an npz (no pickles) at ``path``, atomically; returns the path."""
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez(
                    f,
                    format=np.array(CLF_FORMAT),
                    labels=np.array(json.dumps(self.labels)),
                    mean=self.mean,
                    scale=self.scale,
                    coef=self.coef,
                    intercept=self.intercept,
                )
        return path

    @classmethod
    def load(cls, path: Path) -> "GestureClassifier":
        """Read a classifier written by :meth:`save`; raises ValueError for any other file."""
        with np.load(path, allow_pickle=False) as z:
            if str(z["format"]) != CLF_FORMAT:
                raise ValueError(f"{path}: not a {CLF_FORMAT} file")
            return cls(json.loads(str(z["labels"])), z["mean"], z["scale"], z["coef"], z["intercept"])


def gesture_classifier(
    segments: Sequence[np.ndarray], labels: Sequence[str], cache_dir: Path
) -> tuple[GestureClassifier, Path, bool]:
    """Train (or load from ``cache_dir/semantic_clf-<key>.npz``) the classifier on natural training
    segments (list of (T, K, 3)) and their labels. Deterministic (lbfgs, no random init)."""
    from sklearn.linear_model import LogisticRegression

    if len(set(labels)) < 2:
        raise ValueError(f"the classifier needs at least 2 labels in the training segments, got {sorted(set(labels))}")
    key = content_hash(segments, CLF_FORMAT, CLF_FRAMES, CLF_C, *labels)
    path = Path(cache_dir) / f"semantic_clf-{key}.npz"
    if path.is_file():
        return GestureClassifier.load(path), path, True
    names = sorted(set(labels))
    index = {n: i for i, n in enumerate(names)}
    x = np.stack([clip_features(s) for s in segments])  # (N, F)
    mean = x.mean(0)
    scale = x.std(0)
    scale = np.where(scale > 1e-6, scale, 1.0)  # constant features (e.g. the Hips) stay as they are
    y = np.array([index[lab] for lab in labels])
    log.info("training the gesture classifier (%d segments, %d labels)", len(x), len(names))
    lr = LogisticRegression(C=CLF_C, max_iter=2000).fit((x - mean) / scale, y)
    coef, intercept = lr.coef_, lr.intercept_
    if len(names) == 2:  # binary problems come back as one row: expand to two classes
        coef = np.concatenate([-coef / 2, coef / 2])
        intercept = np.array([-intercept[0] / 2, intercept[0] / 2])
    clf = GestureClassifier(names, mean, scale, np.asarray(coef, np.float64), np.asarray(intercept, np.float64))
    clf.save(path)
    return GestureClassifier.load(path), path, False
