"""Speech audio: loading any common format, and the paper's 27-band log-mel features at 20 fps.

Recordings as they come (``load_speech``; decisions, each reported in ``AudioReport.notes``):
* several channels: their mean, unless one channel is much quieter than the loudest (RMS more
  than 20 dB lower: speech on one channel of a stereo interview file), then the loudest alone;
* quiet speech (99.9th percentile of |y| below ``QUIET_LEVEL``, 20 dB under our training corpus'
  0.5) is raised to that level (at most +40 dB, never past full scale): the log-mel features are
  level dependent, and a quiet file would otherwise look like near-silence to the model;
* clipping (more than 0.1 % of samples at full scale), narrow-band recordings (telephone, 8 kHz:
  nothing above 4 kHz reaches the upper mel bands) and long pauses are used as they are, with a note.

Frames follow ``cgvu.timeline`` (so mel frames and motion frames line up exactly for any duration):
a clip of ``n`` samples has ``n * FPS // sr`` frames, and the mel window of frame ``i`` is centred on
its time ``i / FPS`` (librosa ``center=True``), exactly like motion frame ``i`` of a 20 fps BVH.
"""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import soundfile as sf

from cgvu.errors import UserError
from cgvu.timeline import FPS, n_frames

SAMPLE_RATE = 16000  # internal rate: speech content is below 8 kHz (fmax), 16 kHz keeps hop = 800
N_MELS = 27  # paper sec. 3.1
N_FFT = 2048  # StyleGestures front-end (matches the paper's description)
FMAX = 8000
LOG_EPS = 1e-6  # added before the log so digital silence stays finite

SILENCE_PEAK = 1e-3  # a clip whose peak |amplitude| is below this (-60 dBFS) counts as silent
QUIET_LEVEL = 0.05  # 99.9th percentile of |y| below this is raised to TARGET_LEVEL (module docstring)
TARGET_LEVEL = 0.5  # the training corpus' 99.9th percentile (SeG speech: 0.53-0.55)
MAX_GAIN_DB = 40.0
SINGLE_CHANNEL_DB = 20.0  # a channel this much quieter than the loudest is left out of the mix
CLIP_LEVEL = 0.999
CLIP_FRACTION = 1e-3
NARROW_BAND_SR = 16000  # files below this rate miss part of the 0-8 kHz mel range
LONG_PAUSE_S = 5.0


class AudioError(UserError, ValueError):
    """Audio that cannot be used; the message names the file and what is wrong."""


def _decode_with_ffmpeg(path: Path) -> tuple[np.ndarray, int]:
    import imageio_ffmpeg

    exe = imageio_ffmpeg.get_ffmpeg_exe()
    with tempfile.TemporaryDirectory() as tmp:
        wav = Path(tmp) / "decoded.wav"
        proc = subprocess.run(
            # the file's own channels and rate (load_speech picks the channel and reports the rate)
            [exe, "-v", "error", "-nostdin", "-i", str(path), "-c:a", "pcm_f32le", str(wav)],
            capture_output=True,
            text=True,
        )
        if proc.returncode != 0 or not wav.exists():
            raise AudioError(f"{path}: cannot decode audio ({proc.stderr.strip()[:300] or 'ffmpeg failed'})")
        y, sr = sf.read(wav, dtype="float32", always_2d=True)
    return y, sr


@dataclass
class AudioReport:
    """What was done to a recording before the model hears it (see the module docstring)."""

    file_sample_rate: int
    channels: int
    duration_s: float
    channel_used: str = "mix"  # "mix", "only channel" or "channel k" (1-based)
    gain_db: float = 0.0
    peak_dbfs: float = 0.0
    clipped_fraction: float = 0.0
    longest_pause_s: float = 0.0
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        """The report as a JSON-able dict, floats rounded to 4 decimals."""
        d = asdict(self)
        return {k: round(v, 4) if isinstance(v, float) else v for k, v in d.items()}


def _read(path: Path) -> tuple[np.ndarray, int]:
    if not path.is_file():
        raise AudioError(f"audio file not found: {path}")
    try:
        y, file_sr = sf.read(path, dtype="float32", always_2d=True)
    except (sf.SoundFileError, RuntimeError):  # libsndfile cannot read it (e.g. m4a): ffmpeg tries,
        y, file_sr = _decode_with_ffmpeg(path)  # and reports its own error
    if y.shape[0] == 0:
        raise AudioError(f"{path}: the audio is empty (0 samples)")
    return y, file_sr


def _dbfs(x: float) -> float:
    return float(20 * np.log10(max(x, 1e-12)))


def load_speech(path: str | os.PathLike, sr: int = SAMPLE_RATE) -> tuple[np.ndarray, AudioReport]:
    """Read a speech file (WAV of any rate/width/channels, FLAC, OGG, MP3, M4A/AAC, ...) as mono
    float32 at ``sr`` Hz, prepared as the module docstring says, with a report of what was done.
    Raises AudioError for unreadable, empty or silent audio."""
    path = Path(path)
    y2, file_sr = _read(path)
    return prepare_speech(y2, file_sr, sr, source=str(path))


def prepare_speech(y: np.ndarray, file_sr: int, sr: int = SAMPLE_RATE, source: str = "audio") -> tuple[np.ndarray, AudioReport]:
    """Speech samples (n,) or (n, channels) at ``file_sr`` Hz -> mono float32 at ``sr`` Hz, prepared
    as the module docstring says (channel choice, resampling, quiet gain), with its report: what
    ``load_speech`` does after decoding a file, for speech already in memory."""
    y2 = np.asarray(y, dtype=np.float32)
    if y2.ndim == 1:
        y2 = y2[:, None]
    if y2.ndim != 2 or y2.shape[0] == 0:
        raise AudioError(f"{source}: expected samples as (n,) or (n, channels) with n > 0, got shape {np.shape(y)}")
    if not np.isfinite(y2).all():
        raise AudioError(f"{source}: the samples hold NaN or infinite values")
    file_sr = int(file_sr)
    if file_sr <= 0:
        raise AudioError(f"{source}: the sample rate must be a positive number of samples per second, got {file_sr}")
    n_ch = y2.shape[1]
    rep = AudioReport(int(file_sr), int(n_ch), y2.shape[0] / file_sr, "only channel" if n_ch == 1 else "mix")
    # clipping in the file's own samples (mixing and resampling would hide flat tops)
    rep.clipped_fraction = float(np.count_nonzero(np.abs(y2) >= CLIP_LEVEL)) / y2.size
    if n_ch > 1:
        rms = np.sqrt(np.einsum("ij,ij->j", y2, y2) / len(y2))  # (C,), without a squared copy of the file
        loud = int(np.argmax(rms))
        quiet = rms < rms[loud] * 10 ** (-SINGLE_CHANNEL_DB / 20)
        if quiet.any() and rms[loud] > 0:
            y = np.ascontiguousarray(y2[:, loud])
            rep.channel_used = f"channel {loud + 1}"
            rep.notes.append(
                f"speech on channel {loud + 1} of {n_ch} only (the others are over "
                f"{SINGLE_CHANNEL_DB:.0f} dB quieter): using that channel"
            )
        else:
            y = y2.mean(axis=1)
    else:
        y = y2[:, 0]
    del y2
    if file_sr != sr:
        y = resample(y, file_sr, sr)
    check_not_silent(y, source)
    a = np.abs(y)
    peak = float(a.max())
    rep.peak_dbfs = _dbfs(peak)
    if rep.clipped_fraction > CLIP_FRACTION:
        rep.notes.append(
            f"clipped: {rep.clipped_fraction:.1%} of the samples are at full scale; the model hears the distorted speech as it is"
        )
    level = float(np.quantile(a, 0.999))
    if level < QUIET_LEVEL:
        gain = min(TARGET_LEVEL / max(level, 1e-9), CLIP_LEVEL / peak, 10 ** (MAX_GAIN_DB / 20))
        if _dbfs(gain) >= 1.0:
            y = (y * gain).astype(np.float32)
            rep.gain_db = _dbfs(gain)
            rep.notes.append(
                f"quiet recording (peak {rep.peak_dbfs:.0f} dBFS): raised by {rep.gain_db:.0f} dB "
                "to the level the model was trained on"
            )
        else:  # a few loud peaks (clicks) leave no headroom: used as it is
            rep.notes.append(
                f"quiet speech (99.9 % of it below {_dbfs(level):.0f} dBFS) with loud peaks: "
                "not raised; the model hears it quieter than its training speech"
            )
    if file_sr < NARROW_BAND_SR:
        rep.notes.append(
            f"narrow-band recording ({file_sr / 1000:g} kHz, e.g. telephone): nothing above "
            f"{file_sr / 2000:g} kHz, so the upper mel bands are empty and the model hears muffled speech"
        )
    rep.longest_pause_s = longest_pause_s(y, sr)
    if rep.longest_pause_s > LONG_PAUSE_S:
        rep.notes.append(
            f"long pauses (the longest {rep.longest_pause_s:.0f} s): the model gets silence there and the gestures come to rest"
        )
    return y, rep


def resample(y: np.ndarray, orig_sr: int, target_sr: int) -> np.ndarray:
    """(n,) float32 at ``orig_sr`` -> ``ceil(n * target_sr / orig_sr)`` samples at ``target_sr``:
    soxr "HQ", exactly what ``librosa.resample`` (its default soxr_hq, fix=True) gives, without
    importing librosa (~1-2 s at start-up)."""
    import soxr

    y = np.asarray(y, dtype=np.float32)
    n_out = int(np.ceil(y.shape[-1] * float(target_sr) / orig_sr))
    out = soxr.resample(y, orig_sr, target_sr, quality="HQ")
    if len(out) >= n_out:
        return np.ascontiguousarray(out[:n_out])
    return np.pad(out, (0, n_out - len(out)))


def longest_pause_s(y: np.ndarray, sr: int = SAMPLE_RATE, top_db: float = 35.0) -> float:
    """The longest stretch (s) whose 64 ms RMS stays ``top_db`` below the loudest, start and end
    included: the "long pauses" note of ``load_speech`` (numpy, frame hop 16 ms; the word-timing
    estimate uses ``voiced_intervals``)."""
    hop, win = 256 * sr // 16000, 1024 * sr // 16000
    if len(y) < win:
        return 0.0
    n = 1 + (len(y) - win) // hop
    c = np.concatenate([[0.0], np.cumsum(np.square(np.asarray(y, dtype=np.float64)))])  # O(n) memory
    starts = np.arange(n) * hop
    rms = np.sqrt(np.maximum(c[starts + win] - c[starts], 0.0) / win)
    quiet = rms <= rms.max() * 10 ** (-top_db / 20)
    if not quiet.any():
        return 0.0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], quiet.astype(np.int8), [0]])))
    runs = edges[1::2] - edges[::2]  # lengths of the quiet runs, in frames
    return float(runs.max() * hop / sr)


def load(path: str | os.PathLike, sr: int = SAMPLE_RATE) -> np.ndarray:
    """``load_speech`` without its report: mono float32 at ``sr`` Hz."""
    return load_speech(path, sr)[0]


def check_not_silent(y: np.ndarray, source: str = "audio") -> None:
    """Raise AudioError if the samples ``y`` are empty, non-finite or silent (peak below -60 dBFS)."""
    if y.size == 0:
        raise AudioError(f"{source}: the audio is empty")
    if not np.isfinite(y).all():
        raise AudioError(f"{source}: the audio holds non-finite samples")
    peak = float(np.abs(y).max())
    if peak < SILENCE_PEAK:
        raise AudioError(
            f"{source}: the audio is silent (peak {20 * np.log10(peak + 1e-12):.0f} dBFS); give a recording with speech in it"
        )


# The log-mel front end and the silence split are written out in numpy (librosa's own algorithms,
# checked against librosa in tests/speech/test_audio.py): importing librosa's feature and effects
# modules costs 1.5-2 s of a cold command (scipy.signal, scikit-learn, numba), more than the work.


@functools.lru_cache(maxsize=8)
def mel_filters(sr: int, n_fft: int, n_mels: int = N_MELS, fmax: float = FMAX) -> np.ndarray:
    """(n_mels, n_fft // 2 + 1) float32 triangular filters on the Slaney mel scale with Slaney area
    normalisation: ``librosa.filters.mel(sr=sr, n_fft=n_fft, n_mels=n_mels, fmax=fmax)``."""
    f_sp, min_log_hz = 200.0 / 3, 1000.0
    min_log_mel, logstep = min_log_hz / f_sp, np.log(6.4) / 27.0

    def hz_to_mel(f):
        return f / f_sp if f < min_log_hz else min_log_mel + np.log(f / min_log_hz) / logstep

    mels = np.linspace(hz_to_mel(0.0), hz_to_mel(float(fmax)), n_mels + 2)
    mel_f = np.where(mels >= min_log_mel, min_log_hz * np.exp(logstep * (mels - min_log_mel)), f_sp * mels)
    fft_f = np.fft.rfftfreq(n_fft, 1.0 / sr)
    fdiff = np.diff(mel_f)
    ramps = np.subtract.outer(mel_f, fft_f)
    lower = -ramps[:-2] / fdiff[:-1, None]
    upper = ramps[2:] / fdiff[1:, None]
    weights = np.maximum(0.0, np.minimum(lower, upper))
    weights *= (2.0 / (mel_f[2 : n_mels + 2] - mel_f[:n_mels]))[:, None]
    return weights.astype(np.float32)


def _frames(y: np.ndarray, frame_length: int, hop: int) -> np.ndarray:
    """(n,) -> (1 + (n + 2 (frame_length // 2) - frame_length) // hop, frame_length): centred frames,
    zero padded at both ends (librosa ``center=True, pad_mode="constant"``); a view, no copy."""
    pad = frame_length // 2
    yp = np.pad(y, (pad, pad))
    return np.lib.stride_tricks.sliding_window_view(yp, frame_length)[::hop]


def log_mel(y: np.ndarray, sr: int = SAMPLE_RATE) -> np.ndarray:
    """(n_samples,) -> (n_frames, 27) float32 log-mel spectrogram at 20 fps.

    Power spectrum of a periodic Hann window of 2 hops (100 ms) centred in ``n_fft`` points, mel
    filters of :func:`mel_filters`, natural log after adding ``LOG_EPS``: what
    ``librosa.feature.melspectrogram`` gives (float rounding apart). Raises AudioError for empty
    input; a clip shorter than one frame (50 ms) gives (0, 27)."""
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
    n_out = n_frames(len(y), sr)
    window = np.zeros(n_fft)
    lead = (n_fft - win) // 2
    window[lead : lead + win] = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(win) / win)  # periodic Hann
    frames = _frames(y, n_fft, hop)[:n_out]
    # as librosa: the FFT in float64, the spectrum stored as complex64, its power in float32
    spec = np.fft.rfft(frames * window, axis=1).astype(np.complex64)  # (n_out, n_fft // 2 + 1)
    power = np.abs(spec) ** 2
    # einsum's own loop, not BLAS: a BLAS matrix product splits the sum over the cores, so the
    # features (and every pose after them) changed in the last bits with the machine's thread count
    # (OMP_NUM_THREADS 1 vs 2 gave other gestures for the same seed). 8 ms for a minute of speech.
    mel = np.einsum("tf,mf->tm", power, mel_filters(sr, n_fft), optimize=False)  # (n_out, 27)
    return np.log(mel + LOG_EPS).astype(np.float32)


def duration_s(y: np.ndarray, sr: int = SAMPLE_RATE) -> float:
    """Length of samples ``y`` at rate ``sr`` (Hz), in seconds."""
    return len(y) / sr


def voiced_intervals(y: np.ndarray, sr: int = SAMPLE_RATE, top_db: float = 35.0) -> np.ndarray:
    """(N, 2) start/end seconds of non-silent stretches: frames of 1024 samples every 256 whose RMS
    is within ``top_db`` of the loudest frame's (``librosa.effects.split`` with those settings)."""
    frame_length, hop = 1024, 256
    y = np.asarray(y, dtype=np.float32)
    if y.size == 0:
        return np.zeros((0, 2))
    power = np.mean(np.square(_frames(y, frame_length, hop), dtype=np.float32), axis=1)
    db = 10.0 * np.log10(np.maximum(1e-10, power)) - 10.0 * np.log10(max(1e-10, float(power.max())))
    loud = db > -top_db
    edges = np.flatnonzero(np.diff(loud.astype(int))) + 1
    if loud[0]:
        edges = np.concatenate([[0], edges])
    if loud[-1]:
        edges = np.concatenate([edges, [len(loud)]])
    edges = np.minimum(edges * hop, len(y)).reshape(-1, 2)
    return edges.astype(np.float64) / sr


def write_wav(path: str | os.PathLike, y: np.ndarray, sr: int = SAMPLE_RATE) -> Path:
    """Write 16-bit PCM WAV atomically."""
    from cgvu.io import atomic_path

    with atomic_path(path) as tmp:
        sf.write(tmp, np.asarray(y, dtype=np.float32), sr, subtype="PCM_16", format="WAV")
    return Path(path)


def ffmpeg_exe() -> str:
    """Path of an ffmpeg executable: imageio-ffmpeg's bundled one, else the one on PATH."""
    import imageio_ffmpeg

    return imageio_ffmpeg.get_ffmpeg_exe() or shutil.which("ffmpeg")
