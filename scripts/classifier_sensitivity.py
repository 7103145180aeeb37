"""How the semantic accuracy reacts to motion that is right in shape but smaller or late, and how the
model's motion scores when enlarged or shifted: what the semantic target of issue 9 asks for.

Natural test segments are pulled toward the training mean pose (0.8 ... 0.3 of their size) and cut
earlier than the gesture (0.25 ... 1 s); the model's samples (3 per recording, seed 0, as
``python -m cgvu evaluate``) are enlarged from the mean pose and shifted. Prints top-1 / top-5 of
the evaluation's classifier for each.

Usage: .venv/bin/python scripts/classifier_sensitivity.py [WORK_DIR] [CHECKPOINT]
(WORK_DIR as in scripts/train_default.sh: it holds corpus_seg and the cache; CHECKPOINT: the
shipped default model)
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from cgvu import paths
from cgvu.corpus.genea import read_corpus
from cgvu.eval import evaluate as ev
from cgvu.eval.classifier import gesture_classifier
from cgvu.features import preprocess


def main(work: Path, ckpt: Path) -> None:
    corpus_dir, cache = work / "corpus_seg", work / "cache"
    corpus = read_corpus(corpus_dir)
    fs = preprocess(corpus_dir, cache_dir=cache, progress=False)
    recs, train = corpus.split("test"), corpus.split("train")
    nat = ev._natural_clips(fs, [r.stem for r in recs])
    train_nat = ev._natural_clips(fs, [r.stem for r in train])
    manifest = ev._read_manifest(corpus_dir)
    cuts, labels = ev.labelled_segments(manifest, [r.stem for r in train], train_nat)
    clf, _, _ = gesture_classifier(cuts, labels, cache)
    mean_pose = np.concatenate([train_nat[r.stem] for r in train]).mean(axis=0)

    def accuracy(draws, transform=lambda c: c, shift=0):
        """Top-1/top-5 over every draw, each segment cut ``shift`` frames later (the motion seen as
        that much early); segments that would start before the clip are left out."""
        segs, ys = [], []
        for draw in draws:
            for clip, r in zip(draw, recs):
                for a, b, lab in ev._segments_of(manifest, r.stem):
                    c = ev._cut(clip, a + shift, b + shift) if a + shift >= 0 else None
                    if c is not None:
                        segs.append(transform(c))
                        ys.append(lab)
        top1, top5 = ev.top_k_accuracy(clf, segs, ys)
        return f"top-1 {top1:.3f}, top-5 {top5:.3f} ({len(ys)} segments)"

    natural = [[nat[r.stem] for r in recs]]
    print("natural:", accuracy(natural))

    def scaled(s):
        return lambda c: mean_pose + s * (c - mean_pose)

    for s in (0.8, 0.6, 0.5, 0.3):
        print(f"natural, {s:g} of its size (toward the mean pose):", accuracy(natural, scaled(s)))
    for frames in (5, 10, 20):
        print(f"natural, {frames / 20:g} s early:", accuracy(natural, shift=frames))
    model = ev._model_condition("model", ckpt, recs, fs, 3, 0, False).draws
    print("model:", accuracy(model))
    for s in (1.25, 1.5, 2.0):
        print(f"model, enlarged {s:g}x from the mean pose:", accuracy(model, scaled(s)))
    for frames in (-10, -5, 5, 10):
        print(f"model, shifted {frames / 20:+g} s:", accuracy(model, shift=frames))


if __name__ == "__main__":
    work = Path(sys.argv[1]) if len(sys.argv) > 1 else Path.home() / "cgvu-work"
    main(work, Path(sys.argv[2]) if len(sys.argv) > 2 else paths.DEFAULT_CHECKPOINT)
