"""Configuration: frozen dataclasses, one per concern. Every default cites the paper (Pang et al.,
GENEA 2020) or says why it was chosen where the paper is silent. ``--set key=value`` on the CLI
overrides any field by name (``model.hidden=256``, ``train.epochs=10``)."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields

SMOOTHING_MODES = ("alternate", "every_frame", "none")  # ModelConfig.smoothing (cgvu.pipeline.smooth)
MEL_NORM_MODES = ("corpus", "recording")  # ModelConfig.mel_norm (cgvu.features.Normalizer.speech_mel)
TEMPERATURE_RANGE = (0.05, 10.0)  # sampling temperatures a request or a model file may ask for
MAX_SEED = 2**31 - 1  # seeds a generation request may give (each sample k draws from seed * 1009 + k)
MAX_SMOOTHING_WEIGHT = 1 / 3  # eq. 11's kernel (a, 1 - 2a, a) keeps its centre weight >= a
# ModelConfig fields that only sampling reads (training never does): a model file's may be changed
# without retraining (scripts/model_variant.py, scripts/ship_models.py, scripts/measure_switches.sh)
SAMPLING_ONLY_FIELDS = ("smoothing", "smoothing_weight", "smoothing_passes", "sample_temperature", "noise_blend")


@dataclass(frozen=True)
class ModelConfig:
    """The defaults are the paper's configuration (``preset("paper")``); where the paper is silent
    the comment says what we chose and why."""

    # Windows (paper: "future audio + future words + past poses"; lengths not given; decision):
    past_frames: int = 10  # P: previous poses fed back, 0.5 s at 20 fps
    future_frames: int = 20  # F: audio/word frames t .. t+F-1, 1 s lookahead (gestures lead speech)
    word_context: int = 0  # C: word frames t-C .. t-1 seen as well (0: future words only, as printed)
    # Not in the paper: each word frame also carries its phrase's mean word vector (a phrase ends at
    # a pause of >= 0.5 s, and one over 13 s is split; cgvu.speech.text.phrase_ids), so the sentence
    # is known on every frame
    phrase_features: bool = False
    # Not in the paper: "recording" moves each recording's mean speech spectrum onto the training
    # voices' before the normalisation (cgvu.features.Normalizer.speech_mel), for voices unheard in
    # training; "corpus": one set of statistics for all speech (the paper's features)
    mel_norm: str = "corpus"
    hidden: int = 256  # width of every FC layer (paper silent; decision: fits a 2-core CPU budget)
    n_modules: int = 5  # SRRFC modules (paper sec. 3.2)
    n_states: int = 5  # K learnable states per module (paper sec. 3.2)
    state_init: float = 0.5  # states ~ U[-0.5, 0.5] (paper sec. 3.2)
    activation: str = "sine"  # "sine" (eq. 2) | "relu" (Fig. 4 ablation)
    use_states: bool = True  # Fig. 4 ablation: off gives the plain FC stack
    residual: bool = True  # eq. 6 with x_i; off: phi(s_new) (sec. 4.2 "without residual")
    omega_0: float = 1.0  # sin(omega_0 (W x + b)); eq. 2 is sin(W x + b): 1 (SIREN uses 30)
    sine_init: str = "torch"  # "torch": PyTorch default init (sec. 4.1) | "siren" (Sitzmann et al.)
    srrfc_form: str = "paper"  # "paper": eqs. 3-6 | "outer": cgvu 0.1's x + sin(u + s_new) (old checkpoints)
    noise_hold: int = 1  # frames each Gumbel draw is held; 1: a fresh draw every frame (eq. 4)
    # Sampling only: the first noise_blend frames of each held draw fade from the previous draw to
    # it (raised cosine on the Gumbel perturbations) instead of switching in one frame, where the
    # motion's jerk peaked (cgvu.model.persistent_noise). 0: the switch in one frame; at most
    # noise_hold - 1 frames are used (cgvu.model.effective_noise_blend).
    noise_blend: int = 0
    smoothing: str = "alternate"  # eq. 11 on frames t = 2, 4, 6, ... | "every_frame" | "none"
    # eq. 11's neighbour weight a in the kernel (a, 1 - 2a, a): 0.25 is the printed (0.5, 1, 0.5)
    # normalised to sum 1 (the paper's); a lower one on every frame is a lighter low-pass (a switch)
    smoothing_weight: float = 0.25
    # Not in the paper (sampling only): eq. 11's average applied this many times in a row, a wider
    # low-pass (two passes of (a, 1 - 2a, a) are one 5-tap kernel); 1: once, as printed
    smoothing_passes: int = 1
    temperature_mode: str = "gumbel"  # sampling: "gumbel" (eq. 4) | "categorical" (cgvu.model.selection_args)
    # The sampling temperature when none is asked for: 0 means the training's end temperature
    # (train.temp_end, 0.5: the paper samples as it ends training); another value is a switch
    sample_temperature: float = 0.0
    audio_dim: int = 27
    word_dim: int = 32
    pose_dim: int = 0  # set from the data (3 + 6 J)
    # Discriminator: 3 sine FC layers on a flattened stack of consecutive poses (paper sec. 3.4)
    disc_frames: int = 10  # poses per stack (0.5 s; paper silent)
    disc_hidden: int = 256

    @property
    def word_width(self) -> int:
        """Numbers per word frame: the word's vector, and its phrase's with ``phrase_features``."""
        return self.word_dim * (2 if self.phrase_features else 1)


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 500  # paper sec. 4.1
    batch_size: int = 64  # windows per step (paper silent)
    rollout: int = 10  # frames per window (= the discriminator's stack; paper silent)
    lr_g: float = 5e-5  # paper sec. 4.1
    lr_d: float = 1e-5  # paper sec. 4.1
    weight_decay: float = 1e-4  # paper sec. 4.1 (AdamW, on weights and states)
    lambda_entropy: float = 0.01  # paper eq. 9
    entropy: str = "per_alpha"  # eq. 9: mean entropy of each alpha | "marginal": of the batch-mean alpha
    lambda_gan: float = 0.01  # paper eq. 9
    use_gan: bool = True  # ablation: discriminator on | off
    temp_start: float = 3.0  # T(e) = max(temp_end, temp_start exp(-temp_rate e)) (paper sec. 4.1;
    temp_end: float = 0.5  # the printed "+" in the exponent is a typo: it would raise T)
    temp_rate: float = 0.1  # per epoch (paper sec. 4.1): T reaches 0.5 after 18 epochs
    # Exposure bias: the paper describes plain teacher forcing (every fed-back pose is the true one)
    past_noise_std: float = 0.0  # Gaussian noise on fed-back poses, normalised units (anti-drift)
    sched_sampling_max: float = 0.0  # probability of feeding back the model's own pose (anti-drift)
    sched_sampling_warmup: float = 0.3  # fraction of epochs over which that probability ramps up
    # 0: the window is rolled out frame by frame (exact; the gradient flows through the fed-back
    # poses); n >= 1: parallel scheduled sampling (Duckworth et al. 2019), n batched passes without
    # gradient, then one with it (cgvu.model.Generator.parallel_sampled): faster, an approximation
    sched_sampling_passes: int = 0
    past_dropout: float = 0.0  # probability that a frame sees no past poses (Gesticulator's remedy)
    lambda_velocity: float = 0.0  # weight of an MSE on frame-to-frame differences (smoothness)
    # weight of an MSE on second differences (frame-to-frame changes of velocity), against the true
    # ones: aimed at the high-frequency energy of the model's motion (its jerk). Not in the paper.
    lambda_acceleration: float = 0.0
    # Not in the paper (speed only, a switch): AdamW's fused kernel, one pass over every parameter
    # instead of small operations per parameter and step (2 threads: the default's step 130 ->
    # 122 ms). The same update, rounded differently, so weights trained with and without it differ
    # in the last bits and then, training being chaotic, as two runs do. Off in every configuration:
    # the shipped default was trained without it (a run with it scored lower on validation)
    fused_optimizer: bool = False
    # Not in the paper (a switch): the model file holds an exponential moving average of the
    # generator's weights and states over the steps (Polyak averaging, as GAN generators commonly
    # ship), decay d per step with the usual warm-up min(d, (1 + n) / (10 + n)); training itself
    # runs on the raw weights. 0: off, the model file is the last step's weights (the paper's).
    # The warm-up reaches 0.999 only after 8,991 steps: the default's 50 epochs are 3,050 steps
    # (61 an epoch), so there d is never reached and the file holds the warm-up's average, in which
    # step k of N weighs about (k / N)^8 (mostly the last fifth of the steps). Measured (session
    # 18): 0.9995 gave the same scores as 0.999 to every digit
    ema_decay: float = 0.0
    # Not in the paper (speed, a switch): the training step's forward and backward products run in
    # bfloat16 under torch.autocast (on CPUs with AMX or AVX-512-BF16 matrix units; elsewhere torch
    # emulates it, slower, and training warns); weights, optimiser, losses and validation stay
    # float32. Another rounding: the losses of a seed differ from float32's by bfloat16's precision
    bf16: bool = False
    # Not in the paper (speech augmentation, switches): every training window's speech features
    # (the normalised log-mel bands, not the words) get a random offset per band, held over the
    # window (audio_offset_std: a voice's timbre and loudness move whole bands), and independent
    # noise per frame and band (audio_noise_std), both in units of the corpus's band deviation.
    # Aimed at voices the model never heard and at motion that follows every syllable. 0: off
    audio_offset_std: float = 0.0
    audio_noise_std: float = 0.0
    # Not in the paper (recording conditions, a switch): the fraction of training windows heard as
    # a user records speech, in a room (reverberation time uniform in 0-room_rt60_max s) over a
    # noise floor (coloured noise, 1 / f**beta with beta in 0-2, at a signal-to-noise ratio uniform
    # in room_snr_db_min-room_snr_db_max dB), made on the log-mel itself (cgvu.speech.noise; power
    # domain). The synthesized training speech has digital silence in every pause and no room; on
    # speech with a noise floor and a room (scripts/noisy_corpus.py) the default without it lost
    # more than half its semantic accuracy (validation top-1 0.54 -> 0.21). 0: off
    audio_room: float = 0.0
    room_snr_db_min: float = 5.0
    room_snr_db_max: float = 40.0
    room_rt60_max: float = 0.8
    steps_per_epoch: int = 0  # 0: one pass over the training frames (frames / (batch * rollout))
    val_windows: int = 128  # validation windows (fixed; free-running rollout of ``rollout`` frames)
    seed: int = 0
    device: str = "auto"  # "auto" (CUDA if available) | "cpu" | "cuda"
    checkpoint_every: int = 1  # epochs

    @property
    def drops_all_past(self) -> bool:
        """Every frame's past poses are dropped (``past_dropout`` >= 1): the model never sees them,
        and the trainer zeroes its weights on them (cgvu.train.Trainer)."""
        return self.past_dropout >= 1.0


@dataclass(frozen=True)
class Config:
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def sampling_temperature(self) -> float:
        """The temperature generation uses when none is given: ``model.sample_temperature``, or
        the training's end temperature when that is 0 (the paper's)."""
        return self.model.sample_temperature or self.train.temp_end

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "Config":
        """From ``to_dict``'s form: {"model": {...}, "train": {...}}, either section optional (its
        fields then default); an unknown section or field is an error, not silently ignored."""
        if not isinstance(d, dict):
            raise ValueError(f"a configuration is a JSON object like config.json's, got {type(d).__name__}")
        unknown = set(d) - {"model", "train"}
        if unknown:
            raise ValueError(f"unknown configuration section(s) {sorted(unknown)}; known: 'model', 'train'")
        for name in ("model", "train"):
            if not isinstance(d.get(name, {}), dict):
                raise ValueError(f"configuration section {name!r} must be a JSON object")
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
                raise ValueError(f"unknown setting {key!r}; known: " + ", ".join(f"{s}.{n}" for s in d for n in d[s]))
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


# Named configurations. "paper" is the paper as printed (the dataclass defaults); every way another
# configuration differs from it is one of the switches above, listed here and in the model card.
# The Fig. 4 ablations are the paper's configuration with its parts switched off.
PRESETS: dict[str, list[str]] = {
    "paper": [],
    "fc_relu": ["model.activation=relu", "model.use_states=false", "train.use_gan=false"],
    "fc_sine": ["model.use_states=false", "train.use_gan=false"],
    "sr_no_residual": ["model.residual=false", "train.use_gan=false"],
    "srrfc": ["train.use_gan=false"],
    "srrfc_gan": [],
    # The shipped default: the paper's network and losses, plus these
    # switches (each measured in the model card; chosen on the validation split): state
    # persistence, a temperature that controls variety, the batch-mean entropy, and anti-drift
    # training (20-frame windows rolled out with scheduled sampling that ramps to 0.5 over the first
    # 12 epochs, noise on the fed-back poses, past-pose dropout, a velocity loss), 2 s of past
    # words besides the upcoming ones (word_context 40: validation FGD30 22.0 -> 17.7 and 27.8 ->
    # 24.2 for training seeds 0 and 1; 20 and 80 frames were worse), and each word frame's phrase
    # vector with 80 epochs (validation, seeds 0 / 1: FGD30 17.7 / 24.2 -> 18.2 / 19.8, semantic
    # top-5 0.068 / 0.026 -> 0.145 / 0.077; 80 epochs without the phrase vectors: FGD30 26.3, and
    # the phrase vectors at 40 epochs: 19.1 / 21.6), and scheduled sampling in 2 parallel passes
    # instead of frame by frame (validation, seeds 0 / 1: FGD30 18.2 / 19.8 -> 11.6 / 18.3, FGD60
    # 25.7 / 28.5 -> 17.2 / 26.5, top-5 0.145 / 0.077 -> 0.145 / 0.094; 1.9x the training speed on
    # 2 threads), and at sampling time (session 10) a lighter eq. 11 on every frame (then kernel
    # (0.14, 0.72, 0.14) instead of (0.25, 0.5, 0.25) on every second frame; 0.18 since session 11,
    # below) with the sampling temperature 0.75
    # (validation, seeds 0 / 1 and the held-out-voice validation split: jerk / N 1.23 / 1.31 / 1.11
    # -> 1.11 / 1.20 / 1.03, acceleration / N 0.84 / 0.92 / 0.78 -> 0.85 / 0.93 / 0.80, FGD30
    # 12.0 / 18.3 / 12.3 -> 10.9 / 15.7 / 12.1), and each held draw faded in over 5 frames
    # (noise_blend: the jerk had peaked at 2.3x its mean on the frame of a new draw) with eq. 11's
    # weight 0.18: chosen on the validation split (training seeds 0 / 1 / 2 and the held-out voice)
    # as the kinematics closest to natural motion of the training split (66 recordings; the 3
    # validation recordings move more: jerk 1608 against 1230 cm/s^3), summed |log jerk / N| +
    # |log accel. / N| 1.72 -> 0.72, among the settings whose mean FGD30 did not rise (13.2 -> 13.0).
    # Session 14, by that rule: the sampling temperature 1.25 instead of 0.75 (validation, training
    # seeds 0 and 2, seed 2 with the EMA switch, each with the training voices and the held-out
    # voice: every one of the 6 runs moves more, towards the training split's natural motion,
    # summed |log jerk / N| + |log accel. / N| 1.35 -> 0.74 (1.5: 0.74 too, but FGD30 14.1); mean
    # FGD30 13.8 -> 13.2, FGD60 20.1 -> 20.0, label variety 0.80 -> 0.86; the held-out voice alone
    # FGD30 12.8 -> 13.9, the training voices 14.7 -> 12.5).
    # Session 16: a speech-driven default. That recipe (autoregressive, 80 epochs at the paper's
    # learning rate) expressed the sentence's gesture in 5 % of the validation segments (top-5 13 %;
    # 9 % on its own training speech), while a plain regressor from the same speech features fits it.
    # Validation, 30 epochs each, 3 samples (top-1 / top-5, FGD30): a 20x learning rate (lr_g 1e-3,
    # lr_d 2e-4) 0.15 / 0.30, 12.4; with it, past-pose dropout 0.5 0.13 / 0.28, noise 1.0 on the fed
    # back poses 0.16 / 0.26, a 60x rate 0.02 / 0.10; no past at all (past_dropout 1) 0.35 / 0.63,
    # 12.9, and past dropout 0.9 only 0.03 / 0.15 after 20 epochs (no past: 0.32 / 0.59): any past
    # lets the fed-back poses lead. So the default never sees past poses (its input layer's past
    # weights are zero, cgvu.train.Trainer), scheduled sampling and past noise are off (they have
    # nothing left to act on), and eq. 11 runs 3 times at a = 1/3 (one pass of a = 0.18 left jerk /
    # N at 2.7; the kinematics closest to the training split's natural motion among 2-4 passes). 30
    # epochs, not 50: 50 raised top-1 / top-5 to 0.47 / 0.70 but FGD30 to 17.1 (validation).
    # Session 17: the weights averaged over the steps (ema_decay 0.999) and speech augmentation
    # (each window's log-mel bands offset by N(0, 0.25) held over the window, N(0, 0.3) noise per
    # frame). Validation, training seeds 0 / 1, each on the training voices and the held-out voice
    # (3 samples): FGD30 13.7 / 14.4 / 12.4 / 12.7 -> 12.5 / 12.3 / 11.6 / 12.0 (mean 13.3 ->
    # 12.1; the average alone 12.7, noise 0.6 instead of 0.3 13.1 / 12.2 on seed 0), top-1 0.38 /
    # 0.39 / 0.34 / 0.39 -> 0.44 / 0.49 / 0.55 / 0.46, top-5 0.65 / 0.65 / 0.65 / 0.68 -> 0.71 /
    # 0.67 / 0.74 / 0.68; a larger GAN weight made it worse (0.1: FGD30 16.2, top-1 0.11; 0.3: 34.4),
    # no GAN too (14.9). By session 11's rule, eq. 11's normalised weights (0.25, 0.5, 0.25) 4
    # times rather than 1/3 3 times (summed |log jerk| + |log accel.| against the training split's
    # natural motion, the shipped weights, both voices: 0.51 against 0.55; 2 passes 1.25, 4 at 1/3
    # 0.74; FGD30 12.2-12.5 for all). Natural motion itself, other recordings' takes of the same
    # gestures, scores FGD30 8.5-16.3 against the 3 validation recordings (as many recordings), so
    # differences of one or two are within what the validation split can tell. With both switches,
    # 40 epochs rather than 30 (seeds 0 / 1, both voices): FGD30 12.5 / 12.3 / 11.6 / 12.0 -> 11.6 /
    # 11.3 / 10.8 / 10.6, top-1 0.44 / 0.49 / 0.55 / 0.46 -> 0.48 / 0.51 / 0.57 / 0.50, top-5 0.71 /
    # 0.67 / 0.74 / 0.68 -> 0.76 / 0.70 / 0.76 / 0.78, at the cost of variety (label variety 0.27 /
    # 0.29 / 0.16 / 0.15 -> 0.15 / 0.24 / 0.11 / 0.05); offsets 0.5 instead of 0.25 were worse
    # (FGD30 13.7 / 13.3). The sampling rule keeps 4 passes of (0.25, 0.5, 0.25) for the 40-epoch
    # weights (0.50; 3 at 1/3 0.54, 5 at 0.25 0.65, 3 at 0.25 1.16).
    # Session 18: 50 epochs rather than 40 (the 40-epoch runs resumed; the same validation runs):
    # FGD30 11.6 / 11.3 / 10.8 / 10.6 -> 11.6 / 11.2 / 10.4 / 10.2 (mean 11.05 -> 10.83), top-1
    # 0.48 / 0.51 / 0.57 / 0.50 -> 0.54 / 0.56 / 0.57 / 0.51, top-5 0.76 / 0.70 / 0.76 / 0.78 ->
    # 0.83 / 0.81 / 0.79 / 0.77, label variety 0.15 / 0.24 / 0.11 / 0.05 -> 0.15 / 0.12 / 0.13 /
    # 0.16 (mean 0.137 -> 0.139); 60 epochs: FGD30 mean 10.87, top-5 0.81, variety 0.100. The
    # sampling rule keeps 4 passes of (0.25, 0.5, 0.25) (0.50; 3 at 1/3 0.54, 5 at 0.25 0.65).
    # How far validation can tell: the seed-1 recipe trained again from scratch (its first epoch's
    # losses equal to the 9th digit, probably another thread count) scored 11.5 / 11.8, not 10.4 /
    # 10.2: two runs of one recipe differ by 1-2 in validation FGD30, as the recipes above do.
    # Sessions 20-21: speech as users record it. On a validation split recorded in a room over a
    # noise floor (scripts/noisy_corpus.py: SNR 10-21 dB, RT60 0.06-0.56 s) the session-18 default
    # lost more than half its semantics (top-1 0.54 / 0.56 -> 0.21 / 0.33, top-5 0.83 / 0.81 ->
    # 0.48 / 0.48; seed 1: 0.18 / 0.25). With a fifth of the training windows heard so
    # (train.audio_room=0.2; seeds 0 / 1, training voices / held-out voice): clean FGD30 11.5 / 11.1
    # -> 12.6 / 12.2 (seed 1: 11.5 / 11.8 -> 11.8 / 11.2), within what two runs of one recipe differ
    # by; clean top-1 0.54 / 0.56 -> 0.61 / 0.63 (seed 1: 0.58 / 0.55 -> 0.42 / 0.49), top-5 0.83 /
    # 0.81 -> 0.80 / 0.82 (seed 1: 0.77 / 0.74 -> 0.64 / 0.63); noisy top-1 -> 0.54 / 0.59 (seed 1:
    # 0.36 / 0.45). Half the windows (0.5): the same robustness, lower clean semantics (top-5 0.68 /
    # 0.68; seed 1 FGD30 14.1 / 13.6). The motion it makes is smoother (jerk 1216 -> 1013 cm/s³ at
    # 4 passes), so the sampling rule now takes 3 passes (0.249 against 0.290 for 4; the weights of
    # seed 0: jerk 1253 / 1267, accel. 85.6 / 87.6 cm/s² against the validation motion's 85.1 / 87.5).
    # The test split, once, after the choice: accel. / N 1.22 (the neural voice 1.22, session 18's
    # 1.27), top-1 0.46 (in a room 0.43, session 18's 0.33), FGD30 8.3 (session 18's 7.6).
    # Session 22: 60 epochs over four training seeds leave FGD30 where 50 put it (seeds 0, 2, 3, both
    # voices: 12.15 -> 12.16; seed 0's dip to 12.2 / 11.7 comes back at 70, seed 1 does not move),
    # top-1 +0.02 within its noise, pairwise diversity 0.70 -> 0.66 cm: 50 is kept
    # (scripts/findings_default.md).
    # Session 23: a tenth of the windows in a room (audio_room 0.1) instead of a fifth, four seeds,
    # both voices: FGD30 11.99 -> 12.29, room top-1 0.473 -> 0.426: 0.2 is kept.
    # Model card: every switch measured.
    "default": [
        "model.word_context=40",
        "model.phrase_features=true",
        "model.noise_hold=10",
        "model.temperature_mode=categorical",
        "train.entropy=marginal",
        "train.rollout=20",
        "train.past_dropout=1.0",
        "train.lr_g=1e-3",
        "train.lr_d=2e-4",
        "train.lambda_velocity=1.0",
        "train.epochs=50",
        "train.ema_decay=0.999",
        "train.audio_offset_std=0.25",
        "train.audio_noise_std=0.3",
        "train.audio_room=0.2",
        "model.smoothing=every_frame",
        "model.smoothing_weight=0.25",
        "model.smoothing_passes=3",
        "model.sample_temperature=1.25",
        "model.noise_blend=5",
    ],
    # The default until session 15: autoregressive (10 past poses fed back) with the anti-drift
    # training above, at the paper's learning rate. Test split (3 samples): jerk / N 1.01, accel. / N
    # 0.89, FGD30 7.7, semantic top-1 / top-5 0.040 / 0.114 (the speech-driven default: 10.7 and
    # 0.436 / 0.652). Kept for who wants motion led by its own past.
    "autoregressive": [
        "model.word_context=40",
        "model.phrase_features=true",
        "model.noise_hold=10",
        "model.temperature_mode=categorical",
        "train.entropy=marginal",
        "train.rollout=20",
        "train.sched_sampling_max=0.5",
        "train.past_noise_std=0.3",
        "train.past_dropout=0.1",
        "train.lambda_velocity=1.0",
        "train.epochs=80",
        "train.sched_sampling_warmup=0.15",  # the ramp still takes 12 epochs
        "train.sched_sampling_passes=2",
        "model.smoothing=every_frame",
        "model.smoothing_weight=0.18",
        "model.sample_temperature=1.25",
        "model.noise_blend=5",
    ],
}
# The paper's Fig. 4 conditions, in its order, each a configuration above: the one list that
# scripts/train_ablations.sh trains, scripts/ship_models.py ships and the notebook plots.
FIG4_LABELS = {
    "fc_relu": "FC-ReLU: plain FC stack, ReLU, no states, no GAN",
    "fc_sine": "FC-sine: plain FC stack, sine, no states, no GAN",
    "sr_no_residual": "SR without residual: x_i+1 = phi(s_new), no GAN",
    "srrfc": "SRRFC, no GAN",
    "srrfc_gan": "SRRFC + GAN (the paper's configuration)",
}
FIG4 = tuple(FIG4_LABELS)


def preset(name: str) -> Config:
    if name not in PRESETS:
        raise ValueError(f"unknown configuration {name!r}; known: {', '.join(PRESETS)}")
    return Config().with_overrides(PRESETS[name])


def migrate(d: dict, version: int) -> dict:
    """A config dict saved by checkpoint format ``version`` -> this code's fields.

    Version 1 (cgvu 0.1) had SIREN sine layers, the "outer" SRRFC reading, the batch-mean entropy,
    every-frame smoothing and a temperature that reached its end after a fraction of the epochs."""
    d = {"model": dict(d.get("model", {})), "train": dict(d.get("train", {}))}
    if version == 1:
        m, t = d["model"], d["train"]
        m.update(sine_init="siren", srrfc_form="outer", noise_hold=1, smoothing="every_frame", temperature_mode="gumbel")
        frac = t.pop("temp_decay_fraction", 0.6)
        t["temp_rate"] = math.log(t.get("temp_start", 3.0) / t.get("temp_end", 0.5)) / max(1e-9, frac * t.get("epochs", 1))
        t["entropy"] = "marginal"
    return d
