"""A tiny GENEA-layout corpus from real SeG takes with espeak-ng speech, for fast training tests.

Not the SeG builder (tests/test_corpus_seg.py covers that): a direct, minimal pairing so the model
and training tests depend only on the corpus layout.
"""

from __future__ import annotations

import json
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from cgvu import bvh
from cgvu.speech import audio, words

SENTENCES = [
    "I raise my hand high to show you how tall it was",
    "we have to stop right here and think again",
    "look over there at the small house on the hill",
    "everything went down and we lost it all",
    "come closer and let me tell you a secret",
    "this is the biggest fish I have ever seen",
    "no no no that is not what I said at all",
    "first we go left and then we turn around",
]


def _speech(sentence: str, n_samples: int, voice: str) -> np.ndarray:
    import librosa
    import soundfile as sf

    with tempfile.TemporaryDirectory() as tmp:
        wav = Path(tmp) / "s.wav"
        subprocess.run(["espeak-ng", "-v", voice, "-w", str(wav), sentence], check=True, capture_output=True)
        y, sr = sf.read(wav, dtype="float32")
    y = librosa.resample(y, orig_sr=sr, target_sr=audio.SAMPLE_RATE)
    pad = max(0, n_samples - len(y))
    return np.pad(y, (pad // 2, pad - pad // 2))[:n_samples]


def make_tiny_corpus(root: Path, seg_dir: Path, n_takes: int = 8) -> Path:
    """Recording_00k = SeG take k (60 fps) + a synthesized sentence with even word timings."""
    for d in ("Audio", "Motion", "Transcripts"):
        (root / d).mkdir(parents=True, exist_ok=True)
    takes = sorted((seg_dir / "bvh").glob("*.bvh"))[:: max(1, 544 // n_takes)][:n_takes]
    splits = {"train": [], "val": [], "test": []}
    for k, take in enumerate(takes):
        m = bvh.read(take)
        dur = m.n_frames * m.frame_time
        stem = f"Recording_{k + 1:03d}"
        sentence = SENTENCES[k % len(SENTENCES)]
        y = _speech(sentence, int(round(dur * audio.SAMPLE_RATE)), "en-us" if k % 2 else "en-gb")
        audio.write_wav(root / "Audio" / f"{stem}.wav", y)
        bvh.write(m, root / "Motion" / f"{stem}.bvh")
        ws = sentence.split()
        voiced = audio.voiced_intervals(y)
        a, b = (voiced[0, 0], voiced[-1, 1]) if len(voiced) else (0.0, dur)
        step = (b - a) / len(ws)
        words.write_genea_json(
            root / "Transcripts" / f"{stem}.json", [words.Word(w, a + i * step, a + (i + 1) * step) for i, w in enumerate(ws)]
        )
        split = "test" if k == n_takes - 1 else "val" if k == n_takes - 2 else "train"
        splits[split].append(stem)
    (root / "splits.json").write_text(json.dumps(splits))
    return root
