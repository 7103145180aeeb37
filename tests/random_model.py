"""A tiny *random* model for the fast test tier: the conftest's golden 4-joint skeleton, a generator
of width 16 with PyTorch's seeded default initialisation, unit normalisation and a random word PCA,
saved as a real checkpoint (cgvu.checkpoint), so the whole pipeline runs on it in milliseconds
without any data folder or training."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from cgvu import bvh, checkpoint
from cgvu.config import Config
from cgvu.features import FeatureSettings, Normalizer
from cgvu.model import Generator
from cgvu.representation import PoseCodec, pose_dim
from cgvu.speech import audio
from cgvu.speech.text import PCA_DIMS, WordPCA
from tests.conftest import GOLDEN_BVH

BERT_DIM = 384  # the bundled word model's hidden size


def sine_speech(seconds: float = 3.0, sr: int = audio.SAMPLE_RATE, seed: int = 0) -> np.ndarray:
    """Speech-like test audio: a 150 Hz buzz with harmonics, syllable-rate (4 Hz) loudness and a
    little noise; float32 mono."""
    t = np.arange(int(seconds * sr)) / sr
    buzz = sum(np.sin(2 * np.pi * 150 * k * t) / k for k in range(1, 6))
    env = 0.5 + 0.5 * np.sin(2 * np.pi * 4 * t) ** 2
    noise = np.random.default_rng(seed).normal(0, 0.01, t.shape)
    return (0.2 * env * buzz + noise).astype(np.float32)


def random_checkpoint(path: Path, seed: int = 0, hidden: int = 16, reads_past: bool = True, **model_overrides) -> Path:
    """A checkpoint of random weights on the golden skeleton; ``reads_past=False``: its past-pose
    weights zeroed, as a model trained with ``train.past_dropout`` = 1 (the shipped default)."""
    tmp = Path(path).with_suffix(".bvh")
    tmp.write_text(GOLDEN_BVH)
    sk = bvh.read(tmp).skeleton
    D = pose_dim(sk)
    overrides = [f"model.hidden={hidden}", "model.disc_hidden=16", f"model.pose_dim={D}"]
    overrides += [f"model.{k}={v}" for k, v in model_overrides.items()]
    cfg = Config().with_overrides(overrides)
    torch.manual_seed(seed)
    G = Generator(cfg.model)
    if not reads_past:
        with torch.no_grad():
            G.forget_past()
    rng = np.random.default_rng(seed)
    norm = Normalizer(
        mel_mean=np.full(audio.N_MELS, -5.0, np.float32),
        mel_std=np.full(audio.N_MELS, 3.0, np.float32),
        pose_mean=np.zeros(D, np.float32),
        pose_std=np.ones(D, np.float32),
        mel_speech_mean=np.full(audio.N_MELS, -4.0, np.float32),
    )
    pca = WordPCA(mean=np.zeros(BERT_DIM, np.float32), components=rng.normal(0, 0.05, (PCA_DIMS, BERT_DIM)).astype(np.float32))
    codec = PoseCodec(sk, np.array([0.0, 90.0, 0.0]))
    start = codec.encode(np.array([[0.0, 90.0, 0.0]]), np.eye(3)[None, None].repeat(sk.n_joints, 1))[0]
    payload = checkpoint.model_payload(
        G, cfg, FeatureSettings(), sk, codec, norm, pca, start, {"corpus": "none (random weights, for tests)"}
    )
    return checkpoint.save(payload, path)
