"""Configuration: frozen dataclasses, one per concern. Every default cites the paper (Pang et al.,
GENEA 2020) or says why it was chosen where the paper is silent. ``--set key=value`` on the CLI
overrides any field by name (``model.hidden=256``, ``train.epochs=10``)."""

from __future__ import annotations

import json
import math
import numbers
from dataclasses import asdict, dataclass, field, fields

from cgvu.errors import ConfigError

# The choices of the string fields, and the limits of a request: each defined here once.
SMOOTHING_MODES = ("alternate", "every_frame", "none")  # ModelConfig.smoothing (cgvu.pipeline.smooth)
MEL_NORM_MODES = ("corpus", "recording")  # ModelConfig.mel_norm (cgvu.features.Normalizer.speech_mel)
ACTIVATIONS = ("sine", "relu")  # ModelConfig.activation (cgvu.layers.make_layer)
SINE_INITS = ("torch", "siren")  # ModelConfig.sine_init (cgvu.layers.SineLayer)
SRRFC_FORMS = ("paper", "outer")  # ModelConfig.srrfc_form (cgvu.layers.SRRFC)
TEMPERATURE_MODES = ("gumbel", "categorical")  # ModelConfig.temperature_mode (cgvu.model.selection_args)
ENTROPY_KINDS = ("per_alpha", "marginal")  # TrainConfig.entropy (cgvu.train)
VARIETY_GRADS = ("all", "closest")  # TrainConfig.variety_grad (cgvu.train.Trainer.step)
MAX_STATE_SPREAD = 4.0  # ModelConfig.state_spread's bound (at 3 a variety-trained model's jerk was 2x natural)
DEVICES = ("auto", "cpu", "cuda")  # TrainConfig.device
TEMPERATURE_RANGE = (0.05, 10.0)  # sampling temperatures a request or a model file may ask for
MAX_SEED = 2**31 - 1  # seeds a generation request may give (each sample k draws from seed * 1009 + k)
MAX_SAMPLES = 8  # samples one generation request may ask for (the app shows as many views)
MAX_OUTPUT_FPS = 240  # the highest BVH frame rate a request may ask for (resampled by slerp from 20)
MAX_SMOOTHING_WEIGHT = 1 / 3  # eq. 11's kernel (a, 1 - 2a, a) keeps its centre weight >= a
# ModelConfig fields that only sampling reads (training never does): a model file's may be changed
# without retraining (scripts/model_variant.py, scripts/ship_models.py, scripts/measure_switches.sh)
SAMPLING_ONLY_FIELDS = ("smoothing", "smoothing_weight", "smoothing_passes", "sample_temperature", "noise_blend", "state_spread")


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
    # Not in the paper (a switch): each module takes one state, alpha the one-hot argmax of the
    # perturbed scores (a categorical draw) instead of their softmax (eq. 4). Training runs the
    # straight-through estimator (Jang et al. 2017: the one-hot forward, the Gumbel-softmax's
    # gradient backward), sampling the draw itself. Why try it: with soft alphas every draw is a
    # blend of the states, nearer their mean the more states share it. Measured (one seed): with
    # the variety loss more varied than the default, without it the states are nulled
    # (docs/models/default.md, findings)
    hard_states: bool = False
    # Sampling only: the first noise_blend frames of each held draw fade from the previous draw to
    # it (raised cosine on the Gumbel perturbations) instead of switching in one frame, where the
    # motion's jerk peaked (cgvu.model.persistent_noise). 0: the switch in one frame; at most
    # noise_hold - 1 frames are used (cgvu.model.effective_noise_blend).
    noise_blend: int = 0
    # Not in the paper (sampling only, a switch): each module's state mixture is moved away from the
    # module's mean state by this factor, s_new = s_mean + g (sum_k alpha_k s_k - s_mean), s_mean the
    # mean of its K states (cgvu.layers.spread_states); the scores (eqs. 3-4) still read the learned
    # states. 1: eq. 5 as printed; 0: every draw mixes the mean state (one gesture, whatever the noise);
    # above 1 the states' differences are extrapolated, the reverse of the truncation trick (Brock et
    # al. 2019, which shrinks a generator's latent towards its mean for fidelity over variety). The
    # mean motion stays, the samples move apart; how far before the motion stops being the gesture is
    # measured, not assumed (docs/models/default.md, findings)
    state_spread: float = 1.0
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
    # Not in the paper (a switch): the discriminator also reads the speech its poses were made for
    # (the log-mel and word features of those frames and the future frames the generator heard), and
    # learns to call real motion with another window's speech fake too (a matching-aware
    # discriminator, Reed et al. 2016), so a motion must fit its speech, not only look natural; with
    # train.variety_grad = "all" it judges every draw, not only the closest
    disc_speech: bool = False

    def __post_init__(self):
        _validate(self, "model", _MODEL_RULES)
        lo, hi = TEMPERATURE_RANGE
        if self.sample_temperature != 0 and not lo <= self.sample_temperature <= hi:
            raise ConfigError(
                f"model.sample_temperature must be 0 (the trained one) or in [{lo:g}, {hi:g}], got {self.sample_temperature}"
            )

    @property
    def word_width(self) -> int:
        """Numbers per word frame: the word's vector, and its phrase's with ``phrase_features``."""
        return self.word_dim * (2 if self.phrase_features else 1)


@dataclass(frozen=True)
class TrainConfig:
    """Training settings; the comments say which come from the paper and which are switches beyond it."""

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
    # gradient, then one with it (cgvu.train_forward.parallel_sampled): faster, an approximation
    sched_sampling_passes: int = 0
    past_dropout: float = 0.0  # probability that a frame sees no past poses (Gesticulator's remedy)
    lambda_velocity: float = 0.0  # weight of an MSE on frame-to-frame differences (smoothness)
    # Not in the paper (a switch, for several different gestures per speech): the "variety loss"
    # (Gupta et al. 2018, Social GAN): each window is run with K independent state draws in one
    # batch and the MSE, velocity and acceleration losses count only the draw closest to the true
    # motion, so different draws may learn different takes of one sentence instead of their average
    # (the entropy and the GAN see all K). 1: off, the paper's loss. Costs K times the forward.
    variety_draws: int = 1
    # How the K draws are run (a switch, speed): "all": the K draws in one batch with the gradient
    # (the entropy and the GAN see all K); "closest": the K draws are scored in one batch without
    # the gradient, then each window runs once more, with its closest draw and the gradient. The
    # pose losses' gradient is the same (a minimum's gradient is its argument's); the entropy and
    # the GAN see the closest draws only. Measured (one thread): K = 8 costs 4.5 plain steps, not 7.2.
    variety_grad: str = "all"
    # The epoch the variety loss starts at (0: from the first; e: epochs e + 1, e + 2, ... use it, the
    # ones before are the plain loss, drawing what it always draws, so a run with the same seed is
    # the plain run's until then: a candidate can resume from the plain run's checkpoint of epoch e)
    variety_from_epoch: int = 0
    # Not in the paper (a switch, with variety_grad = "all"): the MSE of every draw, averaged over the
    # K draws, added at this weight to the closest draw's, so that the draws the closest-of-K loss
    # leaves free must still come near the take: aimed at samples that are each the sentence's
    # gesture when the states are spread at sampling (model.state_spread). 0: the closest draw only
    variety_mean_weight: float = 0.0
    # weight of an MSE on second differences (frame-to-frame changes of velocity), against the true
    # ones: aimed at the high-frequency energy of the model's motion (its jerk). Not in the paper.
    lambda_acceleration: float = 0.0
    # Not in the paper (speed only, a switch): AdamW's fused kernel, one pass over every parameter
    # instead of small operations per parameter and step (about 6 % faster a step on 2 threads).
    # The same update, rounded differently, so weights trained with and without it differ
    # in the last bits and then, training being chaotic, as two runs do. Off in every configuration:
    # the shipped default was trained without it (a run with it scored lower on validation)
    fused_optimizer: bool = False
    # Not in the paper (a switch): the model file holds an exponential moving average of the
    # generator's weights and states over the steps (Polyak averaging, as GAN generators commonly
    # ship), decay d per step with the usual warm-up min(d, (1 + n) / (10 + n)); training itself
    # runs on the raw weights. 0: off, the model file is the last step's weights (the paper's).
    # The warm-up reaches 0.999 only after 8,991 steps: the default's 50 epochs are 3,050 steps
    # (61 an epoch), so there d is never reached and the file holds the warm-up's average, in which
    # step k of N weighs about (k / N)^8 (mostly the last fifth of the steps); 0.9995 gave the
    # same validation scores as 0.999 to every digit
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

    def __post_init__(self):
        _validate(self, "train", _TRAIN_RULES)
        if self.variety_mean_weight > 0 and (self.variety_grad != "all" or self.variety_draws < 2):
            raise ConfigError(
                "train.variety_mean_weight needs train.variety_draws >= 2 and train.variety_grad=all "
                "(with one draw there is nothing to average; with closest only the closest draw has a gradient)"
            )
        if self.room_snr_db_min > self.room_snr_db_max:
            raise ConfigError(
                f"train.room_snr_db_min ({self.room_snr_db_min}) must not exceed train.room_snr_db_max ({self.room_snr_db_max})"
            )

    @property
    def drops_all_past(self) -> bool:
        """Every frame's past poses are dropped (``past_dropout`` >= 1): the model never sees them,
        and the trainer zeroes its weights on them (cgvu.train.Trainer)."""
        return self.past_dropout >= 1.0


@dataclass(frozen=True)
class Config:
    """The whole configuration of a run: the model's and the training's settings."""

    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def __post_init__(self):
        if self.model.disc_speech and not self.train.use_gan:  # it would train nothing
            raise ConfigError("model.disc_speech needs the discriminator: set train.use_gan=true or leave disc_speech off")

    def to_dict(self) -> dict:
        """The configuration as a JSON-able dict {"model": {...}, "train": {...}}."""
        return asdict(self)

    @property
    def sampling_temperature(self) -> float:
        """The temperature generation uses when none is given: ``model.sample_temperature``, or
        the training's end temperature when that is 0 (the paper's)."""
        return self.model.sample_temperature or self.train.temp_end

    def to_json(self) -> str:
        """The configuration as JSON with sorted keys (as saved in checkpoints and config.json)."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "Config":
        """From ``to_dict``'s form: {"model": {...}, "train": {...}}, either section optional (its
        fields then default); an unknown section or field is an error, not silently ignored."""
        if not isinstance(d, dict):
            raise ConfigError(f"a configuration is a JSON object like config.json's, got {type(d).__name__}")
        unknown = set(d) - {"model", "train"}
        if unknown:
            raise ConfigError(f"unknown configuration section(s) {sorted(unknown)}; known: 'model', 'train'")
        for name in ("model", "train"):
            if not isinstance(d.get(name, {}), dict):
                raise ConfigError(f"configuration section {name!r} must be a JSON object")
        return cls(model=_build(ModelConfig, d.get("model", {})), train=_build(TrainConfig, d.get("train", {})))

    def with_overrides(self, pairs: list[str]) -> "Config":
        """Apply ``section.key=value`` strings (values parsed as JSON, else as plain strings)."""
        d = self.to_dict()
        for pair in pairs:
            if "=" not in pair:
                raise ConfigError(f"--set takes key=value, got {pair!r}")
            key, value = pair.split("=", 1)
            section, _, name = key.partition(".")
            if not name:
                section, name = _section_of(key), key
            if section not in d or name not in d[section]:
                raise ConfigError(f"unknown setting {key!r}; known: " + ", ".join(f"{s}.{n}" for s in d for n in d[s]))
            d[section][name] = _parse(value, type(d[section][name]), key)
        return Config.from_dict(d)


# Each field's range or choices, checked with its type whenever a configuration is made (from a
# preset, a --config file, --set or a checkpoint): (low, high) bounds, inclusive, None for open; a
# tuple of strings for the choices; a third element "below" makes the high bound exclusive. Every
# field but the switches (bool) has a rule.
_MODEL_RULES = {
    "past_frames": (0, None),
    "future_frames": (1, None),
    "word_context": (0, None),
    "mel_norm": MEL_NORM_MODES,
    "hidden": (1, None),
    "n_modules": (0, None),
    "n_states": (1, None),
    "state_init": (0.0, None),
    "activation": ACTIVATIONS,
    "omega_0": (1e-9, None),
    "sine_init": SINE_INITS,
    "srrfc_form": SRRFC_FORMS,
    "noise_hold": (1, None),
    "noise_blend": (0, None),
    "state_spread": (0.0, MAX_STATE_SPREAD),
    "smoothing": SMOOTHING_MODES,
    "smoothing_weight": (0.0, MAX_SMOOTHING_WEIGHT),
    "smoothing_passes": (1, None),
    "temperature_mode": TEMPERATURE_MODES,
    "sample_temperature": (0.0, TEMPERATURE_RANGE[1]),
    "audio_dim": (1, None),
    "word_dim": (1, None),
    "pose_dim": (0, None),
    "disc_frames": (1, None),
    "disc_hidden": (1, None),
}
_TRAIN_RULES = {
    "epochs": (1, None),
    "batch_size": (1, None),
    "rollout": (1, None),
    "lr_g": (0.0, None),
    "lr_d": (0.0, None),
    "weight_decay": (0.0, None),
    "lambda_entropy": (0.0, None),
    "entropy": ENTROPY_KINDS,
    "lambda_gan": (0.0, None),
    "temp_start": (1e-9, None),
    "temp_end": (1e-9, None),
    "temp_rate": (0.0, None),
    "past_noise_std": (0.0, None),
    "sched_sampling_max": (0.0, 1.0),
    "sched_sampling_warmup": (0.0, 1.0),
    "sched_sampling_passes": (0, None),
    "past_dropout": (0.0, 1.0),
    "lambda_velocity": (0.0, None),
    "lambda_acceleration": (0.0, None),
    "variety_draws": (1, 64),
    "variety_grad": VARIETY_GRADS,
    "variety_from_epoch": (0, None),
    "variety_mean_weight": (0.0, None),
    "ema_decay": (0.0, 1.0, "below"),  # 1 would never move from the initial weights
    "audio_offset_std": (0.0, None),
    "audio_noise_std": (0.0, None),
    "audio_room": (0.0, 1.0),
    "room_snr_db_min": (0.0, None),
    "room_snr_db_max": (0.0, None),
    "room_rt60_max": (0.0, None),
    "steps_per_epoch": (0, None),
    "val_windows": (0, None),
    "seed": (0, None),
    "device": DEVICES,
    "checkpoint_every": (1, None),
}
_TYPES = {"int": "an integer", "float": "a number", "bool": "true or false", "str": "a string"}


def _validate(obj, section: str, rules: dict) -> None:
    """Check every field's type and range; raise ValueError naming the field, in one line. An
    integer where a float is asked for becomes that float (JSON writes 1e-3 as 0.001 but 1 as 1);
    nothing else is converted: no truthy strings, no truncated floats."""
    for f in fields(obj):
        v, typ, rule = getattr(obj, f.name), f.type, rules.get(f.name)
        name = f"{section}.{f.name}"
        if typ == "bool":
            ok = isinstance(v, bool)
        elif typ == "int":
            ok = isinstance(v, numbers.Integral) and not isinstance(v, bool)
            v = int(v) if ok else v
        elif typ == "float":
            ok = isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
            v = float(v) if ok else v
        else:
            ok = isinstance(v, str)
        if not ok:
            raise ConfigError(f"{name} must be {_TYPES.get(typ, typ)}, got {v!r} ({type(v).__name__})")
        object.__setattr__(obj, f.name, v)
        if isinstance(rule, tuple) and rule and isinstance(rule[0], str):
            if v not in rule:
                raise ConfigError(f"{name} must be one of {', '.join(map(repr, rule))}, got {v!r}")
        elif rule is not None:
            lo, hi, below = rule[0], rule[1], len(rule) > 2
            if (lo is not None and v < lo) or (hi is not None and (v >= hi if below else v > hi)):
                bounds = f">= {lo:g}" if hi is None else f"in [{lo:g}, {hi:g}{')' if below else ']'}"
                raise ConfigError(f"{name} must be {bounds}, got {v!r}")


def _section_of(name: str) -> str:
    hits = [s.name for s in fields(Config) if name in {f.name for f in fields(s.default_factory)}]
    if len(hits) != 1:
        raise ConfigError(f"setting {name!r} is {'ambiguous' if hits else 'unknown'}; write section.{name}")
    return hits[0]


def _parse(value: str, typ: type, key: str):
    """A --set value as the field's type would have it in JSON: the words true/false (and 1/0,
    yes/no, on/off) for a switch, the text as it is for a string, else the JSON value, whose type
    the configuration then checks (``--set train.epochs=1.9`` is refused, not truncated)."""
    if typ is bool:
        if value.lower() in ("1", "true", "yes", "on"):
            return True
        if value.lower() in ("0", "false", "no", "off"):
            return False
        raise ConfigError(f"{key} takes true/false, got {value!r}")
    if typ is str:
        return value
    try:
        return json.loads(value)
    except ValueError:
        raise ConfigError(f"{key} takes {_TYPES.get(typ.__name__, 'a ' + typ.__name__)}, got {value!r}") from None


def _build(cls, d: dict):
    known = {f.name for f in fields(cls)}
    unknown = set(d) - known
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} field(s): {sorted(unknown)}")
    return cls(**d)


# Named configurations. "paper" is the paper as printed (the dataclass defaults); every way another
# configuration differs from it is one of the switches above, listed here and in the model card.
# The Fig. 4 ablations are the paper's configuration with its parts switched off.
PRESETS: dict[str, dict[str, dict]] = {
    "paper": {},
    "fc_relu": {"model": {"activation": "relu", "use_states": False}, "train": {"use_gan": False}},
    "fc_sine": {"model": {"use_states": False}, "train": {"use_gan": False}},
    "sr_no_residual": {"model": {"residual": False}, "train": {"use_gan": False}},
    "srrfc": {"train": {"use_gan": False}},
    "srrfc_gan": {},
    # The shipped default: the paper's network and losses plus these switches, each a named,
    # measured departure chosen on the validation split (what each does: the model card; every
    # measurement and the choices in order: docs/models/default.md)
    "default": {
        "model": {
            "word_context": 40,
            "phrase_features": True,
            "noise_hold": 10,
            "temperature_mode": "categorical",
            "smoothing": "every_frame",
            "smoothing_weight": 0.25,
            "smoothing_passes": 3,
            "sample_temperature": 1.25,
            "noise_blend": 5,
        },
        "train": {
            "entropy": "marginal",
            "rollout": 20,
            "past_dropout": 1.0,
            "lr_g": 1e-3,
            "lr_d": 2e-4,
            "lambda_velocity": 1.0,
            "epochs": 50,
            "ema_decay": 0.999,
            "audio_offset_std": 0.25,
            "audio_noise_std": 0.3,
            "audio_room": 0.2,
        },
    },
    # The default before the speech-driven one: autoregressive (10 past poses fed back) with
    # anti-drift training (scheduled sampling, noise on the fed-back poses, past dropout) at the
    # paper's learning rate. Test split (3 samples): jerk / N 1.01, accel. / N 0.89, FGD30 7.7,
    # semantic top-1 / top-5 0.040 / 0.114. Kept for who wants motion led by its own past.
    "autoregressive": {
        "model": {
            "word_context": 40,
            "phrase_features": True,
            "noise_hold": 10,
            "temperature_mode": "categorical",
            "smoothing": "every_frame",
            "smoothing_weight": 0.18,
            "sample_temperature": 1.25,
            "noise_blend": 5,
        },
        "train": {
            "entropy": "marginal",
            "rollout": 20,
            "sched_sampling_max": 0.5,
            "past_noise_std": 0.3,
            "past_dropout": 0.1,
            "lambda_velocity": 1.0,
            "epochs": 80,
            "sched_sampling_warmup": 0.15,  # the ramp still takes 12 epochs
            "sched_sampling_passes": 2,
        },
    },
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
    """The named configuration ``name`` (PRESETS): the paper's settings with the preset's on top."""
    if name not in PRESETS:
        raise ConfigError(f"unknown configuration {name!r}; known: {', '.join(PRESETS)}")
    return Config.from_dict(PRESETS[name])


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
