"""scripts/measure_real_speech.py: the voiced frames of a recording and the acceleration split
between them and the pauses, on signals whose answer is known."""

import numpy as np
import pytest

from cgvu.speech import audio
from cgvu.timeline import FPS
from tests.scripts import load_script


def test_voiced_mask_marks_the_frames_of_the_loud_stretch():
    mod = load_script("measure_real_speech")
    sr = audio.SAMPLE_RATE
    t = np.arange(3 * sr) / sr
    y = np.where((t >= 1.0) & (t < 2.0), 0.3 * np.sin(2 * np.pi * 220 * t), 0.0).astype(np.float32)
    mask = mod.voiced_mask(y, 3 * FPS)
    assert mask.shape == (3 * FPS,)
    assert mask[FPS + 2 : 2 * FPS - 2].all() and not mask[: FPS - 2].any() and not mask[2 * FPS + 2 :].any()


def test_acceleration_is_split_between_voiced_frames_and_pauses():
    mod = load_script("measure_real_speech")
    T = 40
    pos = np.zeros((T, 2, 3))
    # still for 20 frames, then a constant acceleration a (cm/s²) on x from rest: the frame where it
    # starts has half of a as its second difference, every later frame a
    a = 50.0
    k = np.arange(T - 20) / FPS
    pos[20:, :, 0] = (0.5 * a * k**2)[:, None]
    voiced = np.arange(T) >= 21
    fig = mod.motion_figures(pos, voiced)
    assert fig["acceleration_voiced"] == pytest.approx(a)
    assert fig["acceleration_pauses"] == pytest.approx(0.5 * a / 20)  # frames 1-20: only frame 20 moves
    assert fig["voiced_fraction"] == pytest.approx(voiced[1:-1].mean())
    assert fig["acceleration"] == pytest.approx(np.linalg.norm(np.diff(pos, n=2, axis=0), axis=-1).mean() * FPS**2)
    assert mod.motion_figures(pos, np.zeros(T, bool))["acceleration_voiced"] is None
