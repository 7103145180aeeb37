"""Self-contained checkpoints: everything needed to generate, and nothing pickled.

A model file is a dict of tensors, numbers and JSON strings, loadable with
``torch.load(path, weights_only=True)``:
    format          "cgvu-model"
    format_version  FORMAT_VERSION
    config          JSON of cgvu.config.Config
    features        JSON of cgvu.features.FeatureSettings
    skeleton        JSON of the BVH skeleton (names, parents, offsets, channels, end sites)
    info            JSON: training data, epochs, losses, license ... (the model card's facts)
    generator       state dict (tensors)
    stats           mel_mean, mel_std, pose_mean, pose_std, mel_speech_mean (since mel_norm), root_mean,
                    start_pose (tensors)
    pca             mean (H,), components (32, H) (tensors)
A training checkpoint (for --resume) adds the discriminator, both optimisers, the RNG state and the
loss history.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from cgvu.bvh import Skeleton
from cgvu.config import Config, migrate
from cgvu.errors import UserError
from cgvu.features import FeatureSettings, Normalizer
from cgvu.io import atomic_path
from cgvu.model import Generator
from cgvu.representation import PoseCodec, pose_dim
from cgvu.speech.text import WordPCA

FORMAT = "cgvu-model"
FORMAT_VERSION = 2  # 2: the paper's SRRFC and sine layers; version 1 files load through config.migrate
READABLE_VERSIONS = (1, 2)


class CheckpointError(UserError, ValueError):
    """A checkpoint that cannot be used with this code or this input."""


@dataclass
class LoadedModel:
    """A loaded checkpoint: the generator and everything generation needs (config, features, skeleton, statistics, PCA)."""

    generator: Generator
    config: Config
    settings: FeatureSettings
    skeleton: Skeleton
    codec: PoseCodec
    norm: Normalizer
    pca: WordPCA
    start_pose: np.ndarray  # (D,) raw
    info: dict
    path: Path | None = None


def _t(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float32))


def model_payload(
    generator: Generator,
    config: Config,
    settings: FeatureSettings,
    skeleton: Skeleton,
    codec: PoseCodec,
    norm: Normalizer,
    pca: WordPCA,
    start_pose: np.ndarray,
    info: dict,
) -> dict:
    """The dict a model file holds (format, config, features, skeleton, info as JSON; weights and statistics as tensors)."""
    stats = {k: _t(v) for k, v in norm.to_arrays().items()}
    stats["root_mean"] = torch.as_tensor(np.asarray(codec.root_mean, dtype=np.float64))
    stats["start_pose"] = _t(start_pose)
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": config.to_json(),
        "features": json.dumps(settings.to_dict()),
        "skeleton": json.dumps(skeleton.signature()),
        "info": json.dumps(info),
        "generator": {k: v.detach().cpu().clone() for k, v in generator.state_dict().items()},
        "stats": stats,
        "pca": {"mean": _t(pca.mean), "components": _t(pca.components)},
    }


def save(payload: dict, path: str | os.PathLike) -> Path:
    """Atomic torch.save: a crash or a stop never leaves a broken checkpoint behind. Written through
    a file object, so that the zip's folder name is torch's fixed "archive", not the temporary
    file's random name: the same payload gives the same bytes (a re-shipped model whose weights did
    not change leaves its file as it was). The bytes reach the disk before the rename (fsync), so
    that after a power cut the checkpoint is the old one or the new one, never an empty file."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        torch.save(payload, f)
        f.flush()
        os.fsync(f.fileno())
    return Path(path)


def read_payload(path: str | os.PathLike) -> dict:
    """A checkpoint file's dict, loaded on the CPU without pickles; raises CheckpointError for a missing, foreign or
    unreadable file or a format version this code does not read."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises UnpicklingError / RuntimeError for foreign or broken files
        raise CheckpointError(f"{path}: not a loadable cgvu checkpoint ({type(e).__name__}: {str(e)[:200]})") from None
    if not isinstance(payload, dict) or payload.get("format") not in (FORMAT, "cgvu-train"):
        raise CheckpointError(f"{path}: not a cgvu checkpoint (no 'format': '{FORMAT}' entry)")
    if payload.get("format_version") not in READABLE_VERSIONS:
        raise CheckpointError(
            f"{path}: checkpoint format version {payload.get('format_version')}, "
            f"this code reads version {FORMAT_VERSION}; retrain or use a matching cgvu"
        )
    return payload


def config_of(payload: dict) -> Config:
    """The payload's Config, in this code's fields (older format versions are migrated)."""
    return Config.from_dict(migrate(json.loads(payload["config"]), int(payload["format_version"])))


def load(path: str | os.PathLike) -> LoadedModel:
    """Load a model file (or the model inside a training checkpoint) for generation."""
    payload = read_payload(path)
    try:
        config = config_of(payload)
        settings = FeatureSettings.from_dict(json.loads(payload["features"]))
        skeleton = Skeleton.from_signature(json.loads(payload["skeleton"]))
        stats = payload["stats"]
        gen = Generator(config.model)
        gen.load_state_dict(payload["generator"])
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{path}: checkpoint does not match this code ({type(e).__name__}: {str(e)[:300]})") from None
    if config.model.pose_dim != pose_dim(skeleton):
        raise CheckpointError(f"{path}: pose size {config.model.pose_dim} does not fit its {skeleton.n_joints}-joint skeleton")
    gen.eval()
    norm = Normalizer.from_arrays({k: v.numpy() for k, v in stats.items() if k not in ("root_mean", "start_pose")})
    if config.model.mel_norm == "recording" and norm.mel_speech_mean is None:
        raise CheckpointError(f"{path}: model.mel_norm='recording' but the file has no training speech mean (mel_speech_mean)")
    codec = PoseCodec(skeleton, stats["root_mean"].numpy().astype(np.float64))
    pca = WordPCA(payload["pca"]["mean"].numpy(), payload["pca"]["components"].numpy())
    return LoadedModel(
        gen, config, settings, skeleton, codec, norm, pca, stats["start_pose"].numpy(), json.loads(payload["info"]), Path(path)
    )
