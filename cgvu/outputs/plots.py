"""Figures: wrist trajectories (the paper's Fig. 3), SRRFC state-selection heatmaps, training curves.

Matplotlib through its object API on the Agg canvas (``matplotlib.figure.Figure``), never
``pyplot``: no global backend switch, no figure left open, safe in a server. Every function
writes one PNG atomically and returns its path.

Coordinates are those of ``cgvu.skeleton.motion_positions``: Y up, and the character faces +Z in
SeG and GENEA 2020 data (see ``cgvu.outputs.render.facing_direction``), so the front view plots X
(the character's left is to the right of the plot, as when facing them) against Y, and the top
view X against Z with +Z (the front) at the bottom of the panel.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from cgvu.io import atomic_path
from cgvu.joints import find_wrists
from cgvu.speech.words import Word

_DPI = 110
# PNG files: RGB when the figure is opaque (as cgvu's are) at zlib level 3: half matplotlib's
# writing time at the same size (docs/speed.md)
_PNG_COMPRESS_LEVEL = 3


def _write_png(canvas, path: Path) -> None:
    """The drawn canvas as a PNG (RGB; RGBA if some pixel is not opaque, as under a matplotlibrc with
    a transparent figure colour), tagged with its dpi, atomically."""
    from PIL import Image

    rgba = np.asarray(canvas.buffer_rgba())
    img = Image.fromarray(rgba[..., :3] if (rgba[..., 3] == 255).all() else rgba)
    with atomic_path(path) as tmp:
        img.save(tmp, format="png", compress_level=_PNG_COMPRESS_LEVEL, dpi=(_DPI, _DPI))


def save_png(fig: Figure, path) -> Path:
    """Draw ``fig`` at cgvu's dpi and write it to ``path`` (.png) atomically; the one PNG writer of
    every cgvu figure (these plots, the evaluation report's)."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"figure path must end in .png, got {path}")
    canvas = FigureCanvasAgg(fig)
    fig.set_dpi(_DPI)
    canvas.draw()
    _write_png(canvas, path)
    return path


def wrist_trajectories(positions: np.ndarray, joint_names: Sequence[str], path, title: str | None = None) -> Path:
    """Both wrists' paths for every sample: front view (X, Y) and top view (X, Z).

    positions: (S, T, J, 3) joint positions (cm), S samples of the same speech; joint_names: (J,).
    One colour per sample; left wrist solid, right wrist dashed; a dot marks each start.
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 4 or pos.shape[-1] != 3 or min(pos.shape) < 1:
        raise ValueError(f"positions must be (S, T, J, 3), got shape {pos.shape}")
    if len(joint_names) != pos.shape[2]:
        raise ValueError(f"got {len(joint_names)} joint names for {pos.shape[2]} joints")
    if not np.isfinite(pos).all():
        raise ValueError("positions contain NaN or infinite values")
    li, ri = find_wrists(joint_names)
    S = pos.shape[0]
    colors = _sample_colors(S)

    fig = Figure(figsize=(11, 5.6))
    front, top = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1, 1]})
    for s in range(S):
        for j, style in ((li, "-"), (ri, "--")):
            xyz = pos[s, :, j]  # (T, 3)
            front.plot(xyz[:, 0], xyz[:, 1], style, color=colors[s], lw=1.3, alpha=0.9)
            top.plot(xyz[:, 0], xyz[:, 2], style, color=colors[s], lw=1.3, alpha=0.9)
            front.plot(xyz[0, 0], xyz[0, 1], "o", color=colors[s], ms=4)
            top.plot(xyz[0, 0], xyz[0, 2], "o", color=colors[s], ms=4)
    front.set(title="front view", xlabel="x (cm)  [character's left \u2192]", ylabel="y, height (cm)")
    top.set(title="top view", xlabel="x (cm)  [character's left \u2192]", ylabel="z (cm)  [front \u2193]")
    top.invert_yaxis()  # +Z (the front) at the bottom: seen from above, left still on the right
    for ax in (front, top):
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    handles = [_line(colors[s], "-", f"sample {s + 1}") for s in range(S)]
    handles += [_line("0.3", "-", "left wrist"), _line("0.3", "--", "right wrist")]
    fig.legend(handles=handles, loc="outside right center", fontsize=9, frameon=False)
    if title:
        fig.suptitle(title)
    fig.set_layout_engine("constrained")
    return save_png(fig, path)


def _sample_colors(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "turbo"]
    return [cmap(i if n <= 10 else i / max(n - 1, 1)) for i in range(n)]


def _line(color, style: str, label: str):
    from matplotlib.lines import Line2D

    return Line2D([], [], color=color, linestyle=style, lw=1.5, label=label)


def state_heatmaps(alpha: np.ndarray, words: Sequence[Word], fps: float, path, title: str | None = None) -> Path:
    """α, the state-selection probabilities of each SRRFC module, over time.

    alpha: (M, T, K): M modules, T frames at ``fps``, K states; frame i is time i / fps.
    words: the transcript (``Word`` with start_s, end_s), drawn under the time axis at each word's
    centre, with faint lines at word starts; labels are turned upright and thinned out when they
    would overlap. The figure widens with the clip (10 s and 60 s both stay readable).
    """
    return state_heatmaps_many([alpha], words, fps, [path], [title])[0]


def state_heatmaps_many(alphas, words: Sequence[Word], fps: float, paths, titles=None) -> list[Path]:
    """:func:`state_heatmaps` of several samples of one speech (the same words, frames and states):
    the figure is laid out once and each further sample only swaps the pictures and the title (the
    same pixels as drawing each alone, tested, in less time; the later samples redraw only the heatmap
    axes: :class:`_HeatmapReuse`)."""
    titles = list(titles) if titles is not None else [None] * len(paths)
    if not len(alphas) == len(paths) == len(titles):
        raise ValueError(f"got {len(alphas)} alphas, {len(paths)} paths and {len(titles)} titles")
    out, reuse = [], None
    for alpha, path, title in zip(alphas, paths, titles):
        a = _check_alpha(alpha, words, fps)
        if reuse is not None and reuse.shape == a.shape and _vmax(a) is not None:  # probabilities: a fixed 0..1 scale
            out.append(reuse.save(a, title or _default_title(a, fps), path))
            continue
        fig, images, title_ax = _heatmap_figure(a, words, fps, title)
        out.append(save_png(fig, path))
        fig.set_layout_engine("none")  # keep the layout just computed for the next samples
        reuse = _HeatmapReuse(a.shape, fig, images, title_ax)
    return out


class _HeatmapReuse:
    """A drawn heatmap figure whose later samples redraw only the heatmap axes: everything else (the
    word strip, the colour bar, the labels) is drawn once into a background, restored before each
    sample (matplotlib's blitting). The same pixels as drawing the whole figure (tested), faster."""

    def __init__(self, shape, fig: Figure, images, title_ax):
        self.shape, self.fig, self.images, self.title_ax = shape, fig, images, title_ax
        self.axes = [image.axes for image in images]
        self.background = None

    def save(self, a: np.ndarray, title: str, path) -> Path:
        """Redraw the heatmaps with one sample's alpha (M, T, K) and ``title``, write the PNG at ``path``; returns it."""
        path = Path(path)
        canvas = self.fig.canvas
        if self.background is None:  # the figure without its heatmap axes, at the saved resolution
            self.fig.set_dpi(_DPI)
            for ax in self.axes:
                ax.set_visible(False)
            canvas.draw()
            self.background = canvas.copy_from_bbox(self.fig.bbox)
            for ax in self.axes:
                ax.set_visible(True)
        for m, image in enumerate(self.images):
            image.set_data(a[m].T)
        self.title_ax.set_title(title)
        canvas.restore_region(self.background)
        for ax in self.axes:
            self.fig.draw_artist(ax)
        _write_png(canvas, path)
        return path


def _check_alpha(alpha, words: Sequence[Word], fps: float) -> np.ndarray:
    a = np.asarray(alpha, dtype=np.float64)
    if a.ndim != 3 or min(a.shape) < 1:
        raise ValueError(f"alpha must be (M, T, K) = (modules, frames, states), got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("alpha contains NaN or infinite values")
    if not (isinstance(fps, (int, float)) and fps > 0 and math.isfinite(fps)):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    for w in words:
        if not (w.end_s >= w.start_s >= 0):
            raise ValueError(f"word {w.word!r}: need 0 <= start_s <= end_s, got {w.start_s}, {w.end_s}")
    return a


def _vmax(a: np.ndarray):
    return 1.0 if a.max() <= 1.0 + 1e-6 and a.min() >= -1e-6 else None  # probabilities: 0..1


def _default_title(a: np.ndarray, fps: float) -> str:
    M, T, K = a.shape
    return f"SRRFC state selection \u03b1: {M} modules, {K} states, {T / fps:.1f} s"


def _heatmap_figure(a: np.ndarray, words: Sequence[Word], fps: float, title: str | None):
    """The heatmap figure of one checked alpha: (figure, the M images, the axes holding the title)."""
    M, T, K = a.shape
    duration = T / fps
    t0, t1 = -0.5 / fps, (T - 0.5) / fps  # pixel i is centred on its time i / fps
    shown = [w for w in words if w.start_s < t1]

    width_in = float(np.clip(3.0 + 0.36 * duration, 9.0, 26.0))
    row_in = float(np.clip(width_in / 12, 1.15, 2.0)) * (1.0 if K <= 16 else 1.4)
    words_in = 0.1 + 0.045 * max((len(w.word) for w in shown), default=0)  # room for upright labels
    fig = Figure(figsize=(width_in, 0.9 + M * row_in + min(words_in, 1.3)))
    axes = fig.subplots(M + 1, 1, sharex=True, gridspec_kw={"height_ratios": [row_in] * M + [min(words_in, 1.3)]})
    heat_axes, word_ax = axes[:M], axes[M]
    vmax = _vmax(a)
    # Word-start lines: faint, and fainter still when speech is dense (they would stripe the map).
    pt_per_s = width_in * 72 * 0.85 / duration
    line_alpha = 0.35 if len(shown) < 2 or np.median(np.diff([w.start_s for w in shown])) * pt_per_s > 12 else 0.18
    images = []
    for m, ax in enumerate(heat_axes):
        image = ax.imshow(
            a[m].T,
            aspect="auto",
            origin="lower",
            interpolation="nearest",
            extent=(t0, t1, 0.5, K + 0.5),
            cmap="viridis",  # states counted from 1, as in --force-state
            vmin=0.0 if vmax else None,
            vmax=vmax,
        )
        images.append(image)
        ax.set_ylabel(f"module {m + 1}\nstate")
        ax.yaxis.set_major_locator(_int_locator(K))
        if shown:  # one collection per module, not a line artist per word (~3x faster to draw)
            ax.vlines([w.start_s for w in shown], 0.5, K + 0.5, colors="white", lw=0.6, alpha=line_alpha)
            ax.set_ylim(0.5, K + 0.5)
    fig.colorbar(image, ax=list(heat_axes), label="\u03b1 (state-selection probability)", fraction=0.025, pad=0.01)
    _word_row(word_ax, shown, t0, t1, width_in)
    word_ax.set_xlabel("time (s)")
    word_ax.set_xlim(t0, t1)
    heat_axes[0].set_title(title or _default_title(a, fps))
    fig.set_layout_engine("constrained")
    return fig, images, heat_axes[0]


def _int_locator(k: int):
    from matplotlib.ticker import MaxNLocator

    return MaxNLocator(nbins=min(k, 8), integer=True)


def _word_row(ax, words: Sequence[Word], t0: float, t1: float, width_in: float) -> None:
    """Word labels at their centre times in a strip of their own; start ticks; thinning."""
    ax.set_ylim(0, 1)
    ax.set_yticks([])
    for side in ("left", "right", "top"):
        ax.spines[side].set_visible(False)
    if not words:
        ax.text(0.5, 0.5, "(no words)", transform=ax.transAxes, ha="center", va="center", color="0.5")
        return
    fontsize = 8
    pt_per_s = width_in * 72 * 0.85 / max(t1 - t0, 1e-9)  # the axes spans ~85 % of the width
    centres = np.array([(w.start_s + w.end_s) / 2 for w in words])
    widths_pt = np.array([0.6 * fontsize * len(w.word) + 2 for w in words])
    gaps_pt = np.diff(centres) * pt_per_s
    flat_fits = len(words) < 2 or bool(np.all(gaps_pt >= (widths_pt[:-1] + widths_pt[1:]) / 2))
    keep = list(range(len(words)))
    if not flat_fits:  # upright labels need about one line height each; drop what still overlaps
        keep, last = [], -np.inf
        for i, c in enumerate(centres):
            if (c - last) * pt_per_s >= fontsize * 1.25:
                keep.append(i)
                last = c
    # the word starts as one collection, not a line artist per word
    ax.vlines([w.start_s for w in words], 0.0, 1.0, colors="0.6", lw=0.5, alpha=0.5, transform=ax.get_xaxis_transform())
    for i in keep:
        w = words[i]
        ax.text(
            centres[i],
            0.95 if not flat_fits else 0.5,
            w.word,
            fontsize=fontsize,
            ha="center",
            va="top" if not flat_fits else "center",
            rotation=0 if flat_fits else 90,
            clip_on=True,
        )
    if len(keep) < len(words):
        ax.text(
            1.0,
            -0.02,
            f"{len(keep)} of {len(words)} words labelled",
            transform=ax.transAxes,
            ha="right",
            va="top",
            fontsize=7,
            color="0.4",
        )


def _read_rows(rows) -> list[dict]:
    if isinstance(rows, (str, os.PathLike)):
        with open(rows, newline="", encoding="utf-8") as f:
            return list(csv.DictReader(f))
    return [dict(r) for r in rows]


def training_curves(rows, path, title: str | None = None) -> Path:
    """The columns of cgvu's ``losses.csv`` in four panels: MSE (train and validation), the state
    entropy, the GAN losses, and the schedules (temperature, scheduled-sampling probability)."""
    table = _read_rows(rows)
    if not table:
        raise ValueError("no rows to plot")
    if "epoch" not in table[0]:
        raise ValueError(f"rows need an 'epoch' column, got columns {list(table[0])}")
    epoch = np.array([float(r["epoch"]) for r in table])

    def col(name):
        return np.array([float(r[name]) if r.get(name) not in (None, "") else np.nan for r in table])

    panels = [
        ("MSE (normalised pose units)", ["train_mse", "val_mse"], True),
        ("entropy of mean selection", ["entropy"], False),
        ("GAN", ["d_loss", "g_adv"], False),
        ("schedules", ["temperature", "sched_sampling"], False),
    ]
    fig = Figure(figsize=(13, 3.6))
    axes = fig.subplots(1, len(panels))
    for ax, (label, names, log) in zip(axes, panels):
        for n in names:
            if n in table[0]:
                ax.plot(epoch, col(n), label=n)
        if log:
            ax.set_yscale("log")
        ax.set(xlabel="epoch", title=label)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.set_layout_engine("constrained")
    return save_png(fig, path)


def loss_curves_compare(curves: dict, path, column: str = "val_mse", title: str | None = None) -> Path:
    """One curve per run: ``curves`` maps a run name to its losses.csv path (or rows)."""
    if not curves:
        raise ValueError("no runs to compare")
    fig = Figure(figsize=(7, 4.2))
    ax = fig.subplots()
    for name, rows in curves.items():
        table = _read_rows(rows)
        if not table or column not in table[0]:
            raise ValueError(f"run {name!r} has no column {column!r}")
        ax.plot([float(r["epoch"]) for r in table], [float(r[column]) for r in table], label=name)
    ax.set(xlabel="epoch", ylabel=column)
    ax.set_yscale("log")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    fig.set_layout_engine("constrained")
    return save_png(fig, path)
