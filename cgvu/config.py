"""Configuration: frozen dataclasses, one per concern. Every default cites the paper (Pang et al.,
GENEA 2020) or says why it was chosen where the paper is silent. ``--set key=value`` on the CLI
overrides any field by name (``model.hidden=256``, ``train.epochs=10``)."""
from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict, dataclass, field, fields


@dataclass(frozen=True)
class ModelConfig:
    # Windows (paper: "future audio + future words + past poses"; lengths not given; decision):
    past_frames: int = 10  # P: previous poses fed back, 0.5 s at 20 fps
    future_frames: int = 20  # F: audio/word frames t .. t+F-1, 1 s lookahead (gestures lead speech)
    hidden: int = 384  # width of every FC layer (paper silent; decision: fits a 2-core CPU budget)
    n_modules: int = 5  # SRRFC modules (paper sec. 3.2)
    n_states: int = 5  # K learnable states per module (paper sec. 3.2)
    state_init: float = 0.5  # states ~ U[-0.5, 0.5] (paper sec. 3.2)
    activation: str = "sine"  # "sine" (SIREN, paper) | "relu" (ablation, paper Fig. 4)
    use_states: bool = True  # ablation: SRRFC states on | off
    residual: bool = True  # ablation: residual connections on | off
    omega_0: float = 30.0  # SIREN frequency (Sitzmann et al. 2020, sec. 3.2)
    audio_dim: int = 27
    word_dim: int = 32
    pose_dim: int = 0  # set from the data (3 + 6 J)
    # Discriminator: 3 sine FC layers on a flattened stack of consecutive poses (paper sec. 3.4)
    disc_frames: int = 10  # poses per stack (0.5 s; paper silent)
    disc_hidden: int = 256


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 150  # the paper trains 500 epochs on Trinity; the shipped model is trained shorter
    batch_size: int = 64  # windows per step
    rollout: int = 20  # frames per window, predicted autoregressively (anti-drift; decision)
    lr_g: float = 5e-5  # paper sec. 4.1
    lr_d: float = 1e-5  # paper sec. 4.1
    weight_decay: float = 1e-4  # paper sec. 4.1 (AdamW, on weights and states)
    lambda_entropy: float = 0.01  # paper eq. 10
    lambda_gan: float = 0.01  # paper eq. 10
    use_gan: bool = True  # ablation: discriminator on | off
    temp_start: float = 3.0  # Gumbel temperature (paper sec. 4.1)
    temp_end: float = 0.5
    temp_decay_fraction: float = 0.6  # reach temp_end after this fraction of the epochs (decision)
    past_noise_std: float = 0.05  # Gaussian noise on fed-back poses, normalised units (anti-drift)
    sched_sampling_max: float = 0.5  # probability of feeding back the model's own pose (anti-drift)
    sched_sampling_warmup: float = 0.3  # fraction of epochs over which that probability ramps up
    steps_per_epoch: int = 0  # 0: one pass over the training frames (frames / (batch * rollout))
    val_windows: int = 128  # validation windows (fixed, teacher-forced rollout loss)
    seed: int = 0
    device: str = "auto"  # "auto" (CUDA if available) | "cpu" | "cuda"
    checkpoint_every: int = 1  # epochs


@dataclass(frozen=True)
class Config:
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict:
        return asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "Config":
        return cls(model=_build(ModelConfig, d.get("model", {})), train=_build(TrainConfig, d.get("train", {})))

    def with_overrides(self, pairs: list[str]) -> "Config":
        """Apply ``section.key=value`` strings (values parsed as JSON, else as plain strings)."""
        d = self.to_dict()
        for pair in pairs:
            if "=" not in pair:
                raise ValueError(f"--set takes key=value, got {pair!r}")
            key, value = pair.split("=", 1)
            section, _, name = key.partition(".")
            if not name:
                section, name = _section_of(key), key
            if section not in d or name not in d[section]:
                raise ValueError(f"unknown setting {key!r}; known: " + ", ".join(
                    f"{s}.{n}" for s in d for n in d[s]))
            d[section][name] = _parse(value, type(d[section][name]), key)
        return Config.from_dict(d)


def _section_of(name: str) -> str:
    hits = [s.name for s in fields(Config) if name in {f.name for f in fields(s.default_factory)}]
    if len(hits) != 1:
        raise ValueError(f"setting {name!r} is {'ambiguous' if hits else 'unknown'}; write section.{name}")
    return hits[0]


def _parse(value: str, typ: type, key: str):
    if typ is bool:
        if value.lower() in ("1", "true", "yes", "on"):
            return True
        if value.lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"{key} takes true/false, got {value!r}")
    try:
        return typ(json.loads(value)) if typ is not str else value
    except (ValueError, TypeError):
        raise ValueError(f"{key} takes a {typ.__name__}, got {value!r}") from None


def _build(cls, d: dict):
    known = {f.name for f in fields(cls)}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"unknown {cls.__name__} field(s): {sorted(unknown)}")
    return cls(**d)


def replace(cfg, **kw):
    return dataclasses.replace(cfg, **kw)
