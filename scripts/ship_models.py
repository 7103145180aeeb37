"""Ship both models: copy WORK/runs/default/model.pt to assets/default_model.pt and
WORK/runs/paper/model.pt to assets/paper_model.pt, and write each one's card (assets/MODEL_CARD.md,
assets/PAPER_MODEL_CARD.md) with its training curve, the Fig. 4 ablations and the scores of one
evaluation run on the test split (WORK/eval_test/report.json, written by `python -m cgvu evaluate`
with every condition; see the README), of the validation run used to choose (WORK/eval_val) and,
when present, of the test split spoken by piper's neural voice (WORK/eval_test_piper) and recorded
in a room (WORK/eval_testnoise, the default's card only).

Usage: .venv/bin/python scripts/ship_models.py WORK   (WORK as in scripts/train_default.sh)
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import torch

from cgvu import __version__, checkpoint, paths, timeline
from cgvu.config import FIG4, FIG4_LABELS, PRESETS, SAMPLING_ONLY_FIELDS, Config, preset
from cgvu.eval.report import plot_temperature_sweep
from cgvu.outputs import plots
from cgvu.speech.text import MAX_PHRASE_S, PHRASE_GAP_S

DECISIONS = """\
| where | the paper | our decision |
|---|---|---|
| speech window | "future audio" | frames t .. t+19 (1 s, current + 19 future frames) of log-mel and word features |
| pose window | "past poses" | the 10 previous poses (0.5 s) |
| hidden size | not given | 256 for every FC layer (2-core CPU budget) |
| sine layers (eq. 2) | sin(Wx + b), PyTorch default init (sec. 4.1) | as printed: omega_0 = 1, nn.Linear's default init; SIREN (omega_0 = 30, SIREN init) only as a switch |
| SRRFC (eqs. 3-6) | alpha = Gumbel-softmax(x_i . s_k); x_i+1 = phi(x_i + sum alpha_k s_k) | as printed; "without residual" is phi(s_new) |
| output layers | "FC" | linear (a sine would cap the normalised pose at +-1 std and D's logit at +-1) |
| discriminator | 3 sine FC layers on a pose stack | 2 sine layers + linear logit on the last 10 poses of each window; non-saturating BCE; G and D step every iteration |
| entropy (eq. 9) | -0.01 entropy(alpha) | as printed: the mean entropy of every alpha (module x frame) |
| temperature | T = max(0.5, 3 exp(+0.1 e)) | the sign is a typo: T = max(0.5, 3 exp(-0.1 e)), 0-based epochs; 0.5 from epoch 18 |
| exposure bias | not discussed | teacher forcing (every fed-back pose is the true one), as the text implies; the 10-frame window is computed as one batch |
| batch | not given | 64 windows of 10 frames; an epoch is one pass over the phase-0 training frames |
| smoothing (eq. 11) | frames t = 2, 4, 6, ...; weights sum to 1.5 | frames 2, 4, 6, ... (1-based) averaged with their raw neighbours, weights normalised to (0.25, 0.5, 0.25) |
| root motion | not discussed | root orientation as a joint; root translation as the offset from the training mean root position |
| pose | 6D (first two rows) | 6D rows for all joints, fingers and legs included; Gram-Schmidt back to matrices |
| words | BERT, PCA 32 | MiniLM BERT (6 layers, 384 d, offline) mean-pooled per word; PCA 32 fitted on the training words; zero vector where no word |
| data augmentation | - | the 3 phase-shifted 20 fps copies of each 60 fps training recording |
| sampling temperature | - | 0.5, the final training temperature, unless a model sets its own (`model.sample_temperature`: the default model samples at 1.25); adjustable per request |
"""

MODEL_VERSIONS = {"default": "0.1.0", "paper": "0.1.0"}  # bump when a model's weights or configuration change

INTENDED_USE = {
    "default": "Research on speech-driven gesture synthesis: generating several sampled upper-body gestures for "
    "English speech and its words (the app, `python -m cgvu generate`, the library), exploring the "
    "temperature and seed, and studying the learned states. It makes the semantic gestures of SeG's 208 labels "
    "for sentences like SeG's; it is not a model of conversational beat gestures. Non-commercial use only.",
    "paper": "The reference for what the paper's text specifies, trained as printed, for comparison and study "
    "(the notebook, the ablations). Not a model to animate with: it drifts when it runs free (Scores).",
}

LIMITS = {
    "default": "- The speech is synthetic (espeak-ng) and each sentence accompanies one isolated semantic gesture: the "
    'model learns "a sentence about X goes with gesture X", not natural conversational beat gestures; one '
    "performer; 1.1 h of motion instead of Trinity's 4 h.\n"
    "- Every test sentence is one of the 208 training sentences (SeG has one per label), spoken by an unheard "
    "voice with a held-out take: on new sentences the model is only as good as their word features' likeness to "
    "the ones it knows.\n"
    "- Its samples for one speech are one gesture drawn a little differently, not different performances: on "
    "the labelled segments they are 0.27-0.99 cm apart over T = 0.25-2, where two natural takes of the same "
    "gesture are 4.3 cm apart (ratio 0.06-0.23), and the best of 8 samples comes no closer to the held-out "
    "take than the average one.\n"
    "- FGD30 8.3 on the test split; natural motion of other recordings scores 4.4-4.9 against it.\n"
    "- Natural speech is outside what it heard in training: a simulated room and noise floor are part of its "
    "training, real microphones are not.",
    "paper": "- Trained with teacher forcing, as the text implies, it drifts when it runs free (FGD30 376 against the "
    "static pose's 83; jerk 5x natural): the paper does not say how it kept an autoregressive model from "
    "drifting.\n"
    "- A drifting model's FGD is chaotic: the same weights move by tens of points with last-bit changes of the "
    "inputs (docs/models/paper.md).\n"
    "- The data limits of the default model apply too (synthetic speech, one performer, 1.1 h).",
}

INPUTS = """## Inputs at inference
Speech of any common format, rate and channel layout (`cgvu.speech.audio.load_speech`: one channel of a
stereo file when the other is silent, quiet recordings raised to the training level, clipping,
telephone band and long pauses reported). Words: a timed transcript as given; plain text
forced-aligned (pocketsphinx), checked against what Whisper hears; no text: recognised by Whisper
tiny.en (`cgvu.speech.asr`). Word error rate of that recogniser (`scripts/measure_asr.py`, 347 words
per voice, SeG sentences): 0.03 on piper's neural voice, 0.15 and 0.21 on the two espeak-ng
training voices, 0.42 on the unseen espeak-ng test voice (pocketsphinx's recogniser: 0.15, 0.58,
0.80, 0.94). The model was trained on espeak-ng speech only (see Training data): natural speech
is outside what it has heard.
"""

SWITCHES = {  # the default configuration's departures from the paper: what each does and why
    "model.word_context": "frame t also sees the word features of the C frames before it (t-C .. t-1, zeros "
    "before the speech starts), not only the upcoming ones: a frame in the middle of a gesture still sees "
    "the words that started it",
    "model.phrase_features": "each word frame also carries its phrase's mean word vector (a phrase ends at a "
    f"pause of at least {PHRASE_GAP_S:g} s; one longer than {MAX_PHRASE_S:g} s is split at its longest "
    "pauses), so every frame knows the sentence, not only the word",
    "model.noise_hold": "each Gumbel draw is held for 10 frames (0.5 s) instead of one: a state lasts for a "
    "gesture phase instead of flickering per frame",
    "model.smoothing": "eq. 11's average on every frame instead of every other frame (which leaves a "
    "two-frame zig-zag in the motion)",
    "model.smoothing_weight": "eq. 11's neighbour weight a in the kernel (a, 1 - 2a, a); the printed weights, "
    "normalised, are a = 0.25 and 1/3 is the heaviest the kernel allows (three frames averaged alike); chosen "
    "with the number of passes on the validation split (the kinematics closest to the training split's natural motion)",
    "model.noise_blend": "the first frames of each held noise draw fade from the previous draw to it (a raised "
    "cosine on the Gumbel perturbations) instead of switching in one frame, where the motion's jerk peaked "
    "(`cgvu.model.persistent_noise`; sampling only)",
    "model.state_spread": "each module's state mixture moved from the module's mean state by this factor, "
    "s_mean + g (sum_k alpha_k s_k - s_mean), the scores reading the learned states (`cgvu.layers.spread_states`; "
    "sampling only): above 1 the samples of one speech move further apart, 0 gives one motion",
    "model.sample_temperature": "the sampling temperature when none is asked for (the paper samples at its "
    "final training temperature, 0.5): kept from the autoregressive default, where it was chosen on the "
    "validation split. For this model it moves the kinematics little (validation jerk / N 0.75-0.77 over "
    "T = 0.25-2) while FGD30 rises with it (11.2 at 0.25, 11.6 at 1.25) and so does the variety (pairwise "
    "diversity 0.29 -> 0.81 cm, label variety 0.05 -> 0.15): 1.25 keeps some variety at the cost of 0.4 "
    "in validation FGD30",
    "model.mel_norm": "each recording's mean speech spectrum moved onto the training voices' before the "
    "normalisation (`cgvu.features.Normalizer.speech_mel`), for voices and microphones unheard in training",
    "model.temperature_mode": "the sampling temperature scales the state scores (a relaxed categorical draw "
    "from softmax(e / T)); at T = 0.5 it is exactly the paper's sampling, above it "
    "the states are drawn more uniformly (`cgvu.model.selection_args`)",
    "train.entropy": "entropy of the batch-mean alpha (keeps every state in use) instead of each alpha's",
    "train.past_noise_std": "Gaussian noise on the fed-back past poses (normalised units): the model cannot "
    "copy its past and must use the speech",
    "train.past_dropout": "probability that a frame sees no past poses at all (Gesticulator's remedy); at 1 "
    "the model never sees them: its input layer's weights on the past are zeroed, so it is driven by the "
    "speech alone (not autoregressive), its states and discriminator as in the paper (chosen on the "
    "validation split: any past, even on 1 frame in 10, let the fed-back poses lead and the sentence's "
    "gesture fade; see the findings below)",
    "train.lr_g": "the generator's learning rate (AdamW): 20 times the paper's; at the paper's rate the "
    "network does not fit the sentence-to-gesture map in this budget",
    "train.lr_d": "the discriminator's learning rate, in the paper's ratio to the generator's (1 : 5)",
    "model.smoothing_passes": "eq. 11's average applied that many times in a row (a wider low-pass; "
    "sampling only): a model without past poses makes each frame afresh from the speech, and one "
    "pass left its validation jerk at 1.8-2.7x natural (a = 1/3 to 0.18); the default applies eq. 11's own "
    "normalised weights (0.25, 0.5, 0.25) 3 times, chosen on the validation split among 2-4 passes at a = "
    "1/3 and 0.25 (the kinematics closest to the training split's natural motion; weights trained on speech "
    "in simulated rooms too make smoother motion than earlier ones, which took 4)",
    "train.lambda_velocity": "weight of an MSE on frame-to-frame differences",
    "train.lambda_acceleration": "weight of an MSE on second differences (changes of velocity from frame to frame)",
    "train.ema_decay": "the model file holds an exponential moving average of the generator's weights over "
    "the training steps (decay per step) instead of the last step's",
    "train.audio_offset_std": "speech augmentation: each training window's log-mel bands moved by one random "
    "offset per band (in units of the corpus's band deviation), held over the window, as another voice's "
    "timbre and loudness move whole bands",
    "train.audio_noise_std": "speech augmentation: independent noise on every frame and band of the training "
    "windows' log-mel features (in units of the band deviation), so the motion cannot follow the speech "
    "features' every fluctuation",
    "train.audio_room": "recording conditions: that fraction of the training windows heard in a simulated "
    "room (reverberation time 0-`room_rt60_max` s) over a coloured noise floor (`room_snr_db_min`-"
    "`room_snr_db_max` dB), made on the log-mel in the power domain (`cgvu.train._RoomSimulator`): the "
    "synthesized training speech has digital silence in its pauses and no room, speech a user records has both; "
    "on a validation split recorded so, the default without it lost more than half its semantic accuracy",
    "train.rollout": "frames per training window",
    "train.sched_sampling_max": "probability of feeding back the model's own pose instead of the true one "
    "(scheduled sampling: frame by frame, as at inference, or in parallel passes, see below)",
    "train.sched_sampling_warmup": "fraction of the epochs over which that probability ramps up from 0",
    "train.sched_sampling_passes": "scheduled sampling computed in that many parallel passes over the window "
    "(Duckworth et al. 2019) instead of frame by frame: faster; no gradient through the fed-back poses",
    "train.epochs": "training length (chosen on the validation split; see the switch measurements)",
}

TABLE_KEYS = [
    ("jerk_ratio", "jerk / N", "{:.2f}"),
    ("acceleration_ratio", "accel. / N", "{:.2f}"),
    ("hellinger_wrists", "H wrists", "{:.3f}"),
    ("fgd_w30", "FGD 30", "{:.1f}"),
    ("fgd_w60", "FGD 60", "{:.1f}"),
    ("beat_consistency", "beat cons.", "{:.3f}"),
    ("pairwise_diversity", "div. pairs (cm)", "{:.2f}"),
    ("label_variety", "label var.", "{:.3f}"),
    ("semantic_top1", "sem. top-1", "{:.3f}"),
    ("semantic_top5", "sem. top-5", "{:.3f}"),
]

# sample variety on the labelled segments, from an evaluation with 8 samples (WORK/eval_test8)
VARIETY_KEYS = [
    ("take_distance", "takes apart (cm)", "{:.2f}"),
    ("segment_sample_distance", "samples apart (cm)", "{:.2f}"),
    ("sample_take_ratio", "apart / takes", "{:.3f}"),
    ("best_of_s_distance", "best-of-S to N (cm)", "{:.2f}"),
    ("mean_of_s_distance", "mean-of-S to N (cm)", "{:.2f}"),
    ("label_variety", "label var.", "{:.3f}"),
    ("fgd_w30", "FGD 30", "{:.1f}"),
]


def variety_table(report: dict, names: list[str] | None = None) -> str:
    """The variety columns of ``report`` (N's row holds the natural reference, two takes apart)."""
    return report_table(report, names, VARIETY_KEYS)


def variety_section(report: dict | None, kind: str, picture: str | None = None) -> str:
    """The card's "several samples" section, from an evaluation with several samples ("" without),
    with ``picture`` (the temperature sweep's, a path relative to the card) when given."""
    if report is None:
        return ""
    v = report.get("variety") or {}
    names = ["N", "static", "model", *[c["name"] for c in report["conditions"] if c["name"].startswith("model T=")], "paper"]
    return (
        f"\nSeveral samples for one speech (the same test split, {report['samples']} samples, seed {report['seed']}; "
        f"N's row: two natural takes of the segment's label, {v.get('pairs')} pairs of {v.get('takes')} takes, "
        "time-normalised): how far apart the samples are on the labelled segments, against two natural "
        "performances of the same gesture, and how close the best and the average sample come to the held-out take.\n\n"
        + variety_table(report, [n for n in names if any(c["name"] == n for c in report["conditions"])])
        + "\n"
        + (
            f"\nThe temperature as the knob (the same run):\n\n![ratio and FGD30 against the temperature]({picture})\n"
            if picture
            else ""
        )
    )


def report_table(report: dict, names: list[str] | None = None, keys: list | None = None) -> str:
    keys = keys or TABLE_KEYS
    rows = [c for c in report["conditions"] if names is None or c["name"] in names]
    out = ["| condition | draws | " + " | ".join(h for _, h, _ in keys) + " |", "|---|---|" + "---|" * len(keys)]
    for c in rows:
        vals = [("n/a" if c["metrics"].get(k) is None else f.format(c["metrics"][k])) for k, _, f in keys]
        out.append(f"| {c['name']} | {c['draws']} | " + " | ".join(vals) + " |")
    return "\n".join(out)


def switches_table(cfg: Config) -> str:
    paper = Config()
    lines = ["| switch | paper | this model | what it does |", "|---|---|---|---|"]
    for section in ("model", "train"):
        a, b = getattr(paper, section).__dict__, getattr(cfg, section).__dict__
        for k in a:
            if k != "pose_dim" and a[k] != b[k]:
                lines.append(f"| `{section}.{k}` | {a[k]} | {b[k]} | {SWITCHES.get(f'{section}.{k}', '')} |")
    return "\n".join(lines)


def curve_table(rows: list[dict], marks: tuple[int, ...]) -> str:
    sel = [r for r in rows if int(r["epoch"]) in marks or r is rows[-1]]
    return "\n".join(
        f"| {r['epoch']} | {float(r['train_mse']):.4f} | {float(r['val_mse']):.4f} | "
        f"{float(r['entropy']):.3f} | {float(r['d_loss']):.3f} | {float(r['temperature']):.2f} |"
        for r in sel
    )


def card(
    kind: str,
    work: Path,
    test: dict,
    shipped: Path,
    other_speech: dict[str, dict],
    variety: dict | None = None,
    picture: str | None = None,
) -> str:
    """The model's user-facing card (assets/MODEL_CARD.md, assets/PAPER_MODEL_CARD.md): what it is,
    intended use, license, inputs, scores, limits and how to reproduce it. The validation tables, the
    per-switch measurements and the findings live in docs/ (``measurements_page``)."""
    m = checkpoint.load(shipped)
    rows = m.info["history"]  # the shipped weights' own epochs
    fps = sorted(float(r["frames_per_s"]) for r in rows)
    n_params = sum(v.numel() for v in m.generator.parameters())
    info, cfg = m.info, m.config
    splits = info.get("splits", {})
    build = info.get("corpus_build", {})
    asset = "default_model" if kind == "default" else "paper_model"
    title = "cgvu default model" if kind == "default" else "cgvu paper model: the paper's configuration as printed"
    what = (
        "the configuration `default` (`cgvu.config.PRESETS`): the paper's network and losses with the "
        "switches below, chosen on the validation split"
        if kind == "default"
        else "the configuration `paper` (`cgvu.config.PRESETS`): every choice the paper's text makes, "
        "followed to the letter; the decisions below fill what it leaves open"
    )
    use = INTENDED_USE[kind]
    names = ["N", "M", "static", "model", "paper", *FIG4]
    sweep = [c["name"] for c in test["conditions"] if c["name"].startswith("model T=")]
    other = "".join(
        f"\n{heading}, one run:\n\n" + report_table(r, ["N", "model", *(["paper"] if kind == "paper" else [])]) + "\n"
        for heading, r in other_speech.items()
    )
    return f"""# Model card: {title} (`assets/{asset}.pt`)

Model version {MODEL_VERSIONS[kind]} (shipped with cgvu {__version__}; checkpoint format version
{checkpoint.FORMAT_VERSION}). History: [CHANGELOG.md](../CHANGELOG.md).

**License: non-commercial research use only.** The weights were trained on motion capture from the
MOCCA Semantic Gesture dataset (SeG; Zhang et al., "Semantic Gesticulator", ACM TOG 43(4), 2024),
released under the MOCCA non-commercial research license, which forbids redistributing the data.
The weights inherit that restriction: research, non-commercial use only. The data itself is not in
this repository; `bash scripts/train_default.sh` rebuilds everything from the official release.

## What it is
The CGVU generator (Pang, Joo, Komura, Shiratori, GENEA Challenge 2020) in {what}. {_network(cfg)}; loss MSE - 0.01 entropy + 0.01 GAN.
Output: the SeG skeleton (51 joints, fingers and legs), per-joint 6D rotations plus root offset;
{n_params / 1e6:.2f} M generator parameters.

## Intended use
{use}

## How it differs from the paper's configuration
{switches_table(cfg) if kind == "default" else "It does not: this is the paper's configuration (`--config paper`)."}

## Training data
A corpus built from SeG by `python -m cgvu build-corpus seg` (`cgvu/corpus/seg.py`): each of the
544 takes (208 semantic gesture labels, one male performer) paired with espeak-ng speech of its
label's example sentence, joined into recordings of about a minute with pauses and blends.
Training split: {splits.get("train", {}).get("recordings")} recordings, {splits.get("train", {}).get("minutes")} min
(every training take twice, with two different voices); validation {splits.get("val", {}).get("recordings")}
recordings ({splits.get("val", {}).get("minutes")} min); test {splits.get("test", {}).get("recordings")} recordings
({splits.get("test", {}).get("minutes")} min, held-out takes and a voice never used in training).
Word timings by forced alignment (pocketsphinx) of every synthesized clip; alignment success
{build.get("alignment_success_rate", "n/a")}.

{INPUTS}
## Training
{len(rows)} epochs (`python -m cgvu train CORPUS --config {kind}`), batch {cfg.train.batch_size} windows x
{cfg.train.rollout} frames, AdamW lr {cfg.train.lr_g:g} (G) / {cfg.train.lr_d:g} (D), weight decay
{cfg.train.weight_decay:g}, seed {cfg.train.seed}, CPU, one thread; median {fps[len(fps) // 2]:.0f} training
frames per second as logged (`python -m cgvu bench --training` measures it alone).

![training curve]({asset}_curve.png)

| epoch | train MSE | val MSE | entropy | D loss | temperature |
|---|---|---|---|---|---|
{curve_table(rows, (1, 5, 10, 25, 50, 100, 150, 200, 300, 400, 500))}

Validation MSE: the error of {cfg.train.rollout}-frame free-running rollouts on held-out takes,
{"the model reading no past poses (its past weights are zero)" if cfg.train.drops_all_past else "started from the true past"}, normalised pose units.

## Scores (`python -m cgvu evaluate`, test split, {test["counts"]["recordings"]} recordings, {test["counts"]["duration_s"]:.0f} s, {test["samples"]} samples, seed {test["seed"]})
One evaluation run with every condition. N: natural test motion; M: the same motion with another
recording's speech; static: the mean pose; model: the default model; paper: the paper model; the
Fig. 4 ablations ({_epochs(work)} epochs each). Label variety: the fraction of
sample pairs for the same speech whose classified gestures differ. How to read every column:
[docs/evaluation.md](../docs/evaluation.md).

{report_table(test, names)}

The default model at other sampling temperatures:

{report_table(test, ["model", *sweep])}
{variety_section(variety, kind, picture)}{other}
The validation split the model was chosen on, each switch measured, and the findings behind every
choice: [docs/models/{kind}.md](../docs/models/{kind}.md).

## Limits
{LIMITS[kind]}

## How to reproduce
`bash scripts/train_default.sh` (resumable; about 3 hours on 2 CPU cores) builds the corpus from the
SeG release, trains this model, the other shipped model and the Fig. 4 ablations, evaluates them
(`python -m cgvu evaluate CORPUS --split test ...`, the command in
[docs/evaluation.md](../docs/evaluation.md)) and writes this card (`scripts/ship_models.py WORK`).
The same machine reproduces the weights bit for bit; another CPU may not (on an AMD EPYC with AVX-512, seed 0 retrained gave epoch 1's losses to 7 digits, then, training being chaotic, weights that differ as two seeds' do).

## Decisions where the paper is silent or has a typo
{DECISIONS}
"""


def measurements_page(kind: str, work: Path, val: dict | None, other_speech_full: dict[str, dict]) -> str:
    """docs/models/KIND.md: what the card leaves out. The validation split the model was chosen on,
    each of its switches measured, the test split heard otherwise with every condition, the Fig. 4
    ablations and the hand-written findings (docs/models/KIND_findings.md)."""
    cfg = preset(kind)
    out = [
        f"# The {kind} model: measurements and findings",
        "",
        f"What the model card ([assets/{'MODEL_CARD' if kind == 'default' else 'PAPER_MODEL_CARD'}.md]"
        f"(../../assets/{'MODEL_CARD' if kind == 'default' else 'PAPER_MODEL_CARD'}.md)) leaves out. Every table is "
        "one run of `python -m cgvu evaluate` (3 samples, sampling seed 0); how to read the columns: "
        "[../evaluation.md](../evaluation.md).",
    ]
    if val is not None:
        out += ["", "## Validation split (what the default was chosen on)", "", report_table(val)]
    sw = work / "eval_switches" / "report.json"
    if kind == "default" and sw.is_file():
        out += [
            "",
            SWITCH_HEADING,
            "The default model (the `model` row) with one of its switches set back to the paper's value: the "
            "first rows are its own weights with one sampling-time switch set back, the others the default's "
            f"recipe trained again ({cfg.train.epochs} epochs, training seed 0, the same data) with one "
            "training-time switch set back, every one sampled with the default's sampling-time settings; the last "
            "row is the default's recipe with training seed 1, how far two runs of one recipe differ "
            "(`bash scripts/measure_switches.sh` trains and evaluates them all). One run per row: a difference in "
            "FGD30 under about 1-2 (what two runs of one recipe differ by) is not a measured effect. "
            "`train.rollout` (frames per training window), where the paper is silent, is a decision and not a row.",
            "",
            report_table(json.loads(sw.read_text())),
        ]
        sw_rp = work / "eval_switches_valrp" / "report.json"
        if sw_rp.is_file():
            out += [
                "",
                "The same models on the validation split spoken by the held-out espeak-ng voice (never heard in training):",
                "",
                report_table(json.loads(sw_rp.read_text())),
            ]
    elif kind == "default":
        out.append(_kept_switch_table(paths.REPO_ROOT / "docs" / "models" / "default.md"))
    for heading, (intro, r, extra, sweep) in other_speech_full.items():
        temps = [c["name"] for c in r["conditions"] if c["name"].startswith("model T=")] if sweep else []
        out += ["", f"## {heading}", f"{intro}, one run:", "", report_table(r, ["N", "M", "static", "model", *extra, *temps])]
    out += [
        "",
        "## Fig. 4 ablations (as the paper defines them)",
        *[f"- `{n}`: {FIG4_LABELS[n]}" for n in FIG4],
        "",
        f"All five were trained with one budget ({_epochs(work)} epochs each, same data, seed "
        "and everything else; `scripts/train_ablations.sh`). Their curves:",
        "",
        "![ablation curves](../../assets/ablation_curves.png)",
        "",
        _findings(kind),
    ]
    return "\n".join(out).rstrip() + "\n"


SWITCH_HEADING = "### Each switch measured (validation split)"
KEPT_NOTE = (
    "*Kept from the page this one replaces: `WORK/eval_switches` (`scripts/measure_switches.sh`, about "
    "1-1.7 hours of training) was not rerun for it, so the rows below were measured earlier, with that "
    "model's sampling settings and arithmetic, not with the scores above.*"
)


def _other_speech(work: Path, kind: str) -> dict[str, tuple[str, dict, list[str], bool]]:
    """The test split heard otherwise, where WORK has its evaluation: {heading: (intro, report, extra
    conditions, with the temperature sweep)}: piper's neural voice, and (the default) a room."""
    variants = {
        "The test split spoken by a neural voice (piper's `joe`, never heard in training)": (
            "eval_test_piper",
            "The same held-out takes with the speech of `build-corpus seg --test-voice piper:joe` (train and "
            "validation unchanged, so the same FGD encoders and classifier judge it), the same models",
            ["paper"],
            True,
        ),
    }
    if kind == "default":
        variants["The test split recorded in a room (speech as users record it)"] = (
            "eval_testnoise",
            "The same held-out takes in a simulated room over a coloured noise floor (`scripts/noisy_corpus.py "
            "CORPUS OUT --split test --seed 2`: each recording's SNR, reverberation time and noise colour in "
            "OUT/noise_report.json), the same encoders and classifier",
            [],
            False,
        )
    out = {}
    for heading, (folder, intro, extra, sweep) in variants.items():
        report = work / folder / "report.json"
        if report.is_file():
            out[heading] = (intro, json.loads(report.read_text()), extra, sweep)
    return out


def _kept_switch_table(previous_card: Path) -> str:
    """The previous page's switch table, marked as such, when WORK holds no eval_switches: a re-ship
    that did not rerun the switch measurement (1-1.7 hours) keeps what was measured, never drops it
    silently and never passes it off as new ("" when the previous page has none)."""
    if not previous_card.is_file():
        return ""
    text = previous_card.read_text()
    if FINDINGS_MARK in text:
        text = text[: text.index(FINDINGS_MARK)]
    start = text.find(SWITCH_HEADING)
    if start < 0:
        return ""
    end = min((i for i in (text.find("\n### ", start + 1), text.find("\n## ", start + 1)) if i >= 0), default=len(text))
    body = text[start + len(SWITCH_HEADING) : end].strip("\n")
    if not body.startswith(KEPT_NOTE):
        body = KEPT_NOTE + "\n\n" + body
    return f"\n{SWITCH_HEADING}\n{body}\n"


def _network(cfg: Config) -> str:
    blind = cfg.train.drops_all_past  # the trainer zeroes the past weights (cgvu.train.Trainer)
    return (
        f"{'A' if blind else 'An autoregressive'}\n"
        "network (tanh FC, 5 state-regularised residual FC modules with 5 learnable states each, FC out;\n"
        f"sin(Wx + b) layers) maps 1 s of upcoming speech (27-band log-mel + 32-d contextual word features){_context(cfg)}\n"
        + (
            "to the pose at 20 fps. It never sees past poses (`train.past_dropout` = 1: its input layer's\n"
            f"weights on the {cfg.model.past_frames} previous poses are zero), so it is driven by the speech alone"
            if blind
            else f"and the {cfg.model.past_frames} previous poses to the next pose at 20 fps"
        )
    )


def _context(cfg: Config) -> str:
    C = cfg.model.word_context
    out = f",\nthe word features of the {C} frames ({timeline.duration_s(C):g} s) before the current one" if C else ""
    if cfg.model.phrase_features:
        out += (
            f",\nwith each word frame the mean word vector of its phrase ({cfg.model.word_dim}-d; a phrase ends at a "
            f"pause of {PHRASE_GAP_S:g} s or more)"
        )
    return out


FINDINGS_MARK = "<!-- findings: hand-written below this line; scripts/ship_models.py keeps them -->"


def _findings(kind: str) -> str:
    """The hand-written findings of docs/models/KIND.md (everything below FINDINGS_MARK), kept as they
    are when the page's tables are written anew (the mark alone on a new page)."""
    page = paths.REPO_ROOT / "docs" / "models" / f"{kind}.md"
    text = page.read_text() if page.is_file() else ""
    kept = text[text.index(FINDINGS_MARK) + len(FINDINGS_MARK) :].strip("\n") if FINDINGS_MARK in text else ""
    return FINDINGS_MARK + ("\n\n" + kept if kept else "")


def ablation_curves(work: Path) -> dict[str, Path]:
    """Each Fig. 4 ablation's per-epoch losses: WORK/runs/ablations/NAME/losses.csv where WORK has the
    run, else the curve shipped before (assets/ablations/NAME.csv), so a model can be re-shipped on a
    machine that no longer holds the ablation runs; neither: SystemExit naming what to train."""
    curves = {}
    for name in FIG4:
        run, shipped = work / "runs" / "ablations" / name / "losses.csv", paths.ASSETS / "ablations" / f"{name}.csv"
        if not (run.is_file() or shipped.is_file()):
            raise SystemExit(f"no losses for the ablation {name!r}: train it (scripts/train_ablations.sh) into {run.parent}")
        curves[name] = run if run.is_file() else shipped
    return curves


def _epochs(work: Path) -> str:
    n = {len(list(csv.DictReader(open(p)))) for p in ablation_curves(work).values()}
    return "/".join(str(x) for x in sorted(n)) or "n/a"


TABLE_START, TABLE_END = "<!-- evaluation table: scripts/ship_models.py -->", "<!-- end of evaluation table -->"
README_CONDITIONS = ["N", "M", "static", "model", "paper"]


def update_tables(test: dict, report_md: str) -> None:
    """The evaluation tables between TABLE_START and TABLE_END: README.md's (the main conditions, the
    card's columns) and docs/evaluation.md's (the first table of the evaluation's report.md: every
    condition and column)."""
    lines = report_md.splitlines()
    first = next(i for i, ln in enumerate(lines) if ln.startswith("| condition"))
    full = []
    for ln in lines[first:]:
        if not ln.startswith("|"):
            break
        full.append(ln)
    for page, table in (
        (paths.REPO_ROOT / "README.md", report_table(test, README_CONDITIONS)),
        (paths.REPO_ROOT / "docs" / "evaluation.md", "\n".join(full)),
    ):
        text = page.read_text()
        a, b = text.index(TABLE_START), text.index(TABLE_END)
        page.write_text(text[: a + len(TABLE_START)] + "\n" + table + "\n" + text[b:])


INFERENCE_ONLY = SAMPLING_ONLY_FIELDS  # model fields training never reads (cgvu.pipeline applies them)


def ship(run: Path, kind: str, dest: Path, take_distance_cm: float | None = None) -> None:
    """Copy the run's model.pt to ``dest``, checking that its configuration is the named one. Fields
    that training never reads (the smoothing, its weight, the sampling temperature, the noise blend)
    are set to the configuration's value, so a run trained before such a field was chosen ships
    exactly what ``--config KIND`` trains now. ``take_distance_cm`` (two natural takes of one
    gesture apart in the training corpus, from the evaluation) goes into the file's info, where the
    app's steering note reads it."""
    payload = torch.load(run / "model.pt", weights_only=True)
    if take_distance_cm is not None:
        payload["info"] = json.dumps({**json.loads(payload["info"]), "take_distance_cm": round(float(take_distance_cm), 3)})
    cfg = checkpoint.config_of(payload).to_dict()  # every field, older files migrated
    want = preset(kind).to_dict()
    for section in ("model", "train"):
        for k, v in want[section].items():
            if k == "pose_dim" or cfg[section][k] == v:
                continue
            if section == "model" and k in INFERENCE_ONLY:
                print(f"{kind}: model.{k} {cfg[section][k]!r} -> {v!r} (inference only)")
                cfg[section][k] = v
            else:
                raise SystemExit(f"{run}: {section}.{k} = {cfg[section][k]!r}, but --config {kind} has {v!r}")
    payload["config"] = json.dumps(cfg, sort_keys=True)
    checkpoint.save(payload, dest)


def main(work: Path) -> None:
    assets = paths.ASSETS
    runs = work / "runs"
    test = json.loads((work / "eval_test" / "report.json").read_text())
    test8 = work / "eval_test8" / "report.json"  # the same split with 8 samples: the variety section
    variety = json.loads(test8.read_text()) if test8.is_file() else None
    take_distance = ((variety or {}).get("variety") or {}).get("take_distance_cm")
    val_path = work / "eval_val" / "report.json"
    val = json.loads(val_path.read_text()) if val_path.is_file() else None
    (assets / "ablations").mkdir(parents=True, exist_ok=True)
    losses = {name: src.read_bytes() for name, src in ablation_curves(work).items()}  # before the old ones go
    for old in (assets / "ablations").glob("*.csv"):
        old.unlink()
    curves = {name: assets / "ablations" / f"{name}.csv" for name in losses}
    for name, dest in curves.items():
        dest.write_bytes(losses[name])
    plots.loss_curves_compare(
        curves,
        assets / "ablation_curves.png",
        column="val_mse",
        title="Fig. 4: validation MSE (free-running rollout) per condition",
    )
    for kind, dest, card_path in (
        ("default", paths.DEFAULT_CHECKPOINT, assets / "MODEL_CARD.md"),
        ("paper", paths.PAPER_CHECKPOINT, assets / "PAPER_MODEL_CARD.md"),
    ):
        run = runs / kind
        assert kind in PRESETS
        ship(run, kind, dest, take_distance)
        stem = dest.stem
        hist = checkpoint.load(dest).info["history"]
        with open(assets / f"{stem}_losses.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(hist[0]))
            w.writeheader()
            w.writerows(hist)
        plots.training_curves(assets / f"{stem}_losses.csv", assets / f"{stem}_curve.png", title=f"{kind} model: training curves")
        other = _other_speech(work, kind)
        picture = None
        if variety is not None and kind == "default":  # the temperature sweep in one picture
            plot_temperature_sweep(variety, assets / f"{stem}_temperature.png", checkpoint.load(dest).config.sampling_temperature)
            picture = f"{stem}_temperature.png"
        card_path.write_text(card(kind, work, test, dest, {h: r for h, (_, r, _, _) in other.items()}, variety, picture))
        page = paths.REPO_ROOT / "docs" / "models" / f"{kind}.md"
        page.write_text(measurements_page(kind, work, val if kind == "default" else None, other))
        print(f"wrote {dest}, {card_path} and {page}")
    update_tables(test, (work / "eval_test" / "report.md").read_text())
    (assets / "ablations" / "README.md").write_text(
        "Per-epoch losses (`losses.csv` of `cgvu train`) of the Fig. 4 ablation runs in the model cards; "
        "the notebook plots them (the ablation weights are not shipped).\n"
    )


if __name__ == "__main__":
    main(Path(sys.argv[1]))
