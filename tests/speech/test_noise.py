"""cgvu.speech.noise: coloured noise, speech level, rooms and noisy recordings (scripts/noisy_corpus.py)."""

import numpy as np
import pytest

from cgvu.speech import audio, noise

SR = audio.SAMPLE_RATE


def _bursts(seconds=4.0, on_s=0.5, amp=0.3):
    """Tone bursts of ``on_s`` s every second, digital silence between: voiced RMS amp / sqrt(2)."""
    t = np.arange(int(seconds * SR)) / SR
    y = amp * np.sin(2 * np.pi * 220 * t) * ((t % 1.0) < on_s)
    return y.astype(np.float32)


@pytest.mark.parametrize("beta", [0.0, 1.0, 2.0])
def test_coloured_noise_has_unit_rms_and_the_asked_spectral_slope(beta):
    y = noise.coloured_noise(1 << 16, beta, np.random.default_rng(0))
    assert y.dtype == np.float32 and abs(float(np.sqrt(np.mean(y.astype(np.float64) ** 2))) - 1.0) < 1e-4
    p = np.abs(np.fft.rfft(y)) ** 2
    f = np.arange(len(p))
    band = (f > 100) & (f < 20000)
    slope = np.polyfit(np.log(f[band]), np.log(p[band] + 1e-30), 1)[0]
    assert abs(slope + beta) < 0.1  # power ~ 1 / f**beta
    assert np.array_equal(y, noise.coloured_noise(1 << 16, beta, np.random.default_rng(0)))


def test_speech_level_is_the_voiced_samples_rms_not_the_pauses():
    y = _bursts()
    assert abs(noise.speech_level(y) - 0.3 / np.sqrt(2)) < 0.02  # the whole file's RMS is half that
    assert float(np.sqrt(np.mean(y**2))) < 0.16


def test_noisy_adds_noise_at_the_asked_ratio_keeps_the_length_and_never_clips():
    y = _bursts()
    for snr in (10.0, 25.0):
        out = noise.noisy(y, snr, np.random.default_rng(1), beta=1.0)
        assert out.shape == y.shape and out.dtype == np.float32
        added = out.astype(np.float64) - y
        measured = 20 * np.log10(noise.speech_level(y) / np.sqrt(np.mean(added**2)))
        assert abs(measured - snr) < 0.2
    loud = noise.noisy(3.0 * y, 0.0, np.random.default_rng(1))
    assert float(np.max(np.abs(loud))) <= 0.99 + 1e-6


def test_room_fills_the_pauses_after_speech_not_before_and_keeps_the_level():
    y = _bursts(seconds=2.0, on_s=0.3)
    wet = noise.noisy(y, 200.0, np.random.default_rng(2), rt60_s=0.5)  # no audible noise, a room
    after = (np.arange(len(y)) / SR % 1.0 > 0.32) & (np.arange(len(y)) / SR % 1.0 < 0.45)
    assert float(np.abs(y[after]).max()) == 0.0 and float(np.sqrt(np.mean(wet[after] ** 2))) > 0.01
    assert abs(noise.speech_level(wet) / noise.speech_level(y) - 1.0) < 0.1
    h = noise.room_response(0.5, SR, np.random.default_rng(0))
    assert abs(float(np.sum(h.astype(np.float64) ** 2)) - 1.0) < 1e-5 and h[0] == h.max()
    tail = h[1:].astype(np.float64) ** 2
    early, late = tail[: SR // 20].sum(), tail[-SR // 20 :].sum()
    assert late < early * 1e-4  # 60 dB down by RT60
    assert np.array_equal(noise.room_response(0.0, SR, np.random.default_rng(0)), np.ones(1, np.float32))


def test_noise_bank_holds_log_mel_of_each_colour():
    bank = noise.noise_bank(3, 2.0, np.random.default_rng(0))
    assert bank.shape == (3, 40, audio.N_MELS) and np.isfinite(bank).all()
    tilt = bank[:, :, -3:].mean((1, 2)) - bank[:, :, :3].mean((1, 2))  # high bands minus low bands
    assert tilt[0] > tilt[1] > tilt[2]  # white, pink, brown: ever less power up high
    with pytest.raises(ValueError, match="n_items"):
        noise.noise_bank(0, 1.0, np.random.default_rng(0))
