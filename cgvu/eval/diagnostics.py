"""Diagnostics of a generation: what forcing a state did to a sample (the app's Steer tab)."""

from __future__ import annotations

import numpy as np

from cgvu.timeline import FPS, frame_span


def steering_effect(plain, forced, force, fps: float = FPS, joint_names=None) -> dict:
    """How much forcing a state changed one sample: ``plain`` and ``forced`` are the same sample
    (same seed) without and with ``force`` (a ForceState), each a pipeline Sample.

    Returns ``share`` (the forced state's mean alpha in its module over the forced frames),
    ``changed_from_s`` (first frame whose mean joint distance exceeds 1e-3 cm, None when none does),
    ``mean_cm`` (mean joint distance over the changed frames), ``max_cm`` and, given the skeleton's
    ``joint_names``, ``inside_cm``: the mean hip-centric upper-body joint distance over the forced
    frames, the measure of two natural takes apart (cgvu.eval.evaluate's take distance)."""
    d = np.linalg.norm(plain.positions - forced.positions, axis=-1).mean(-1)  # (T,) cm
    changed = np.flatnonzero(d > 1e-3)
    a = forced.alpha[force.module]  # (T, K)
    f0, f1 = frame_span(force.start_s, force.end_s, fps)
    share = float(a[f0:f1, force.state].mean()) if f1 > f0 else float("nan")
    inside = None
    if joint_names is not None and f1 > f0:
        from cgvu.eval.metrics import upper_body_positions

        u0, u1 = (upper_body_positions(x.positions[f0:f1], joint_names) for x in (plain, forced))
        inside = float(np.linalg.norm(u1 - u0, axis=-1).mean())
    return {
        "share": share,
        "inside_cm": inside,
        "changed_from_s": float(changed[0] / fps) if changed.size else None,
        "mean_cm": float(d[changed].mean()) if changed.size else 0.0,
        "max_cm": float(d.max()),
    }
