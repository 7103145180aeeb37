"""cgvu.speech.audio: any common speech file loads as mono float32 at 16 kHz; log-mel frames follow the
n_frames = n_samples * 20 // sr rule; silent, empty and missing audio fail loudly."""

from __future__ import annotations

import subprocess
import warnings

import numpy as np
import pytest
import soundfile as sf

from cgvu import timeline
from cgvu.speech import audio

DURATION_S = 1.3  # seconds of test tone


def tone(sr: int, duration_s: float = DURATION_S, freq: float = 440.0, amp: float = 0.5) -> np.ndarray:
    t = np.arange(int(round(sr * duration_s))) / sr
    return (amp * np.sin(2 * np.pi * freq * t)).astype(np.float32)


def check_loaded(y: np.ndarray, duration_s: float, tol_s: float):
    assert y.dtype == np.float32 and y.ndim == 1
    assert abs(len(y) / audio.SAMPLE_RATE - duration_s) <= tol_s, len(y) / audio.SAMPLE_RATE
    rms = np.sqrt(np.mean(y[3200:-3200] ** 2))  # away from codec edge effects
    assert abs(rms - 0.5 / np.sqrt(2)) < 0.03, rms  # the 0.5-amplitude tone, mixed and scaled right


@pytest.mark.parametrize("sr", [8000, 22050, 44100, 48000])
@pytest.mark.parametrize("subtype", ["PCM_16", "PCM_24", "FLOAT"])
def test_wav_rates_and_widths(tmp_path, sr, subtype):
    path = tmp_path / f"a_{sr}_{subtype}.wav"
    sf.write(path, tone(sr), sr, subtype=subtype)
    y = audio.load(path)
    check_loaded(y, DURATION_S, 1 / audio.SAMPLE_RATE)
    # the tone survives: amplitude 0.5 (resampling filters leave the 440 Hz tone alone)
    assert 0.45 < np.abs(y[2000:-2000]).max() < 0.55
    spectrum = np.abs(np.fft.rfft(y))
    assert abs(np.argmax(spectrum) * audio.SAMPLE_RATE / len(y) - 440) < 2


def test_stereo_is_mixed_to_mono(tmp_path):
    left, right = tone(16000), tone(16000, freq=300.0, amp=0.3)
    sf.write(tmp_path / "st.wav", np.stack([left, right], axis=1), 16000, subtype="FLOAT")
    y, rep = audio.load_speech(tmp_path / "st.wav")
    np.testing.assert_allclose(y, (left + right) / 2, atol=1e-7)  # the mean of the channels, no resampling
    assert rep.channels == 2 and rep.channel_used == "mix" and rep.notes == []


def test_speech_on_one_channel_is_taken_alone(tmp_path):
    """An interview file: speech on the right, a faint hiss on the left (30 dB down)."""
    speech = tone(16000)
    hiss = np.random.default_rng(0).normal(0, 0.011, speech.shape).astype(np.float32)
    sf.write(tmp_path / "st.wav", np.stack([hiss, speech], axis=1), 16000, subtype="FLOAT")
    y, rep = audio.load_speech(tmp_path / "st.wav")
    np.testing.assert_allclose(y, speech, atol=1e-7)  # not halved, no hiss
    assert rep.channel_used == "channel 2" and "channel 2 of 2" in rep.notes[0]


def test_a_quiet_recording_is_raised_to_the_training_level(tmp_path):
    sf.write(tmp_path / "q.wav", tone(16000, amp=0.01), 16000, subtype="FLOAT")  # -40 dBFS
    y, rep = audio.load_speech(tmp_path / "q.wav")
    assert rep.gain_db == pytest.approx(20 * np.log10(audio.TARGET_LEVEL / 0.01), abs=0.1)
    assert np.quantile(np.abs(y), 0.999) == pytest.approx(audio.TARGET_LEVEL, rel=1e-3)
    assert "quiet recording" in rep.notes[0] and "-40 dBFS" in rep.notes[0]
    # a normal level is left alone, byte for byte
    sf.write(tmp_path / "n.wav", tone(16000), 16000, subtype="FLOAT")
    y, rep = audio.load_speech(tmp_path / "n.wav")
    np.testing.assert_array_equal(y, tone(16000))
    assert rep.gain_db == 0 and rep.notes == []


def test_clipping_narrow_band_and_long_pauses_are_reported(tmp_path):
    clipped = np.clip(tone(8000, amp=2.0), -1, 1)  # a clipped 8 kHz (telephone) recording
    y8 = np.concatenate([clipped, np.zeros(8000 * 7, np.float32), clipped])  # with a 7 s pause
    sf.write(tmp_path / "tel.wav", y8, 8000, subtype="PCM_16")
    y, rep = audio.load_speech(tmp_path / "tel.wav")
    assert rep.file_sample_rate == 8000 and len(y) == len(y8) * 2
    assert rep.clipped_fraction > 0.05
    text = " | ".join(rep.notes)
    assert "clipped" in text and "narrow-band" in text and "4 kHz" in text and "long pauses" in text
    assert 6.5 < rep.longest_pause_s < 7.5
    assert audio.log_mel(y).shape[0] == timeline.n_frames(len(y), audio.SAMPLE_RATE)  # and it still gives features


@pytest.mark.slow
def test_ten_minutes_load_in_bounded_memory(tmp_path):
    """10 min of 44.1 kHz stereo: decoding and preparing it stays within a few copies of the result."""
    import tracemalloc

    sr, n = 44100, 44100 * 600
    t = np.arange(n, dtype=np.float32) / sr
    st = (0.3 * np.sin(2 * np.pi * 220 * t) * (np.sin(2 * np.pi * 0.5 * t) > 0))[:, None].repeat(2, 1)
    sf.write(tmp_path / "long.flac", st, sr)
    del st, t
    tracemalloc.start()
    y, rep = audio.load_speech(tmp_path / "long.flac")
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert rep.duration_s == pytest.approx(600) and len(y) == 600 * audio.SAMPLE_RATE
    decoded = n * 2 * 4  # the file as float32 stereo: 212 MB
    assert peak < 2.5 * decoded, peak / 1e6


def test_load_other_rate(tmp_path):
    sf.write(tmp_path / "a.wav", tone(16000), 16000)
    y = audio.load(tmp_path / "a.wav", sr=8000)
    assert len(y) == int(DURATION_S * 8000) and y.dtype == np.float32


@pytest.mark.parametrize("fmt, ext, tol_s", [("FLAC", "flac", 0), ("OGG", "ogg", 0), ("MP3", "mp3", 0.06)])
def test_soundfile_formats(tmp_path, fmt, ext, tol_s):
    assert fmt in sf.available_formats()  # libsndfile >= 1.1 writes MP3
    path = tmp_path / f"a.{ext}"
    sf.write(path, tone(44100), 44100, format=fmt)
    y = audio.load(path)
    check_loaded(y, DURATION_S, tol_s + 1 / audio.SAMPLE_RATE)


def test_m4a_via_ffmpeg(tmp_path):
    src = tmp_path / "src.wav"
    sf.write(src, tone(48000), 48000)
    m4a = tmp_path / "a.m4a"
    proc = subprocess.run(
        [audio.ffmpeg_exe(), "-v", "error", "-nostdin", "-y", "-i", str(src), "-c:a", "aac", "-b:a", "96k", str(m4a)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    with pytest.raises(sf.LibsndfileError):
        sf.info(m4a)  # libsndfile cannot read it: the ffmpeg path is what is under test
    y = audio.load(m4a)
    check_loaded(y, DURATION_S, 0.07)  # AAC pads to whole 1024-sample blocks


@pytest.mark.parametrize("n", [800, 801, 1599, 1600, 8000, 12345, 16000, 16001, 20799, 33333])
def test_log_mel_frame_count_16k(n):
    y = np.random.default_rng(n).standard_normal(n).astype(np.float32) * 0.1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # librosa warns that n_fft exceeds very short inputs
        mel = audio.log_mel(y)
    assert mel.shape == (n * 20 // 16000, 27) == (timeline.n_frames(n, audio.SAMPLE_RATE), audio.N_MELS)
    assert mel.dtype == np.float32 and np.isfinite(mel).all()


@pytest.mark.parametrize("sr, n", [(8000, 4321), (44100, 44100 + 1234), (48000, 96000), (48000, 2399)])
def test_log_mel_frame_count_other_rates(sr, n):
    y = np.random.default_rng(n).standard_normal(n).astype(np.float32) * 0.1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mel = audio.log_mel(y, sr)
    assert mel.shape == (n * 20 // sr, 27)


@pytest.mark.parametrize(
    "sr, n, kind", [(16000, 33333, "speech"), (16000, 1700, "noise"), (44100, 90000, "noise"), (8000, 24000, "tone")]
)
def test_log_mel_and_silence_split_are_librosas(sr, n, kind):
    """The numpy front end gives librosa's melspectrogram (float32 rounding apart) and exactly
    librosa's effects.split intervals, on speech-like, noisy, short and tonal input with pauses."""
    import librosa

    rng = np.random.default_rng(n)
    t = np.arange(n) / sr
    y = {
        "speech": np.sin(2 * np.pi * 180 * t) * (np.sin(2 * np.pi * 1.3 * t) > 0) + 0.01 * rng.standard_normal(n),
        "noise": rng.standard_normal(n) * 0.1,
        "tone": np.sin(2 * np.pi * 440 * t) * (t % 1.0 < 0.6),
    }[kind].astype(np.float32)
    hop = sr // 20
    n_fft = max(2048, 1 << (2 * hop - 1).bit_length())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # librosa warns that n_fft exceeds very short inputs
        ref = librosa.feature.melspectrogram(y=y, sr=sr, n_fft=n_fft, hop_length=hop, win_length=2 * hop, n_mels=27, fmax=8000)
    want = np.log(ref.T[: n * 20 // sr] + audio.LOG_EPS)
    np.testing.assert_allclose(audio.log_mel(y, sr), want, atol=2e-5, rtol=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # at 8 kHz the top bands are empty (fmax = Nyquist), as ours
        filters = librosa.filters.mel(sr=sr, n_fft=n_fft, n_mels=27, fmax=8000)
    np.testing.assert_allclose(audio.mel_filters(sr, n_fft), filters, atol=1e-8)
    split = librosa.effects.split(y, top_db=35, frame_length=1024, hop_length=256)
    assert np.array_equal(audio.voiced_intervals(y, sr), split / sr)


_LOG_MEL_HASH = """
import hashlib, numpy as np
from cgvu.speech import audio
y = (0.1 * np.random.default_rng(0).standard_normal(60 * audio.SAMPLE_RATE)).astype(np.float32)
print(hashlib.sha256(audio.log_mel(y).tobytes()).hexdigest())
"""


def test_log_mel_is_the_same_for_every_thread_count():
    # a BLAS product splits its sum over the threads: the features, and every pose after them,
    # changed with OMP_NUM_THREADS (1 vs 2 gave other gestures for the same seed)
    from tests.thread_counts import output_with_threads

    hashes = {output_with_threads(_LOG_MEL_HASH, n) for n in (1, 2, 3)}
    assert len(hashes) == 1, f"log-mel bits depend on the thread count: {hashes}"


def test_log_mel_rejects_bad_input():
    with pytest.raises(ValueError, match="multiple of 20"):
        audio.log_mel(np.ones(22050, np.float32), 22050)
    with pytest.raises(audio.AudioError, match="empty"):
        audio.log_mel(np.zeros(0, np.float32))
    with pytest.raises(ValueError, match="mono"):
        audio.log_mel(np.zeros((2, 16000), np.float32))


def test_log_mel_content_and_timing():
    """A 440 Hz tone from 1.0 s on: silence-level frames before frame 20, the tone after it, its energy
    in the band holding 440 Hz (and the output is (frames, bands), not transposed)."""
    import librosa

    y = np.zeros(32000, np.float32)
    y[16000:] = tone(16000, 1.0)
    mel = audio.log_mel(y)
    assert mel.shape == (40, 27)
    assert np.all(mel[:15] < np.log(1e-4)) and np.all(mel[25:].max(axis=1) > 0)
    centres = librosa.mel_frequencies(n_mels=audio.N_MELS + 2, fmax=audio.FMAX)[1:-1]
    assert np.argmax(mel[30]) == np.argmin(np.abs(centres - 440))
    # the onset is centred at frame 20 (t = 1.0 s): frame 20's window is half tone, half silence
    assert mel[18].max() < mel[20].max() < mel[22].max()


def test_duration():
    assert audio.duration_s(np.zeros(24000)) == 1.5


def test_silent_audio_raises(tmp_path):
    sf.write(tmp_path / "silent.wav", np.zeros(16000, np.float32), 16000)
    with pytest.raises(audio.AudioError, match="silent.wav.*silent"):
        audio.load(tmp_path / "silent.wav")
    sf.write(tmp_path / "quiet.wav", tone(16000, amp=1e-4), 16000, subtype="FLOAT")
    with pytest.raises(audio.AudioError, match="silent"):
        audio.load(tmp_path / "quiet.wav")
    with pytest.raises(audio.AudioError, match="non-finite"):
        audio.check_not_silent(np.array([0.5, np.nan], np.float32))


def test_empty_audio_raises(tmp_path):
    sf.write(tmp_path / "empty.wav", np.zeros(0, np.float32), 16000)
    with pytest.raises(audio.AudioError, match="empty.wav.*empty"):
        audio.load(tmp_path / "empty.wav")
    with pytest.raises(audio.AudioError, match="empty"):
        audio.check_not_silent(np.zeros(0, np.float32))


def test_missing_and_garbage_files(tmp_path):
    with pytest.raises(audio.AudioError, match="not found.*nope.wav"):
        audio.load(tmp_path / "nope.wav")
    (tmp_path / "junk.wav").write_bytes(b"RIFF this is not audio at all" * 10)
    with pytest.raises(audio.AudioError, match="junk.wav.*cannot decode"):
        audio.load(tmp_path / "junk.wav")


def test_write_wav_round_trip(tmp_path):
    y = tone(16000)
    out = audio.write_wav(tmp_path / "sub" / "w.wav", y)
    info = sf.info(out)
    assert info.samplerate == 16000 and info.subtype == "PCM_16" and info.frames == len(y)
    np.testing.assert_allclose(audio.load(out), y, atol=1 / 2**15)
    assert [p.name for p in out.parent.iterdir()] == ["w.wav"]


def test_voiced_intervals():
    y = np.zeros(48000, np.float32)
    y[16000:32000] = tone(16000, 1.0)
    iv = audio.voiced_intervals(y)
    assert iv.shape == (1, 2)
    np.testing.assert_allclose(iv[0], [1.0, 2.0], atol=0.05)


@pytest.mark.parametrize(
    "sr_in, sr_out, n",
    [(48000, 16000, 48000 * 3 + 7), (44100, 16000, 44100 * 2 + 1), (8000, 16000, 8000 * 2 + 3), (22050, 16000, 22050)],
)
def test_resample_is_librosas_soxr_hq_bit_for_bit(sr_in, sr_out, n):
    import librosa

    y = np.random.default_rng(sr_in).normal(0, 0.2, n).astype(np.float32)
    ours = audio.resample(y, sr_in, sr_out)
    theirs = librosa.resample(y, orig_sr=sr_in, target_sr=sr_out)
    assert ours.dtype == np.float32 and ours.shape == theirs.shape
    np.testing.assert_array_equal(ours, theirs)


def test_longest_pause():
    sr = audio.SAMPLE_RATE
    speech = tone(sr, 1.0)
    y = np.concatenate([speech, np.zeros(3 * sr, np.float32), speech, np.zeros(sr, np.float32), speech])
    assert audio.longest_pause_s(y) == pytest.approx(3.0, abs=0.1)
    assert audio.longest_pause_s(speech) == 0.0
