"""Frames and times: the one place that maps seconds to 20 fps frames, samples to frames, and pads
speech for the model's look-ahead.

Frame ``i`` stands for time ``i / FPS`` s (paper sec. 3.1: everything at 20 fps). A span of time
``[start_s, end_s)`` *covers* frame ``i`` when ``start_s <= i / FPS < end_s``: a word, a forced
state, a labelled gesture. Worked example: the word "deep" from 0.40 s to 0.80 s covers frames
8..15 (0.40, 0.45, ..., 0.75); frame 16 (0.80 s) belongs to the next word if one starts there.
Times are compared with a tolerance of 1e-9 frame, so 0.8 * 20 = 15.999999999999998 still counts as 16.

A clip of ``n`` samples at ``sr`` Hz has ``n * FPS // sr`` frames: the frames whose whole 50 ms
lies inside the clip (the log-mel spectrogram is cut to it, cgvu.speech.audio).

The generator looks ``F`` frames ahead (ModelConfig.future_frames), so predicting the last of
``T`` frames needs speech features up to frame ``T + F - 2``: the features are padded with
``F - 1`` frames of silence (the corpus' silence mel, no word) at the end (``pad_speech``).
"""

from __future__ import annotations

import numpy as np

FPS = 20  # paper sec. 3.1: audio, words and motion at 20 fps
_EPS = 1e-9


def n_frames(n_samples: int, sr: int) -> int:
    """Whole 20 fps frames in ``n_samples`` samples at ``sr`` Hz."""
    return n_samples * FPS // sr


def first_frame_at(t_s, fps: float = FPS):
    """The first frame at or after time ``t_s`` (scalar or array): ``ceil(t * fps)``."""
    f = np.ceil(np.asarray(t_s, dtype=np.float64) * fps - _EPS).astype(np.int64)
    return int(f) if f.ndim == 0 else f


def last_frame_at(t_s, fps: float = FPS):
    """The last frame at or before time ``t_s`` (scalar or array): ``floor(t * fps)``."""
    f = np.floor(np.asarray(t_s, dtype=np.float64) * fps + _EPS).astype(np.int64)
    return int(f) if f.ndim == 0 else f


def frame_span(start_s: float, end_s: float, fps: float = FPS) -> tuple[int, int]:
    """``(a, b)``: frames ``a .. b-1`` are those a span ``[start_s, end_s)`` covers."""
    return first_frame_at(start_s, fps), first_frame_at(end_s, fps)


def frame_times(n: int, fps: float = FPS) -> np.ndarray:
    """(n,) the time of each frame, s."""
    return np.arange(n) / fps


def duration_s(n: int, fps: float = FPS) -> float:
    """Seconds spanned by ``n`` frames at ``fps``."""
    return n / fps


def speech_padding(future_frames: int) -> int:
    """Frames of silence after the speech so the look-ahead of the last frame is defined."""
    return future_frames - 1


def pad_speech(mel: np.ndarray, word_feats: np.ndarray, future_frames: int, silence_mel: np.ndarray):
    """(T, 27) normalised mel and (T, 32) word features -> (T + F - 1, .) each, float32: silence mel
    and zero word vectors appended (module docstring)."""
    n = speech_padding(future_frames)
    mel = np.concatenate([mel, np.repeat(np.asarray(silence_mel)[None], n, 0)]).astype(np.float32, copy=False)
    words = np.concatenate([word_feats, np.zeros((n, word_feats.shape[1]), np.float32)])
    return mel, words
