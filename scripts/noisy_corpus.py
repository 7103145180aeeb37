"""A copy of a GENEA-layout corpus whose speech in one split is recorded as users record it: in a
room, over a noise floor (``cgvu.speech.noise.noisy``), to choose models on speech unlike the clean
synthesized training speech. Everything else (motion, transcripts, other splits' speech) is linked,
not copied; the conditions drawn for each recording go to ``noise_report.json``.

    .venv/bin/python scripts/noisy_corpus.py SRC DST [--split val] [--seed 0]
        [--snr 10 30] [--rt60 0 0.6] [--beta 0 2]

Each recording draws its signal-to-noise ratio (dB), reverberation time (s) and noise colour
(1 / f**beta) uniformly from the ranges, from its own generator (seed, index): the same arguments
make the same files.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

from cgvu.speech import audio, noise


def build(src: Path, dst: Path, split: str, seed: int, snr, rt60, beta) -> dict:
    splits = json.loads((src / "splits.json").read_text())
    if split not in splits:
        raise SystemExit(f"{src}: no split {split!r} in splits.json (has {', '.join(splits)})")
    if dst.exists():
        raise SystemExit(f"{dst} exists; remove it or name another folder")
    dst.mkdir(parents=True)
    for f in src.iterdir():
        if f.is_file():
            shutil.copy2(f, dst / f.name)
    for d in ("Motion", "Transcripts"):
        (dst / d).symlink_to((src / d).resolve(), target_is_directory=True)
    (dst / "Audio").mkdir()
    chosen = set(splits[split])
    report = {"source": str(src), "split": split, "seed": seed, "snr_db": snr, "rt60_s": rt60, "beta": beta, "recordings": {}}
    for i, wav in enumerate(sorted((src / "Audio").glob("*.wav"))):
        if wav.stem not in chosen:
            (dst / "Audio" / wav.name).symlink_to(wav.resolve())
            continue
        rng = np.random.default_rng([seed, i])
        c = {"snr_db": float(rng.uniform(*snr)), "rt60_s": float(rng.uniform(*rt60)), "beta": float(rng.uniform(*beta))}
        y = audio.load(wav, audio.SAMPLE_RATE)
        audio.write_wav(dst / "Audio" / wav.name, noise.noisy(y, c["snr_db"], rng, c["beta"], c["rt60_s"]))
        report["recordings"][wav.stem] = {k: round(v, 3) for k, v in c.items()}
    (dst / "noise_report.json").write_text(json.dumps(report, indent=1))
    return report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("src", type=Path)
    ap.add_argument("dst", type=Path)
    ap.add_argument("--split", default="val")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--snr", type=float, nargs=2, default=(10.0, 30.0), metavar=("LO", "HI"))
    ap.add_argument("--rt60", type=float, nargs=2, default=(0.0, 0.6), metavar=("LO", "HI"))
    ap.add_argument("--beta", type=float, nargs=2, default=(0.0, 2.0), metavar=("LO", "HI"))
    a = ap.parse_args()
    r = build(a.src, a.dst, a.split, a.seed, a.snr, a.rt60, a.beta)
    print(json.dumps(r["recordings"], indent=1))


if __name__ == "__main__":
    main()
