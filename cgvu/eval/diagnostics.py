"""Diagnostics of a generation: what forcing a state did to a sample (the app's Steer tab)."""

from __future__ import annotations

import numpy as np

from cgvu.timeline import FPS, frame_span


def steering_effect(plain, forced, force, fps: float = FPS) -> dict:
    """How much forcing a state changed one sample: ``plain`` and ``forced`` are the same sample
    (same seed) without and with ``force`` (a ForceState), each a pipeline Sample.

    Returns ``share`` (the forced state's mean alpha in its module over the forced frames),
    ``changed_from_s`` (first frame whose mean joint distance exceeds 1e-3 cm, None when none does),
    ``mean_cm`` (mean joint distance over the changed frames) and ``max_cm``."""
    d = np.linalg.norm(plain.positions - forced.positions, axis=-1).mean(-1)  # (T,) cm
    changed = np.flatnonzero(d > 1e-3)
    a = forced.alpha[force.module]  # (T, K)
    f0, f1 = frame_span(force.start_s, force.end_s, fps)
    share = float(a[f0:f1, force.state].mean()) if f1 > f0 else float("nan")
    return {
        "share": share,
        "changed_from_s": float(changed[0] / fps) if changed.size else None,
        "mean_cm": float(d[changed].mean()) if changed.size else 0.0,
        "max_cm": float(d.max()),
    }
