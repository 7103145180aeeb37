"""Models on real human speech, as a user brings it: the motion each makes, and how it compares with
what natural motion does while people speak.

    .venv/bin/python scripts/measure_real_speech.py [--checkpoint NAME=PATH ...] [--audio FILE ...]
        [--corpus CORPUS --split val --cache-dir CACHE] [--samples 3] [--seed 0] [--out real_speech.json]

The corpus's speech is synthesized; these are recordings of people (default: the four that ship
with the gradio package, gradio/media_assets/audio: two film excerpts, a speech, a microphone
recording; 18 s in all), each with its own room and noise floor. Words: Whisper's, once per
recording, the same for every model. Per model and recording: jerk and acceleration of the
hip-centric upper body (as ``python -m cgvu evaluate``), and the acceleration on voiced frames and
in pauses (``cgvu.speech.audio.voiced_intervals``), and how far the speech sits from the training
speech at the network's input (mean normalised log-mel, 0 = the training speech's mean).

With ``--corpus``, the natural motion of that split, measured the same way on its own speech,
is the reference: people move more while they speak than in pauses, so a model's acceleration
on continuous real speech is to be read against natural motion's on voiced frames, not against
its average over a recording with pauses.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from cgvu import paths
from cgvu.eval import metrics
from cgvu.speech import audio
from cgvu.timeline import FPS


def gradio_clips() -> list[Path]:
    import gradio

    folder = Path(gradio.__file__).parent / "media_assets" / "audio"
    names = ("cate_blanch.mp3", "cate_blanch_2.mp3", "heath_ledger.mp3", "recording1.wav")
    found = [folder / n for n in names if (folder / n).is_file()]
    if not found:
        raise SystemExit(f"no sample recordings in {folder}; pass --audio FILE ...")
    return found


def voiced_mask(y: np.ndarray, n_frames: int) -> np.ndarray:
    """(n_frames,) bool: frames (20 fps) inside a voiced interval of the 16 kHz speech ``y``."""
    t = (np.arange(n_frames) + 0.5) / FPS
    iv = audio.voiced_intervals(y, audio.SAMPLE_RATE)
    if len(iv) == 0:
        return np.zeros(n_frames, bool)
    return ((t[:, None] >= iv[None, :, 0]) & (t[:, None] < iv[None, :, 1])).any(1)


def motion_figures(pos: np.ndarray, voiced: np.ndarray) -> dict:
    """Jerk, acceleration (cm/s³, cm/s²) of upper-body positions (T, J, 3), and the acceleration's
    mean on voiced frames and in pauses (each second difference belongs to its middle frame)."""
    acc = np.linalg.norm(np.diff(pos, n=2, axis=0), axis=-1).mean(-1) * FPS**2  # (T-2,)
    mid = voiced[1:-1]
    return {
        "jerk": metrics.average_jerk(pos),
        "acceleration": metrics.average_acceleration(pos),
        "acceleration_voiced": float(acc[mid].mean()) if mid.any() else None,
        "acceleration_pauses": float(acc[~mid].mean()) if (~mid).any() else None,
        "voiced_fraction": float(mid.mean()),
    }


def pooled(rows: list[dict], weights: list[int]) -> dict:
    out = {}
    for k in rows[0]:
        vals = [(r[k], w) for r, w in zip(rows, weights) if r[k] is not None]
        out[k] = float(sum(v * w for v, w in vals) / sum(w for _, w in vals)) if vals else None
    return out


def natural_reference(corpus: Path, split: str, cache_dir: Path | None) -> dict:
    """The natural motion of ``split``, measured as the models' is, each recording on its own speech."""
    from cgvu.features import preprocess
    from cgvu.skeleton import forward_kinematics

    fs = preprocess(corpus, cache_dir=cache_dir, progress=False)
    rows, weights = [], []
    for s in fs.split(split):
        if s.phase != 0:
            continue
        root, rot = fs.codec.decode(s.pose)
        ub = metrics.upper_body_positions(forward_kinematics(fs.skeleton, root, rot), fs.skeleton.names)
        y = audio.load(corpus / "Audio" / f"{s.stem}.wav", audio.SAMPLE_RATE)
        rows.append(motion_figures(ub, voiced_mask(y, len(ub))))
        weights.append(len(ub))
    if not rows:
        raise SystemExit(f"{corpus}: no {split} recordings")
    return {"split": split, "recordings": len(rows), **pooled(rows, weights)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", nargs="*", default=None, help="NAME=PATH (default: the shipped default model)")
    ap.add_argument("--audio", nargs="*", type=Path, default=None, help="recordings (default: gradio's four)")
    ap.add_argument("--corpus", type=Path, default=None, help="a GENEA-layout corpus whose natural motion is the reference")
    ap.add_argument("--split", default="val")
    ap.add_argument("--cache-dir", type=Path, default=None, help="the corpus's feature cache (default CORPUS/.cgvu_cache)")
    ap.add_argument("--samples", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("real_speech.json"))
    a = ap.parse_args()
    from cgvu.pipeline import GenerationRequest, Pipeline

    models = dict(c.split("=", 1) for c in a.checkpoint) if a.checkpoint else {"default": str(paths.DEFAULT_CHECKPOINT)}
    clips = a.audio or gradio_clips()
    words: dict[Path, list] = {}
    report = {"clips": [str(c) for c in clips], "samples": a.samples, "seed": a.seed, "models": {}}
    for name, ck in models.items():
        pipe = Pipeline(ck, preload_aligner=False)
        rows, weights, levels = [], [], []
        for clip in clips:
            req = GenerationRequest(audio=clip, transcript=words.get(clip), samples=a.samples, seed=a.seed, check_text=False)
            res = pipe.generate(req)
            words.setdefault(clip, res.words)
            voiced = voiced_mask(res.speech, res.n_frames)
            mel, _ = pipe.speech_features(res.speech, [], res.n_frames)
            levels.append((float(mel[: res.n_frames].mean()), res.n_frames))
            for smp in res.samples:
                ub = metrics.upper_body_positions(smp.positions, res.model.skeleton.names)
                rows.append(motion_figures(ub, voiced))
                weights.append(res.n_frames)
        report["models"][name] = {
            "checkpoint": ck,
            "input_level": sum(v * n for v, n in levels) / sum(n for _, n in levels),
            **pooled(rows, weights),
        }
    if a.corpus:
        report["natural"] = natural_reference(a.corpus, a.split, a.cache_dir)
    a.out.write_text(json.dumps(report, indent=1))
    keys = ("jerk", "acceleration", "acceleration_voiced", "acceleration_pauses", "voiced_fraction")
    print("model".ljust(14), "input", *(k.rjust(20) for k in keys))
    table = dict(report["models"])
    if "natural" in report:
        table[f"natural {a.split}"] = report["natural"]
    for name, r in table.items():
        lvl = f"{r['input_level']:5.2f}" if "input_level" in r else "    -"
        cells = [f"{r[k]:20.{2 if k == 'voiced_fraction' else 1}f}" if r[k] is not None else "-".rjust(20) for k in keys]
        print(name.ljust(14), lvl, *cells)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
