"""Recording conditions the training speech lacks: background noise and room reverberation.

The demo corpus's speech is synthesized (espeak-ng), so its pauses are digital silence and it has
no room; speech a user records has a noise floor under every pause and a room around it. Real
clips measured at the network's input (``scripts/measure_real_speech.py``: gradio's four sample
recordings): their normalised log-mel sits about 0.7 band deviations above the training speech's
on average, most of it in the pauses, and a default trained without rooms moved in
their pauses as much as while they spoke (103 against 115 cm/s²; natural motion: 54 against 109).

This module makes such conditions, seeded, for two uses:

- :func:`noisy` turns a clean recording into a noisy, reverberant one (``scripts/noisy_corpus.py``
  builds a validation corpus of them, to choose models on);
- :func:`noise_bank` gives log-mel spectra of coloured noise for the training augmentation
  ``train.audio_room`` (``cgvu.train``), which mixes them into the training windows' log-mel
  in the power domain (``log(exp(speech) + exp(noise))``, the expected log-mel of the sum when the
  two are independent) at a random signal-to-noise ratio.

Noise colour: power spectrum ``1 / f**beta`` (beta 0 white, 1 pink, 2 brown), made by shaping
white noise's spectrum. Reverberation: an exponentially decaying noise impulse response with the
given RT60 (the time for the energy to fall by 60 dB) and a direct path, a common synthetic room.
"""

from __future__ import annotations

import numpy as np

from cgvu.speech import audio


def coloured_noise(n: int, beta: float, rng: np.random.Generator) -> np.ndarray:
    """(n,) float32 noise with power spectrum ~ 1 / f**beta, unit RMS."""
    if n < 1:
        raise ValueError(f"noise length must be >= 1 sample, got {n}")
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.arange(len(spec), dtype=np.float64)
    f[0] = 1.0  # no infinite gain at DC; the mean is removed below
    spec *= f ** (-beta / 2.0)
    y = np.fft.irfft(spec, n)
    y -= y.mean()
    rms = np.sqrt(np.mean(y**2))
    return (y / rms if rms > 0 else y).astype(np.float32)


def speech_level(y: np.ndarray, sr: int = audio.SAMPLE_RATE) -> float:
    """RMS of the recording's voiced samples (:func:`cgvu.speech.audio.voiced_intervals`), the level
    a signal-to-noise ratio is measured against; the whole recording's RMS when nothing is voiced."""
    y = np.asarray(y, dtype=np.float64)
    iv = np.round(audio.voiced_intervals(y.astype(np.float32), sr) * sr).astype(int)  # seconds -> samples
    x = np.concatenate([y[a:b] for a, b in iv]) if len(iv) else y
    return float(np.sqrt(np.mean(x**2))) if x.size else 0.0


# The room's reverberant tail, in amplitude against a direct path of 1 (its energy: the square);
# cgvu.train's log-mel room uses the same.
ROOM_TAIL_AMPLITUDE = 0.7


def room_response(rt60_s: float, sr: int, rng: np.random.Generator, direct: float = 1.0) -> np.ndarray:
    """A synthetic room impulse response: a direct path of weight ``direct`` and exponentially
    decaying noise (energy down 60 dB after ``rt60_s``, ``ROOM_TAIL_AMPLITUDE`` in all), normalised
    to unit energy."""
    if rt60_s <= 0:
        return np.ones(1, np.float32)
    n = max(1, int(rt60_s * sr))
    t = np.arange(n) / sr
    tail = rng.standard_normal(n) * np.exp(-6.9078 * t / rt60_s)  # amplitude: 10**(-3 t / rt60)
    tail[0] = 0.0
    h = tail / np.sqrt(np.sum(tail**2)) * ROOM_TAIL_AMPLITUDE
    h[0] = direct
    return (h / np.sqrt(np.sum(h**2))).astype(np.float32)


def noisy(
    y: np.ndarray,
    snr_db: float,
    rng: np.random.Generator,
    beta: float = 1.0,
    rt60_s: float = 0.0,
    sr: int = audio.SAMPLE_RATE,
) -> np.ndarray:
    """``y`` in a room of reverberation time ``rt60_s`` (0: none) with coloured noise of colour
    ``beta`` added at ``snr_db`` against the speech's level (:func:`speech_level` of the clean
    speech), the same length; scaled down if the mix would clip."""
    y = np.asarray(y, dtype=np.float32)
    level = speech_level(y, sr)
    if rt60_s > 0:
        from scipy.signal import fftconvolve

        y = fftconvolve(y, room_response(rt60_s, sr, rng))[: len(y)].astype(np.float32)
        wet = speech_level(y, sr)
        if wet > 0:
            y *= level / wet
    out = y + coloured_noise(len(y), beta, rng) * level * 10.0 ** (-snr_db / 20.0)
    peak = float(np.max(np.abs(out))) if out.size else 0.0
    return (out / peak * 0.99 if peak > 0.99 else out).astype(np.float32)


def noise_bank(n_items: int, seconds: float, rng: np.random.Generator, beta_range=(0.0, 2.0)) -> np.ndarray:
    """(n_items, frames, 27) log-mel spectra (:func:`cgvu.speech.audio.log_mel`) of unit-RMS
    coloured noise, colours evenly over ``beta_range``, each ``seconds`` long at 20 fps."""
    if n_items < 1 or seconds <= 0:
        raise ValueError(f"noise_bank needs n_items >= 1 and seconds > 0, got {n_items}, {seconds}")
    n = int(seconds * audio.SAMPLE_RATE)
    betas = np.linspace(beta_range[0], beta_range[1], n_items)
    return np.stack([audio.log_mel(coloured_noise(n, b, rng)) for b in betas]).astype(np.float32)
