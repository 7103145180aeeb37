"""Speech audio: loading any common format, and the paper's 27-band log-mel features at 20 fps.

Frame-count rule (so mel frames and motion frames line up exactly for any duration):
a clip of ``n`` samples at ``sr`` Hz has ``n_frames = n * FPS // sr`` frames (whole 50 ms frames;
a trailing partial frame is dropped). Frame ``i`` stands for time ``i / FPS`` seconds: its mel window
is centred there (librosa ``center=True``), exactly like motion frame ``i`` of a 20 fps BVH.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import soundfile as sf

FPS = 20  # paper sec. 3.1: all features at 20 fps
SAMPLE_RATE = 16000  # internal rate: speech content is below 8 kHz (fmax), 16 kHz keeps hop = 800
N_MELS = 27  # paper sec. 3.1
N_FFT = 2048  # StyleGestures front-end (matches the paper's description)
FMAX = 8000
LOG_EPS = 1e-6  # added before the log so digital silence stays finite

SILENCE_PEAK = 1e-3  # a clip whose peak |amplitude| is below this (-60 dBFS) counts as silent


class AudioError(ValueError):
    """Audio that cannot be used; the message names the file and what is wrong."""


def _decode_with_ffmpeg(path: Path) -> tuple[np.ndarray, int]:
    import imageio_ffmpeg

    exe = imageio_ffmpeg.get_ffmpeg_exe()
    with tempfile.TemporaryDirectory() as tmp:
        wav = Path(tmp) / "decoded.wav"
        proc = subprocess.run(
            [exe, "-v", "error", "-nostdin", "-i", str(path), "-ac", "1", "-ar", str(SAMPLE_RATE), str(wav)],
            capture_output=True, text=True,
        )
        if proc.returncode != 0 or not wav.exists():
            raise AudioError(f"{path}: cannot decode audio ({proc.stderr.strip()[:300] or 'ffmpeg failed'})")
        y, sr = sf.read(wav, dtype="float32", always_2d=True)
    return y, sr


def load(path: str | os.PathLike, sr: int = SAMPLE_RATE) -> np.ndarray:
    """Read a speech file (WAV of any rate/width/channels, FLAC, OGG, MP3, M4A/AAC, ...) as mono
    float32 at ``sr`` Hz. Raises AudioError for unreadable, empty or silent audio."""
    path = Path(path)
    if not path.is_file():
        raise AudioError(f"audio file not found: {path}")
    try:
        y, file_sr = sf.read(path, dtype="float32", always_2d=True)
    except (sf.SoundFileError, RuntimeError):  # libsndfile cannot read it (e.g. m4a): ffmpeg tries,
        y, file_sr = _decode_with_ffmpeg(path)    # and reports its own error
    if y.shape[0] == 0:
        raise AudioError(f"{path}: the audio is empty (0 samples)")
    y = y.mean(axis=1)
    if file_sr != sr:
        import librosa

        y = librosa.resample(y, orig_sr=file_sr, target_sr=sr).astype(np.float32)
    check_not_silent(y, str(path))
    return y


def check_not_silent(y: np.ndarray, source: str = "audio") -> None:
    if y.size == 0:
        raise AudioError(f"{source}: the audio is empty")
    if not np.isfinite(y).all():
        raise AudioError(f"{source}: the audio holds non-finite samples")
    peak = float(np.abs(y).max())
    if peak < SILENCE_PEAK:
        raise AudioError(
            f"{source}: the audio is silent (peak {20 * np.log10(peak + 1e-12):.0f} dBFS); "
            "give a recording with speech in it"
        )


def n_frames(n_samples: int, sr: int = SAMPLE_RATE) -> int:
    """Number of 20 fps frames of a clip (the rule in the module docstring)."""
    return n_samples * FPS // sr


def log_mel(y: np.ndarray, sr: int = SAMPLE_RATE) -> np.ndarray:
    """(n_samples,) -> (n_frames, 27) float32 log-mel spectrogram at 20 fps.

    Raises AudioError for empty input; a clip shorter than one frame (50 ms) gives (0, 27)."""
    import librosa

    if sr % FPS:
        raise ValueError(f"sample rate {sr} must be a multiple of {FPS}")
    y = np.asarray(y, dtype=np.float32)
    if y.ndim != 1:
        raise ValueError(f"log_mel expects mono samples (n_samples,), got shape {y.shape}")
    if y.size == 0:
        raise AudioError("log_mel: the audio is empty (0 samples)")
    hop = sr // FPS
    win = 2 * hop  # 100 ms window
    n_fft = max(N_FFT, 1 << (win - 1).bit_length())  # N_FFT at 16 kHz; a power of 2 >= win above ~20 kHz
    mel = librosa.feature.melspectrogram(
        y=y, sr=sr, n_fft=n_fft, hop_length=hop, win_length=win,
        n_mels=N_MELS, fmax=FMAX,
    )  # (27, 1 + n // hop)
    return np.log(mel.T[: n_frames(len(y), sr)] + LOG_EPS).astype(np.float32)


def duration_s(y: np.ndarray, sr: int = SAMPLE_RATE) -> float:
    return len(y) / sr


def voiced_intervals(y: np.ndarray, sr: int = SAMPLE_RATE, top_db: float = 35.0) -> np.ndarray:
    """(N, 2) start/end seconds of non-silent stretches (librosa.effects.split)."""
    import librosa

    iv = librosa.effects.split(np.asarray(y, dtype=np.float32), top_db=top_db, frame_length=1024, hop_length=256)
    return iv.astype(np.float64) / sr


def write_wav(path: str | os.PathLike, y: np.ndarray, sr: int = SAMPLE_RATE) -> Path:
    """Write 16-bit PCM WAV atomically."""
    from cgvu.io import atomic_path

    with atomic_path(path) as tmp:
        sf.write(tmp, np.asarray(y, dtype=np.float32), sr, subtype="PCM_16", format="WAV")
    return Path(path)


def ffmpeg_exe() -> str:
    import imageio_ffmpeg

    return imageio_ffmpeg.get_ffmpeg_exe() or shutil.which("ffmpeg")
