"""Recordings as users bring them, through ``python -m cgvu generate`` (a fresh process each, as a
user runs it): what the model gets, the notes the user sees, wall time and peak resident memory.

    .venv/bin/python scripts/measure_recordings.py [--minutes 10] [--out recordings.json]

Each recording is built here from espeak-ng speech of SeG-style sentences: telephone band (8 kHz),
clipped, very quiet (-45 dBFS), long internal silences, stereo with speech on one channel, the
container formats MP3 / M4A / OGG / FLAC / WAV, and one of ``--minutes`` minutes (with its text).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import soundfile as sf

from cgvu.speech import audio
from cgvu.speech.tts import TEST_VOICE, synthesize

SENTENCES = [
    "Let me show you how big the fish was.",
    "It was this big, and it was really heavy.",
    "First we go to the left, then we turn around.",
    "No, no, I said that we should stop right here.",
    "Look over there at the small house on the hill.",
    "Come closer and let me tell you a secret.",
]


def speech(sentences, pause_s=0.4) -> tuple[np.ndarray, str]:
    parts = []
    for s in sentences:
        parts += [synthesize(s, TEST_VOICE), np.zeros(int(pause_s * audio.SAMPLE_RATE), np.float32)]
    return np.concatenate(parts), " ".join(sentences)


def ffmpeg(src: Path, dst: Path, *args):
    subprocess.run([audio.ffmpeg_exe(), "-v", "error", "-nostdin", "-y", "-i", str(src), *args, str(dst)], check=True)


def build(folder: Path, minutes: float) -> list[tuple[str, Path, str]]:
    import librosa

    y, text = speech(SENTENCES)
    sr = audio.SAMPLE_RATE
    out = []
    wav = folder / "plain.wav"
    sf.write(wav, y, sr)
    out.append(("WAV 16 kHz", wav, text))
    for ext, args in (
        ("mp3", ["-b:a", "64k"]),
        ("m4a", ["-c:a", "aac", "-b:a", "64k"]),
        ("ogg", ["-c:a", "libvorbis"]),
        ("flac", []),
    ):
        p = folder / f"speech.{ext}"
        ffmpeg(wav, p, "-ar", "44100", *args)
        out.append((ext.upper() + " 44.1 kHz", p, text))
    tel = folder / "telephone.wav"
    sf.write(tel, librosa.resample(y, orig_sr=sr, target_sr=8000), 8000, subtype="PCM_16")
    out.append(("telephone 8 kHz", tel, text))
    p = folder / "clipped.wav"
    sf.write(p, np.clip(y / np.abs(y).max() * 4.0, -1, 1), sr, subtype="PCM_16")
    out.append(("clipped (x4 into full scale)", p, text))
    p = folder / "quiet.wav"
    sf.write(p, y / np.abs(y).max() * 10 ** (-45 / 20), sr, subtype="PCM_16")
    out.append(("very quiet (-45 dBFS peak)", p, text))
    a, _ = speech(SENTENCES[:3])
    b, _ = speech(SENTENCES[3:])
    p = folder / "pauses.wav"
    sf.write(p, np.concatenate([a, np.zeros(12 * sr, np.float32), b]), sr)
    out.append(("a 12 s silence inside", p, text))
    p = folder / "stereo_one_channel.wav"
    hiss = np.random.default_rng(0).normal(0, 1e-3, y.shape).astype(np.float32)
    sf.write(p, np.stack([hiss, y], axis=1), sr)
    out.append(("stereo, speech on the right only", p, text))
    reps = int(np.ceil(minutes * 60 / (len(y) / sr)))
    long_y = np.tile(y, reps)[: int(minutes * 60 * sr)]
    p = folder / "long.flac"
    sf.write(p, long_y, sr)
    full_text = " ".join([text] * reps)
    # only the words inside the kept audio (the clip is the sentences repeated, cut to length)
    kept_s = len(long_y) / sr
    n_words_kept = int(len(full_text.split()) * kept_s / (reps * len(y) / sr))
    out.append((f"{minutes:g} minutes, FLAC, with its text", p, " ".join(full_text.split()[:n_words_kept])))
    return out


def run(label: str, path: Path, text: str, out: Path) -> dict:
    cmd = [
        "/usr/bin/time",
        "-v",
        sys.executable,
        "-m",
        "cgvu",
        "generate",
        str(path),
        "--text",
        text,
        "--samples",
        "4",
        "--out",
        str(out),
    ]
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr)
    row = {
        "recording": label,
        "rc": proc.returncode,
        "wall_s": round(wall, 1),
        "peak_rss_mb": round(int(rss.group(1)) / 1024) if rss else None,
    }
    if proc.returncode == 0:
        res = json.loads((out / "result.json").read_text())
        row.update(
            words_source=res["words_source"],
            words_note=res["words_note"],
            audio_notes=res["audio"]["notes"],
            channel=res["audio"]["channel_used"],
            gain_db=res["audio"]["gain_db"],
            duration_s=res["duration_s"],
            timings_s=res["timings_s"],
        )
    else:
        row["error"] = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ""
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for k, (label, path, text) in enumerate(build(tmp, a.minutes)):
            row = run(label, path, text, tmp / f"out{k}")
            rows.append(row)
            print(json.dumps(row), flush=True)
    if a.out:
        a.out.write_text(json.dumps(rows, indent=2))
    print(markdown(rows))
    return 0


def markdown(rows: list[dict]) -> str:
    """The README's table."""
    out = ["| recording | result | what the model gets (notes) | wall | peak memory |", "|---|---|---|---|---|"]
    for r in rows:
        if r["rc"] != 0:
            out.append(f"| {r['recording']} | error: {r.get('error', '')} | | {r['wall_s']} s | {r['peak_rss_mb']} MB |")
            continue
        notes = "; ".join(r["audio_notes"]) or "as it is"
        out.append(
            f"| {r['recording']} | {r['duration_s']:.0f} s, words {r['words_source']} | {notes} | "
            f"{r['wall_s']} s | {r['peak_rss_mb']} MB |"
        )
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
