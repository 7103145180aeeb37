"""Free-running diagnostics of a trained model on held-out recordings: how far long autoregressive
rollouts drift from the natural motion, and whether they freeze or jitter.

Used by the model card to show that the anti-drift training (scheduled sampling + noise on the
fed-back poses, see ``cgvu.train``) helps compared with pure teacher forcing.
"""

from __future__ import annotations

import numpy as np
import torch

from cgvu.checkpoint import LoadedModel
from cgvu.features import FeatureSet
from cgvu.layers import gumbel_noise
from cgvu.model import effective_noise_blend
from cgvu.skeleton import forward_kinematics
from cgvu.timeline import FPS, frame_span, pad_speech


def free_running(
    model: LoadedModel, fs: FeatureSet, split: str = "val", horizon: int = 200, seed: int = 0, stride: int = 100
) -> dict:
    """Roll the model out for ``horizon`` frames (10 s) from the true past poses at every
    ``stride``-th frame of every ``split`` recording (phase 0), with the recording's own speech.

    Returns pose MSE in normalised units over the first 20 frames and over the whole horizon, the
    same for the baseline that holds the true start pose (a model that has learnt nothing about
    motion but does not drift scores this), and the ratio of generated to natural mean joint speed
    (1 = natural; near 0 = frozen)."""
    mc = model.config.model
    seqs = [s for s in fs.split(split) if s.phase == 0 and s.n_frames >= horizon]
    if not seqs:
        raise ValueError(f"no {split} recording has {horizon} frames")
    Fw, P = mc.future_frames, mc.past_frames
    sil = model.norm.silence_mel
    # every window of `horizon` frames starting at a multiple of `stride` frames in each recording
    wins = [(s, t0) for s in seqs for t0 in range(0, s.n_frames - horizon + 1, stride)]
    wf = {id(s): s.words_for(mc) for s in seqs}
    mel = {id(s): model.norm.speech_mel(s.mel, mc.mel_norm) for s in seqs}  # whole recordings: "recording" needs them
    padded = [pad_speech(mel[id(s)][t0 : t0 + horizon], wf[id(s)][t0 : t0 + horizon], Fw, sil) for s, t0 in wins]
    a = np.stack([p[0] for p in padded])
    w = np.stack([p[1] for p in padded])
    nat = np.stack([model.norm.pose(s.pose[t0 : t0 + horizon]) for s, t0 in wins])  # (B, T, D)
    past = np.stack(
        [
            model.norm.pose(s.pose[max(0, t0 - P) : t0]) if t0 >= P else np.repeat(nat[k, :1], P, axis=0)
            for k, (s, t0) in enumerate(wins)
        ]
    )
    C = mc.word_context
    before = np.zeros((len(wins), C, w.shape[2]), np.float32)  # the words before each window (none before t = 0)
    for k, (s, t0) in enumerate(wins):
        got = wf[id(s)][max(0, t0 - C) : t0]
        before[k, C - len(got) :] = got
    gum = gumbel_noise((len(wins), horizon, mc.n_modules, mc.n_states), torch.Generator().manual_seed(seed))
    with torch.inference_mode():
        pred, _ = model.generator.rollout(
            torch.as_tensor(a, dtype=torch.float32),
            torch.as_tensor(w, dtype=torch.float32),
            torch.as_tensor(past, dtype=torch.float32),
            horizon,
            model.config.train.temp_end,
            gumbel=gum if mc.use_states else None,
            words_before=torch.as_tensor(before),
            noise_blend=effective_noise_blend(mc),
        )
    pred = pred.numpy()
    err = (pred - nat) ** 2
    speeds = []
    for poses in (pred, nat):
        raw = model.norm.pose_inv(poses.astype(np.float64))
        root, rot = model.codec.decode(raw)
        pos = np.stack([forward_kinematics(model.skeleton, root[b], rot[b]) for b in range(len(wins))])
        speeds.append(np.linalg.norm(np.diff(pos, axis=1), axis=-1).mean())
    hold = (nat - past[:, -1:]) ** 2  # baseline: hold the last true pose for the whole horizon
    return {
        "recordings": len(seqs),
        "windows": len(wins),
        "horizon_frames": horizon,
        "mse_first_20": float(err[:, :20].mean()),
        "mse_horizon": float(err.mean()),
        "speed_ratio": float(speeds[0] / speeds[1]),
        "hold_mse_first_20": float(hold[:, :20].mean()),
        "hold_mse_horizon": float(hold.mean()),
    }


def steering_effect(plain, forced, force, fps: float = FPS) -> dict:
    """How much forcing a state changed one sample: ``plain`` and ``forced`` are the same sample
    (same seed) without and with ``force`` (a ForceState), each a pipeline Sample.

    Returns ``share`` (the forced state's mean alpha in its module over the forced frames),
    ``changed_from_s`` (first frame whose mean joint distance exceeds 1e-3 cm, None when none does),
    ``mean_cm`` (mean joint distance over the changed frames) and ``max_cm``."""
    d = np.linalg.norm(plain.positions - forced.positions, axis=-1).mean(-1)  # (T,) cm
    changed = np.flatnonzero(d > 1e-3)
    a = forced.alpha[force.module]  # (T, K)
    f0, f1 = frame_span(force.start_s, force.end_s, fps)
    share = float(a[f0:f1, force.state].mean()) if f1 > f0 else float("nan")
    return {
        "share": share,
        "changed_from_s": float(changed[0] / fps) if changed.size else None,
        "mean_cm": float(d[changed].mean()) if changed.size else 0.0,
        "max_cm": float(d.max()),
    }
