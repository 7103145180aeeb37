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


LABEL_BAND = 0.15  # the top of each view holds its label (cgvu.outputs.render: 12 % of the cell)
FIGURE_DILATE_PX = 3  # the figure's lines widened by this many pixels before the views are compared
_CHUNK_FRAMES = 64  # frames decoded and compared at once (a minute of 960 x 400 video would be 1.4 GB)


def _figure_masks(rgb: np.ndarray) -> np.ndarray:
    """(F, H, W, 3) frames -> (F, H, W) bool: the figure's pixels (its bones are red, blue or dark
    grey; the backdrop and the floor are light, unsaturated grey), widened by FIGURE_DILATE_PX."""
    from scipy.ndimage import binary_dilation

    x = rgb.astype(np.int16)
    mask = (x.mean(-1) < 170) | (x.max(-1) - x.min(-1) > 60)
    r = FIGURE_DILATE_PX
    disk = np.hypot(*np.mgrid[-r : r + 1, -r : r + 1]) <= r
    return binary_dilation(mask, structure=disk[None])


def view_difference(video, n_views: int) -> float:
    """How different the sample views of a side-by-side video look: for every pair of views and
    every frame, the share of the figure's pixels that only one of the two views covers (1 - the
    intersection over union of the two figures, their lines widened by FIGURE_DILATE_PX), averaged
    over pairs and frames; below the label band (the labels differ by their text alone). 0: every
    view shows the same pose at every frame; 1: the figures never overlap. The layout is
    ``cgvu.outputs.render.side_by_side_layout(n_views)``."""
    import av

    from cgvu.outputs.render import side_by_side_layout

    if n_views < 2:
        raise ValueError(f"need 2 or more views to compare, got {n_views}")
    rows, cols = side_by_side_layout(n_views)
    pairs = [(i, j) for i in range(n_views) for j in range(i + 1, n_views)]
    total, n_frames = np.zeros(len(pairs)), 0

    def add(chunk: list[np.ndarray]) -> None:  # a chunk of frames at once: memory stays bounded
        frames = np.stack(chunk)
        h, w = frames.shape[1] // rows, frames.shape[2] // cols
        top = int(round(LABEL_BAND * h))
        cells = [(r, c) for r in range(rows) for c in range(cols)][:n_views]
        views = [_figure_masks(frames[:, r * h + top : (r + 1) * h, c * w : (c + 1) * w]) for r, c in cells]
        for k, (i, j) in enumerate(pairs):
            union = (views[i] | views[j]).sum(axis=(1, 2))
            inter = (views[i] & views[j]).sum(axis=(1, 2))
            total[k] += np.where(union > 0, 1.0 - inter / np.maximum(union, 1), 0.0).sum()

    chunk: list[np.ndarray] = []
    with av.open(str(video)) as box:
        for f in box.decode(video=0):
            chunk.append(f.to_ndarray(format="rgb24"))
            n_frames += 1
            if len(chunk) == _CHUNK_FRAMES:
                add(chunk)
                chunk = []
    if chunk:
        add(chunk)
    if n_frames == 0:
        raise ValueError(f"{video}: no video frames")
    return float(total.mean() / n_frames)
