"""Ship the default model: copy RUN/model.pt to assets/default_model.pt and write assets/MODEL_CARD.md
(with the training curve and the ablation comparison) from the run folders.

Usage: .venv/bin/python scripts/ship_default_model.py runs/default runs/ablations [CORPUS_DIR]
"""
from __future__ import annotations

import csv
import shutil
import sys
from pathlib import Path

import torch

from cgvu import checkpoint, paths, plots
from cgvu.diagnostics import free_running
from cgvu.features import preprocess

ABLATIONS = [("fc_relu", "FC-ReLU: ReLU, no states, no GAN"), ("fc_sine", "FC-sine: sine, no states, no GAN"),
             ("sine_states", "sine + states (SRRFC), no GAN"), ("full_srgan", "full SRGAN: sine + states + GAN"),
             ("full_teacher_forcing", "full SRGAN trained with pure teacher forcing (no anti-drift)")]

DECISIONS = """\
| where | the paper | our decision |
|---|---|---|
| speech window | "future audio" | frames t .. t+19 (1 s, current + 19 future frames) of log-mel and word features |
| pose window | "past poses" | the 10 previous poses (0.5 s) |
| hidden size | not given | 384 for every FC layer (fits the 2-core CPU budget; 2.5 M generator parameters) |
| sine layers | SIREN | omega_0 = 30, SIREN weight init (Sitzmann et al. 2020, sec. 3.2); the first SRRFC layer uses the first-layer init; biases keep PyTorch's default U(-1/sqrt(n), 1/sqrt(n)) |
| SRRFC (eqs. 3-6) | x.s_k, Gumbel-softmax, mixture, residual | u = sin(30(Wx+b)); alpha = softmax((u.s_k + g)/T); x_out = x + sin(u + sum_k alpha_k s_k) |
| entropy term (eq. 10) | -0.01 entropy(alpha) | entropy of the batch-mean selection per module (keeps all states in use); per-frame entropy would flatten every alpha |
| GAN term | 0.01 GAN | non-saturating BCE with logits; D sees the last 10 poses of each rollout window; G and D step every iteration |
| temperature | annealed 3 -> 0.5, sign typo | T(e) = max(0.5, 3 exp(-r e)), r = ln 6 / (0.6 E): reaches 0.5 after 60 % of the epochs |
| anti-drift | not discussed | 20-frame rollout windows, scheduled sampling of the fed-back pose (p ramps 0 -> 0.5 over 30 % of the epochs), Gaussian noise 0.05 (normalised units) on fed-back poses |
| root motion | not discussed | root orientation as a joint; root translation as the offset from the training mean root position |
| pose | 6D (first two rows) | 6D rows for all joints, fingers and legs included; Gram-Schmidt back to matrices |
| smoothing (eq. 11) | weights sum to 1.5 | symmetric 3-tap average normalised to 1: (0.25, 0.5, 0.25) over frames t-1, t, t+1 |
| words | BERT, PCA 32 | MiniLM BERT (6 layers, 384 d, offline) mean-pooled per word; PCA 32 fitted on the training words; zero vector where no word |
| epochs | 500 | 100 on 1.1 h of SeG-built data (2 CPU cores); an epoch = one pass over the phase-0 training frames |
| data augmentation | - | the 3 phase-shifted 20 fps copies of each 60 fps training recording |
| sampling temperature | - | default 0.5 (the final training temperature); adjustable per request |
"""


def main(run: Path, ablations: Path, corpus: Path | None = None) -> None:
    assets = paths.ASSETS
    assets.mkdir(exist_ok=True)
    model = checkpoint.load(run / "model.pt")
    shutil.copyfile(run / "model.pt", assets / "default_model.pt")
    plots.training_curves(run / "losses.csv", assets / "default_model_curve.png", title="default model: training curves")
    rows = list(csv.DictReader(open(run / "losses.csv")))
    info = model.info
    corpus = corpus or Path(".cache/corpus_seg")
    fs = preprocess(corpus, progress=False)
    abl_rows = []
    curves = {}
    for name, desc in ABLATIONS:
        p = ablations / name / "model.pt"
        if not p.is_file():
            abl_rows.append(f"| {name} | {desc} | not trained | | | | |")
            continue
        m = checkpoint.load(p)
        hist = m.info["history"]
        (assets / "ablations").mkdir(exist_ok=True)
        shutil.copyfile(ablations / name / "losses.csv", assets / "ablations" / f"{name}.csv")
        fr = free_running(m, fs, "val", horizon=200)
        curves[name] = ablations / name / "losses.csv"
        abl_rows.append(f"| {name} | {desc} | {len(hist)} | {hist[-1]['val_mse']:.4f} | {fr['mse_first_20']:.3f} | "
                        f"{fr['mse_horizon']:.3f} | {fr['speed_ratio']:.2f} |")
    fr_default = free_running(model, fs, "val", horizon=200)
    if curves:
        plots.loss_curves_compare(curves, assets / "ablation_curves.png", column="val_mse",
                                  title="validation MSE (20-frame free-running rollout) per ablation")
    sel = [r for r in rows if int(r["epoch"]) in (1, 5, 10, 25, 50, 75, 100) or r is rows[-1]]
    curve_table = "\n".join(f"| {r['epoch']} | {float(r['train_mse']):.4f} | {float(r['val_mse']):.4f} | "
                            f"{float(r['entropy']):.3f} | {float(r['d_loss']):.3f} | {float(r['temperature']):.2f} |"
                            for r in sel)
    fps = [float(r["frames_per_s"]) for r in rows]
    n_params = sum(v.numel() for v in torch.load(run / "model.pt", weights_only=True)["generator"].values())
    splits = info.get("splits", {})
    build = info.get("corpus_build", {})
    card = f"""# Model card: cgvu default model (`assets/default_model.pt`)

**License: non-commercial research use only.** The weights were trained on motion capture from the
MOCCA Semantic Gesture dataset (SeG; Zhang et al., "Semantic Gesticulator", ACM TOG 43(4), 2024),
released under the MOCCA non-commercial research license, which forbids redistributing the data.
The weights inherit that restriction: research, non-commercial use only. The data itself is not in
this repository; `scripts/train_default.sh` rebuilds everything from the official release.

## What it is
The CGVU generator (Pang, Joo, Komura, Shiratori, GENEA Challenge 2020): an autoregressive network
(tanh FC, 5 state-regularised residual FC modules with 5 learnable states each, FC out; sine
activations) that maps 1 s of upcoming speech (27-band log-mel + 32-d contextual word features)
and the 10 previous poses to the next pose, at 20 fps, trained with MSE - 0.01 entropy + 0.01 GAN.
Output: the SeG skeleton (51 joints, fingers and legs), per-joint 6D rotations plus root offset;
{n_params / 1e6:.2f} M generator parameters; checkpoint format version {checkpoint.FORMAT_VERSION}.

## Training data
A corpus built from SeG by `python -m cgvu build-corpus seg` (`cgvu/corpus/seg.py`): each of the
544 takes (208 semantic gesture labels, one male performer) paired with espeak-ng speech of its
label's example sentence, joined into recordings of about a minute with pauses and blends.
Training split: {splits.get('train', {}).get('recordings')} recordings, {splits.get('train', {}).get('minutes')} min
(every training take twice, with two different voices); validation {splits.get('val', {}).get('recordings')}
recordings ({splits.get('val', {}).get('minutes')} min); test {splits.get('test', {}).get('recordings')} recordings
({splits.get('test', {}).get('minutes')} min, held-out takes and a voice never used in training).
Word timings by forced alignment (pocketsphinx) of every synthesized clip; alignment success
{build.get('alignment_success_rate', 'n/a')}.

Limits this data implies: the speech is synthetic and each sentence accompanies one isolated
semantic gesture, so the model learns "a sentence about X goes with gesture X", not natural
conversational beat gestures; one performer; 1.1 h instead of Trinity's 4 h.

## Training
`bash scripts/train_default.sh` (one command: corpus, default model, ablations, this card).
{len(rows)} epochs, batch 64 windows x 20 frames, AdamW lr 5e-5 (G) / 1e-5 (D), weight decay 1e-4,
seed 0, CPU, one thread per process. Throughput: median {sorted(fps)[len(fps) // 2]:.0f} training
frames per second (one thread, with other jobs on the machine).

![training curve](default_model_curve.png)

| epoch | train MSE | val MSE | entropy | D loss | temperature |
|---|---|---|---|---|---|
{curve_table}

Validation MSE is the error of 20-frame free-running rollouts from the true past on held-out
takes, in normalised pose units. Free-running 10 s rollouts on the validation recordings:
MSE over the first 20 frames {fr_default['mse_first_20']:.3f}, over 200 frames {fr_default['mse_horizon']:.3f},
joint speed {fr_default['speed_ratio']:.2f} x natural.

## Ablations (paper Fig. 4) and the anti-drift measurement
Each condition trained with the same short budget (25 epochs of 20 steps, `scripts/train_ablations.sh`),
same data and seed. Columns: epochs, final validation MSE (20-frame rollout), free-running 10 s
rollouts from the true past at every 5th second of the validation recordings ({fr_default['windows']} windows;
MSE over the first 20 and all 200 frames, mean joint speed relative to natural motion).

| run | condition | epochs | val MSE | MSE 20 | MSE 200 | speed ratio |
|---|---|---|---|---|---|---|
{chr(10).join(abl_rows)}
| baseline | hold the last true pose (no motion at all) | - | - | {fr_default['hold_mse_first_20']:.3f} | {fr_default['hold_mse_horizon']:.3f} | 0.00 |

MSE rewards the mean of the possible motions, so a stochastic gesture model is not expected to
beat holding still on it; the speed ratio shows whether motion is alive (1 = as fast as natural)
and the drift shows in MSE 200 against MSE 20.

![ablation curves](ablation_curves.png)

## Decisions where the paper is silent or has a typo
{DECISIONS}
"""
    (assets / "MODEL_CARD.md").write_text(card)
    (assets / "ablations").mkdir(exist_ok=True)
    (assets / "ablations" / "README.md").write_text(
        "Per-epoch losses (`losses.csv` of `cgvu train`) of the ablation runs in the model card; "
        "the notebook plots them (the ablation weights are not shipped).\n")
    shutil.copyfile(run / "losses.csv", assets / "default_model_losses.csv")
    print(f"wrote {assets / 'default_model.pt'} and {assets / 'MODEL_CARD.md'}")


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3]) if len(sys.argv) > 3 else None)
