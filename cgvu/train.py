"""Training (paper sec. 3.4, 4.1): train(corpus, out_dir, config) and its resumable loop.

Loss (paper eq. 9): L = MSE - lambda_1 * H(alpha) + lambda_2 * L_GAN, lambda_1 = lambda_2 = 0.01.
Readings and decisions: ``DECISIONS`` below (the model card lists them).

Reproducibility: all randomness (model init, windows, Gumbel noise, pose noise, scheduled sampling)
comes from ``torch.Generator`` objects seeded by ``train.seed``, on the CPU; their state is saved in
the training checkpoint, so ``--resume`` continues exactly where an uninterrupted run would be.
Data parallel: under ``torchrun`` every rank draws the same global batch and computes its slice;
gradients are averaged with ``all_reduce`` (gloo on CPU, nccl on GPU), so N processes compute what
one process computes on the whole batch.
"""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F

from cgvu import checkpoint as ckpt
from cgvu import train_forward
from cgvu.config import Config, ModelConfig, TrainConfig
from cgvu.errors import ConfigError, UserError
from cgvu.features import FeatureSet, preprocess
from cgvu.io import atomic_path
from cgvu.model import Discriminator, Draws, Feedback, Generator, Speech
from cgvu.representation import pose_dim
from cgvu.timeline import FPS, pad_speech, speech_padding

# Where the paper is silent or ambiguous, what this module does (each model card shows this list)
DECISIONS = """\
* H(alpha) (``train.entropy``): "per_alpha", the paper's, is the entropy of every selection alpha
  (each frame, each module), averaged; "marginal" (a switch) is the entropy of the batch-mean alpha
  per module, which keeps all states in use without flattening each frame's selection.
* L_GAN is the non-saturating GAN loss with logits (BCE); G and D are updated every iteration.
  The discriminator sees the last ``disc_frames`` poses of each window (real vs generated).
* Temperature: T(e) = max(0.5, 3 exp(-0.1 e)) for 0-based epoch e (paper sec. 4.1; the printed
  positive exponent, which would raise the temperature, is a sign typo; the rate is the paper's).
* Exposure bias: the paper describes teacher forcing (every fed-back pose is the true one), which
  is what its configuration does; all ``rollout`` frames of a window are then computed in one batch
  (``cgvu.train_forward.teacher_forced``). Switches, each measured in the model card: scheduled sampling of
  the fed-back pose (``sched_sampling_max``; the window is then rolled out frame by frame, or with
  ``sched_sampling_passes`` > 0 predicted in that many parallel passes), Gaussian
  noise on fed-back poses (``past_noise_std``), past-pose dropout (``past_dropout``, Gesticulator's
  remedy for a model that copies its past), a velocity loss (``lambda_velocity``) and an
  acceleration loss (``lambda_acceleration``).
* The model file holds the last step's generator weights, as the paper's training ends. Switch:
  ``ema_decay`` > 0 ships an exponential moving average of them over the steps instead
  (Polyak averaging; training runs on the raw weights, which the training checkpoint keeps for
  ``--resume``; validation scores the average).
* An epoch is one pass over the training frames at phase 0 (the phase-shifted 20 fps copies are
  extra samples, not extra epoch length); the batch holds ``batch_size`` windows.
"""

log = logging.getLogger(__name__)

TRAIN_FORMAT = "cgvu-train"
CSV_FIELDS = [
    "epoch",
    "train_loss",
    "train_mse",
    "entropy",
    "g_adv",
    "d_loss",
    "val_mse",
    "temperature",
    "sched_sampling",
    "frames_per_s",
    "seconds",
]


def temperature_at(epoch: int, cfg) -> float:
    """Gumbel temperature for 0-based ``epoch`` (see the module docstring)."""
    return max(cfg.temp_end, cfg.temp_start * math.exp(-cfg.temp_rate * epoch))


def sched_sampling_at(epoch: int, cfg) -> float:
    """Probability of feeding the model its own past poses at ``epoch``: ramps linearly to train.sched_sampling_max."""
    ramp = max(1e-9, cfg.sched_sampling_warmup * cfg.epochs)
    return cfg.sched_sampling_max * min(1.0, epoch / ramp)


@dataclass
class Windows:
    """Training sequences as flat, padded, normalised tensors, gathered by index arithmetic.

    audio/words: per sequence C frames of no word (words only: ModelConfig.word_context), its T
                 frames, then F-1 padding frames (silence / no word)
    pose:        per sequence P copies of its first pose, then its T frames
    """

    audio: torch.Tensor  # (N_a, 27)
    words: torch.Tensor  # (N_w, 32)
    pose: torch.Tensor  # (N_p, D)
    seq_audio_start: torch.Tensor  # (S,)
    seq_pose_start: torch.Tensor  # (S,)
    win_seq: torch.Tensor  # (W,) sequence of each valid window start
    win_t0: torch.Tensor  # (W,) first predicted frame of each window
    frames_phase0: int
    seq_word_start: torch.Tensor | None = None  # (S,); None: as seq_audio_start (no word context)
    word_context: int = 0

    def gather(self, idx: torch.Tensor, L: int, P: int, Fw: int):
        """Window indices (B,) -> audio (B, L+F-1, 27), words (B, C+L+F-1, 32: the C context frames
        first), past (B, P, D), target (B, L, D)."""
        s, t0 = self.win_seq[idx], self.win_t0[idx]
        a_idx = (self.seq_audio_start[s] + t0)[:, None] + torch.arange(L + Fw - 1)
        w0 = self.seq_audio_start if self.seq_word_start is None else self.seq_word_start
        w_idx = (w0[s] + t0)[:, None] + torch.arange(self.word_context + L + Fw - 1)
        p_idx = (self.seq_pose_start[s] + t0)[:, None] + torch.arange(P + L)
        poses = self.pose[p_idx]
        return self.audio[a_idx], self.words[w_idx], poses[:, :P], poses[:, P:]


def build_windows(fs: FeatureSet, split: str, mcfg: ModelConfig, L: int) -> Windows:
    """The ``split``'s sequences of at least ``L`` frames as :class:`Windows` of rollout length ``L`` (frames).
    Raises ConfigError when no recording is long enough."""
    seqs = [s for s in fs.split(split) if s.n_frames >= L]
    if not seqs:
        raise ConfigError(f"no {split} recording has at least {L} frames (train.rollout); lower train.rollout")
    P, Fw, C = mcfg.past_frames, mcfg.future_frames, mcfg.word_context
    sil = fs.norm.silence_mel
    audio, words, pose, a0, w0, p0, ws, wt = [], [], [], [], [], [], [], []
    na = nw = npose = 0
    for k, s in enumerate(seqs):
        mel, wf = pad_speech(fs.norm.speech_mel(s.mel, mcfg.mel_norm), s.words_for(mcfg), Fw, sil)
        audio.append(mel)
        words.append(np.concatenate([np.zeros((C, wf.shape[1]), wf.dtype), wf]))  # no word before the start
        pn = fs.norm.pose(s.pose)
        pose.append(np.concatenate([np.repeat(pn[:1], P, 0), pn]))
        a0.append(na)
        w0.append(nw)
        p0.append(npose)
        na += s.n_frames + speech_padding(Fw)
        nw += C + s.n_frames + speech_padding(Fw)
        npose += s.n_frames + P
        n_win = s.n_frames - L + 1
        ws.append(np.full(n_win, k))
        wt.append(np.arange(n_win))
    T = lambda x: torch.as_tensor(np.concatenate(x), dtype=torch.float32)  # noqa: E731
    Ix = lambda x: torch.as_tensor(np.asarray(x), dtype=torch.long)  # noqa: E731
    return Windows(
        T(audio),
        T(words),
        T(pose),
        Ix(a0),
        Ix(p0),
        torch.as_tensor(np.concatenate(ws)),
        torch.as_tensor(np.concatenate(wt)),
        sum(s.n_frames for s in seqs if s.phase == 0),
        Ix(w0),
        C,
    )


class TrainingDiverged(UserError, RuntimeError):
    """An epoch's loss or validation MSE was not finite; the last good checkpoint is kept."""


def _dist():
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        return dist, dist.get_rank(), dist.get_world_size()
    return None, 0, 1


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("train.device=cuda but no CUDA device is available; use train.device=cpu or auto")
    return torch.device(name)


def native_bf16() -> bool:
    """Whether this CPU multiplies bfloat16 matrices in hardware (AMX or AVX-512-BF16)."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def _entropy(alpha: torch.Tensor, kind: str, dist) -> torch.Tensor:
    """alpha (B, L, M, K) -> the entropy term of eq. 9 (see the module docstring).

    "per_alpha": mean over batch, frames and modules of H(alpha) (a mean, so data-parallel ranks
    average to the global value with the gradients); "marginal": mean over modules of H(mean alpha),
    the mean taken over the *global* batch."""
    if kind == "per_alpha":
        return -(alpha * torch.log(alpha.clamp_min(1e-12))).sum(-1).mean()
    if kind != "marginal":
        raise ConfigError(f"train.entropy must be 'per_alpha' or 'marginal', got {kind!r}")
    p = alpha.mean(dim=(0, 1))  # (M, K)
    if dist is not None:
        import torch.distributed.nn.functional as dnn

        p = dnn.all_reduce(p) / dist.get_world_size()
    return -(p * torch.log(p.clamp_min(1e-12))).sum(-1).mean()


class _RoomSimulator:
    """train.audio_room: a fraction of the training windows' speech heard in a room over a noise
    floor, made on the normalised log-mel windows (B, T, bands) in the power domain.

    Per window (drawn from the trainer's generator): whether it is heard so (probability
    ``audio_room``), a reverberation time RT60 uniform in 0-``room_rt60_max`` s, a noise item of
    :func:`cgvu.speech.noise.noise_bank` (colours 1 / f**beta, beta 0-2) at a random start, and a
    signal-to-noise ratio uniform in ``room_snr_db_min``-``room_snr_db_max`` dB against the
    training speech's mean band power. The room: each frame's band power plus its past frames'
    decaying by 60 dB over RT60 (a tail of ``ROOM_TAIL_AMPLITUDE ** 2`` of the direct energy, as
    :func:`cgvu.speech.noise.room_response`), the window's mean power kept; the frames before the
    window are taken as its first. Then ``log(exp(speech) + exp(noise))``: the expected log-mel of
    independent speech and noise. Decision: the tail is at most ``TAIL_FRAMES`` (0.8 s) long."""

    BANK_ITEMS, BANK_SECONDS, TAIL_FRAMES = 8, 30.0, 16
    # The training speech's level from its band means (exp of a mean log-power) sits below the
    # level a signal-to-noise ratio is measured against on the waveform (the voiced samples' RMS,
    # cgvu.speech.noise.speech_level): measured on six training recordings, the noise of this
    # simulation at SNR s reached the network as cgvu.speech.noise.noisy's at s + LEVEL_DB did
    # (mean normalised log-mel 0.46 / 0.72 / 1.02 at 30 / 20 / 10 dB on the waveform).
    LEVEL_DB = 20.0

    def __init__(self, norm, tc: TrainConfig):
        from cgvu.speech import noise

        self.p, self.snr, self.rt60_max = tc.audio_room, (tc.room_snr_db_min, tc.room_snr_db_max), tc.room_rt60_max
        self.tail_energy = noise.ROOM_TAIL_AMPLITUDE**2
        bank = noise.noise_bank(self.BANK_ITEMS, self.BANK_SECONDS, np.random.default_rng(tc.seed + 3))
        ref = norm.mel_speech_mean if norm.mel_speech_mean is not None else norm.mel_mean
        gain = float(np.log(np.mean(np.exp(np.asarray(ref, np.float64)))) - np.log(np.mean(np.exp(bank.astype(np.float64)))))
        gain += self.LEVEL_DB * np.log(10.0) / 10.0
        self.bank = torch.from_numpy(bank + np.float32(gain))  # unit-SNR noise (0 dB) in raw log-mel
        self.mu = torch.as_tensor(norm.mel_mean, dtype=torch.float32)
        self.sd = torch.as_tensor(norm.mel_std, dtype=torch.float32)

    def __call__(self, audio: torch.Tensor, g: torch.Generator) -> torch.Tensor:
        B, T, _ = audio.shape
        n_items, n_bank = self.bank.shape[:2]
        if T > n_bank:
            raise ValueError(f"speech windows of {T} frames are longer than the noise bank ({n_bank})")
        on = torch.rand(B, generator=g) < self.p
        rt60 = torch.rand(B, generator=g) * self.rt60_max
        item = torch.randint(n_items, (B,), generator=g)
        start = torch.randint(n_bank - T + 1, (B,), generator=g)
        snr = self.snr[0] + torch.rand(B, generator=g) * (self.snr[1] - self.snr[0])
        power = torch.exp(audio * self.sd + self.mu)  # (B, T, bands)
        # the room: kernel (B, K+1) = direct 1, then a**k scaled to the tail's energy; a = energy decay per frame
        K = self.TAIL_FRAMES
        a = torch.where(rt60 > 0, 10.0 ** (-6.0 / (FPS * rt60.clamp_min(1e-6))), torch.zeros(()))
        tail = a[:, None] ** torch.arange(1, K + 1)
        tail = tail * (self.tail_energy / tail.sum(1, keepdim=True).clamp_min(1e-12))  # zeros without a room
        kernel = torch.cat([tail.flip(1), torch.ones(B, 1)], 1)  # oldest frame first
        padded = torch.cat([power[:, :1].expand(B, K, -1), power], 1)  # (B, T+K, bands)
        wet = (padded.unfold(1, K + 1, 1) * kernel[:, None, None, :]).sum(-1)  # (B, T, bands)
        wet = wet * (power.mean((1, 2), keepdim=True) / wet.mean((1, 2), keepdim=True))
        frames = start[:, None] + torch.arange(T)
        noise = self.bank[item[:, None], frames] - (snr * (np.log(10.0) / 10.0))[:, None, None]
        heard = (torch.logaddexp(torch.log(wet), noise) - self.mu) / self.sd
        return torch.where(on[:, None, None], heard, audio)


class Trainer:
    """Holds models, optimisers and RNG; ``run`` trains epoch by epoch and checkpoints."""

    def __init__(self, fs: FeatureSet, cfg: Config, out_dir: Path, info: dict):
        self.dist, self.rank, self.world = _dist()
        self.fs, self.out_dir, self.info = fs, out_dir, info
        D = pose_dim(fs.skeleton)
        if cfg.model.pose_dim not in (0, D):
            raise ConfigError(f"model.pose_dim {cfg.model.pose_dim} does not fit the corpus skeleton ({D})")
        self.cfg = Config(model=ModelConfig(**{**cfg.model.__dict__, "pose_dim": D}), train=cfg.train)
        tc, mc = self.cfg.train, self.cfg.model
        # each field's type and range is checked where the configuration is made (cgvu.config);
        # here what depends on several fields, the data or the processes
        if tc.rollout < mc.disc_frames:
            raise ConfigError(f"train.rollout ({tc.rollout}) must be >= model.disc_frames ({mc.disc_frames})")
        if tc.lambda_acceleration > 0 and mc.past_frames < 2:
            raise ConfigError(f"train.lambda_acceleration needs model.past_frames >= 2 (got {mc.past_frames})")
        if tc.batch_size % self.world:
            raise ConfigError(f"train.batch_size {tc.batch_size} must divide by the number of processes {self.world}")
        self.device = _device(tc.device)
        torch.manual_seed(tc.seed)  # model init only; everything else uses self.rng
        self.G = Generator(self.cfg.model).to(self.device)
        self.D = Discriminator(self.cfg.model).to(self.device)
        if tc.drops_all_past:
            # Every frame's past poses are dropped (zeros), so the input layer's weights on them never
            # receive a gradient and would stay at their random initial values, which inference (fed
            # the model's own poses) would then read. Zeroed here, the training is the same bit for
            # bit (those inputs are zeros either way) and the model file computes, at inference,
            # exactly the function that was fitted: a speech-driven model that ignores its past (the
            # validation rollouts, fed true past poses, read the zeros as well).
            self.G.forget_past()
        fused = {"fused": True} if tc.fused_optimizer else {}  # else torch's default (a loop over the parameters)
        self.opt_g = torch.optim.AdamW(self.G.parameters(), lr=tc.lr_g, weight_decay=tc.weight_decay, **fused)
        self.opt_d = torch.optim.AdamW(self.D.parameters(), lr=tc.lr_d, weight_decay=tc.weight_decay, **fused)
        self.rng = torch.Generator().manual_seed(tc.seed + 1)
        # the averaged generator (train.ema_decay): one copy of every parameter, updated after each step
        self.ema = [p.detach().clone() for p in self.G.parameters()] if tc.ema_decay > 0 else None
        self.ema_steps = 0
        if tc.bf16 and self.device.type == "cpu" and not native_bf16():
            log.warning(
                "train.bf16: this CPU has no bfloat16 matrix unit (AMX / AVX-512-BF16); torch emulates it, "
                "far slower (measured on an AVX2 CPU: 140 frames/s against 5,700 in float32); set train.bf16=false"
            )
        self.room = _RoomSimulator(fs.norm, tc) if tc.audio_room > 0 else None
        self.train_w = build_windows(fs, "train", mc, tc.rollout)
        self.val_w = build_windows(fs, "val", mc, tc.rollout) if fs.split("val") else None
        self.epoch = 0
        self.saved_epoch = 0  # the epoch the files in out_dir hold (save, restore)
        self.history: list[dict] = []
        if self.val_w is not None:  # fixed validation windows and Gumbel noise
            g = torch.Generator().manual_seed(tc.seed + 2)
            self.val_idx = torch.randint(len(self.val_w.win_seq), (tc.val_windows,), generator=g)
            self.val_gumbel = self._gumbel((tc.val_windows, tc.rollout), g)

    # -- randomness ---------------------------------------------------------------------------
    def _gumbel(self, lead: tuple, g: torch.Generator) -> torch.Tensor:
        from cgvu.layers import gumbel_noise

        mc = self.cfg.model
        return gumbel_noise((*lead, mc.n_modules, mc.n_states), g)

    @property
    def steps_per_epoch(self) -> int:
        """Optimiser steps per epoch: train.steps_per_epoch, or enough batches to cover the phase-0 frames once."""
        tc = self.cfg.train
        return tc.steps_per_epoch or max(1, self.train_w.frames_phase0 // (tc.batch_size * tc.rollout))

    def _slice(self, x: torch.Tensor) -> torch.Tensor:
        n = x.shape[0] // self.world
        return x[self.rank * n : (self.rank + 1) * n].to(self.device)

    # -- one step -----------------------------------------------------------------------------
    def step(self, temperature: float, p_ss: float) -> dict:
        """One optimiser step on a random batch of windows (and the discriminator's, with train.use_gan); returns its losses."""
        tc, mc = self.cfg.train, self.cfg.model
        B, L = tc.batch_size, tc.rollout
        idx = torch.randint(len(self.train_w.win_seq), (B,), generator=self.rng)
        gumbel = self._gumbel((B, L), self.rng)
        noise = torch.randn((B, L, mc.pose_dim), generator=self.rng) * tc.past_noise_std
        teacher = torch.rand((B, L), generator=self.rng) >= p_ss
        mask = torch.rand((B, L), generator=self.rng) < tc.past_dropout if tc.past_dropout > 0 else None
        audio, words, past, target = self.train_w.gather(idx, L, mc.past_frames, mc.future_frames)
        audio = self._augment_speech(audio)
        audio, words, past, target = (self._slice(x) for x in (audio, words, past, target))
        before, words = words[:, : mc.word_context], words[:, mc.word_context :]
        gumbel, noise, teacher = self._slice(gumbel), self._slice(noise), self._slice(teacher)
        mask = None if mask is None else self._slice(mask)
        gumbel = gumbel if mc.use_states else None
        more = None  # train.variety_draws: the other K - 1 draws of every window (drawn only when on)
        if self.variety_on:
            more = self._gumbel((tc.variety_draws - 1, B, L), self.rng)
            n = B // self.world
            more = more[:, self.rank * n : (self.rank + 1) * n].to(self.device)
        self.G.train()
        with self._autocast():
            if more is not None and tc.variety_grad == "closest":  # score the K draws, then run the closest
                window = (audio, words, past, target, before, gumbel, noise, teacher, mask)
                gumbel, more = self._closest_draw(*window, temperature, more), None
            g_loss, out, pred = self._generator_loss(
                audio, words, past, target, before, gumbel, noise, teacher, mask, temperature, more
            )
        if tc.use_gan:
            g_adv, d_loss = self._adversarial(target, pred, torch.cat([audio, words], dim=-1) if mc.disc_speech else None)
            g_loss = g_loss + tc.lambda_gan * g_adv
            out.update(g_adv=g_adv.item(), d_loss=d_loss)
        self.opt_g.zero_grad(set_to_none=True)
        g_loss.backward()
        self._reduce_grads(self.G)
        self.opt_g.step()
        self._update_ema()
        out["loss"] = g_loss.item()
        return out

    def _adversarial(self, target: torch.Tensor, pred: torch.Tensor, speech: torch.Tensor | None):
        """The discriminator's step on the last ``disc_frames`` poses of each window, real against
        generated (every draw's with K draws), then the generator's adversarial term: (g_adv, d_loss).
        With model.disc_speech it reads the speech those poses were made from (``speech``: the
        window's log-mel and word features), and real motion with another window's speech is fake
        too (weighted as the generated, so real and fake count alike)."""
        mc, L = self.cfg.model, target.shape[1]
        real, fake = target[:, -mc.disc_frames :], pred[:, -mc.disc_frames :]
        heard = heard_fake = None
        if mc.disc_speech:
            heard = speech[:, L - mc.disc_frames : L + mc.future_frames - 1]
            heard_fake = heard.repeat(fake.shape[0] // real.shape[0], 1, 1)  # K draws: draw-major, as pred
        bce = F.binary_cross_entropy_with_logits
        with self._autocast():
            d_real, d_fake = self.D(real, heard), self.D(fake.detach(), heard_fake)
            loss_real, loss_fake = bce(d_real, torch.ones_like(d_real)), bce(d_fake, torch.zeros_like(d_fake))
            if mc.disc_speech and real.shape[0] > 1:  # the next window's speech (in a random batch rarely the same sentence)
                d_wrong = self.D(real, heard.roll(1, dims=0))
                d_loss = loss_real + (loss_fake + bce(d_wrong, torch.zeros_like(d_wrong))) / 2
            else:
                d_loss = loss_real + loss_fake
        self.opt_d.zero_grad(set_to_none=True)
        d_loss.backward()
        self._reduce_grads(self.D)
        self.opt_d.step()
        with self._autocast():
            g_fake = self.D(fake, heard_fake)
            return bce(g_fake, torch.ones_like(g_fake)), d_loss.item()

    def _augment_speech(self, audio: torch.Tensor) -> torch.Tensor:
        """The speech augmentation of the step's windows (train.audio_room, audio_offset_std, audio_noise_std):
        drawn for the whole batch before it is split between processes (every process draws the
        same), and only when on, so a run without it draws what it always drew."""
        tc = self.cfg.train
        if self.room is not None:  # the recording's conditions first, then the voice's (below)
            audio = self.room(audio, self.rng)
        if tc.audio_offset_std > 0:
            audio = audio + torch.randn((audio.shape[0], 1, audio.shape[2]), generator=self.rng) * tc.audio_offset_std
        if tc.audio_noise_std > 0:
            audio = audio + torch.randn(audio.shape, generator=self.rng) * tc.audio_noise_std
        return audio

    def _autocast(self):
        """bfloat16 autocast with train.bf16 (the forward; each backward runs in its forward's dtypes)."""
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.cfg.train.bf16)

    @property
    def variety_on(self) -> bool:
        """The variety loss counts in this epoch (train.variety_draws > 1, from train.variety_from_epoch on)."""
        tc = self.cfg.train
        return tc.variety_draws > 1 and self.cfg.model.use_states and self.epoch >= tc.variety_from_epoch

    def _forward(self, speech: Speech, past, fb: Feedback, temperature: float, gumbel):
        """The generator over the training windows as the step's feedback asks: (pred, alpha)."""
        tc = self.cfg.train
        if bool(fb.teacher.all()):  # teacher forcing: every frame of the window in one batch
            return train_forward.teacher_forced(self.G, speech, past, fb, temperature, gumbel)
        if tc.sched_sampling_passes > 0:  # parallel scheduled sampling (a switch)
            return train_forward.parallel_sampled(self.G, speech, past, fb, temperature, tc.sched_sampling_passes, gumbel)
        # scheduled sampling frame by frame: the paper's loop, with the feedback
        return self.G.rollout(speech, past, tc.rollout, Draws(temperature, gumbel=gumbel), fb)

    @staticmethod
    def _per_draw(k: int, *xs):
        """Each tensor repeated once per draw along the batch, draw-major (row d B + b is window b's
        draw d); None stays None."""
        return tuple(None if x is None else x.repeat(k, *(1,) * (x.dim() - 1)) for x in xs)

    @torch.no_grad()
    def _closest_draw(self, audio, words, past, target, before, gumbel, noise, teacher, mask, temperature, more):
        """train.variety_grad = "closest": the K draws of every window scored in one batch without
        the gradient; returns each window's closest draw (B, L, M, K), the one its pose losses would
        count under "all"."""
        k, B = 1 + more.shape[0], target.shape[0]
        draws = torch.cat([gumbel[None], more])
        audio, words, before, past, target, noise, teacher, mask = self._per_draw(
            k, audio, words, before, past, target, noise, teacher, mask
        )
        fb = Feedback(target, teacher, noise if self.cfg.train.past_noise_std > 0 else None, mask)
        pred, _ = self._forward(Speech(audio, words, before), past, fb, temperature, draws.flatten(0, 1))
        err = (pred.float() - target).pow(2).mean(dim=(1, 2)).view(k, B)
        return draws[err.argmin(dim=0), torch.arange(B, device=draws.device)]

    def _generator_loss(self, audio, words, past, target, before, gumbel, noise, teacher, mask, temperature, more=None):
        """The generator's forward over the window and its loss without the GAN term: (loss, the
        step's figures so far, prediction). ``more`` (K - 1, B, L, M, K) Gumbel noise: the window
        runs K times in one batch, once per draw, and the pose losses count each window's closest
        draw (train.variety_draws); the prediction returned then holds all K (K B, L, D)."""
        tc, mc = self.cfg.train, self.cfg.model
        k = 1 if more is None else 1 + more.shape[0]
        past_k, target_k = past, target
        if k > 1:  # the window once per draw
            audio, words, before, past_k, target_k, noise, teacher, mask = self._per_draw(
                k, audio, words, before, past, target, noise, teacher, mask
            )
            gumbel = torch.cat([gumbel[None], more]).flatten(0, 1)
        fb = Feedback(target_k, teacher, noise if tc.past_noise_std > 0 else None, mask)
        pred, alpha = self._forward(Speech(audio, words, before), past_k, fb, temperature, gumbel)
        pred, alpha = pred.float(), alpha.float()  # the losses in float32 (train.bf16; as they are without it)
        if k > 1:  # the variety loss: each window's closest draw
            B = target.shape[0]
            err = (pred - target_k).pow(2).mean(dim=(1, 2)).view(k, B)
            chosen = pred.view(k, B, *pred.shape[1:])[err.argmin(dim=0), torch.arange(B, device=pred.device)]
            mse = err.min(dim=0).values.mean()
            every = tc.variety_mean_weight * err.mean()  # every draw near the take too (a switch; 0: off)
        else:
            chosen, mse, every = pred, F.mse_loss(pred, target), 0.0
        ent = _entropy(alpha, tc.entropy, self.dist) if mc.use_states else pred.new_zeros(())
        out = {"mse": mse.item(), "entropy": ent.item(), "g_adv": 0.0, "d_loss": 0.0}
        g_loss = mse - tc.lambda_entropy * ent + every
        if tc.lambda_velocity > 0:  # differences from the last past pose on, against the true ones
            last = past[:, -1:]
            vel = F.mse_loss(torch.diff(torch.cat([last, chosen], 1), dim=1), torch.diff(torch.cat([last, target], 1), dim=1))
            g_loss = g_loss + tc.lambda_velocity * vel
        if tc.lambda_acceleration > 0:  # second differences from the last two past poses on (a switch)
            last2 = past[:, -2:]
            acc = F.mse_loss(
                torch.diff(torch.cat([last2, chosen], 1), n=2, dim=1), torch.diff(torch.cat([last2, target], 1), n=2, dim=1)
            )
            g_loss = g_loss + tc.lambda_acceleration * acc
        return g_loss, out, pred

    @torch.no_grad()
    def _update_ema(self):
        if self.ema is None:
            return
        self.ema_steps += 1
        d = min(self.cfg.train.ema_decay, (1 + self.ema_steps) / (10 + self.ema_steps))
        torch._foreach_lerp_(self.ema, [p.detach() for p in self.G.parameters()], 1.0 - d)

    @contextlib.contextmanager
    def _averaged(self):
        """The generator holds the averaged weights inside (train.ema_decay; as it is when off)."""
        if self.ema is None:
            yield
            return
        params = list(self.G.parameters())
        raw = [p.detach().clone() for p in params]
        with torch.no_grad():
            for p, e in zip(params, self.ema):
                p.copy_(e)
        try:
            yield
        finally:
            with torch.no_grad():
                for p, r in zip(params, raw):
                    p.copy_(r)

    def _reduce_grads(self, module: torch.nn.Module):
        """Average the gradients over the processes: one all-reduce of all of them flattened into one
        buffer (with 2 processes each element is summed as a per-tensor all-reduce sums it, so the
        result is the same), not one per parameter tensor, whose fixed cost each made data-parallel
        steps slow on CPU (gloo)."""
        if self.dist is None:
            return
        grads = [p.grad for p in module.parameters() if p.grad is not None]
        if not grads:
            return
        flat = torch.cat([g.reshape(-1) for g in grads])
        self.dist.all_reduce(flat)
        flat /= self.world
        for g, averaged in zip(grads, flat.split([g.numel() for g in grads])):
            g.copy_(averaged.view_as(g))

    @torch.no_grad()
    def validate(self, temperature: float) -> float:
        """Validation MSE of sampled rollouts at ``temperature`` (EMA weights with train.ema_decay); NaN without a val split."""
        if self.val_w is None:
            return float("nan")
        with self._averaged():
            return self._validate(temperature)

    def _validate(self, temperature: float) -> float:
        mc, L = self.cfg.model, self.cfg.train.rollout
        self.G.eval()
        audio, words, past, target = self.val_w.gather(self.val_idx, L, mc.past_frames, mc.future_frames)
        dev, C = self.device, mc.word_context
        speech = Speech(audio.to(dev), words[:, C:].to(dev), words[:, :C].to(dev))
        draws = Draws(temperature, gumbel=self.val_gumbel.to(dev) if mc.use_states else None)
        pred, _ = self.G.sample(speech, past.to(dev), L, draws)
        return F.mse_loss(pred, target.to(dev)).item()

    # -- checkpoints --------------------------------------------------------------------------
    def model_payload(self, extra_info: dict | None = None) -> dict:
        """What model.pt holds: the generator (averaged weights under train.ema_decay), config, features and info."""
        fs = self.fs
        info = {**self.info, "epochs_trained": self.epoch, "history": self.history, **(extra_info or {})}
        with self._averaged():  # with train.ema_decay the model file holds the averaged weights
            return ckpt.model_payload(self.G, self.cfg, fs.settings, fs.skeleton, fs.codec, fs.norm, fs.pca, fs.start_pose, info)

    def save(self):
        """Write model.pt and checkpoint.pt (the model plus discriminator, optimisers and RNG, for a resume); rank 0 only."""
        self.saved_epoch = self.epoch
        if self.rank != 0:
            return
        payload = self.model_payload()
        ckpt.save(payload, self.out_dir / "model.pt")
        payload.update(
            format=TRAIN_FORMAT,
            epoch=self.epoch,
            discriminator=self.D.state_dict(),
            opt_g=self.opt_g.state_dict(),
            opt_d=self.opt_d.state_dict(),
            rng=self.rng.get_state(),
        )
        if self.ema is not None:  # "generator" is the averaged weights (as in model.pt); training's own beside them
            train_weights = {k: v.detach().cpu().clone() for k, v in self.G.state_dict().items()}
            payload.update(generator_train=train_weights, ema_steps=self.ema_steps)
        ckpt.save(payload, self.out_dir / "checkpoint.pt")

    def restore(self, path: Path):
        """Resume from a checkpoint.pt; raises CheckpointError for a model file or a different model config or EMA setting."""
        payload = ckpt.read_payload(path)
        if payload.get("format") != TRAIN_FORMAT:
            raise ckpt.CheckpointError(f"{path}: a model file, not a training checkpoint; cannot resume from it")
        saved = ckpt.config_of(payload)
        if saved.model != self.cfg.model:
            raise ckpt.CheckpointError(f"{path}: its model config differs from this run's; resume with the same settings")
        # training settings may change on a resume (more epochs; a deliberate --set), but never unsaid
        changed = {
            k: (v, getattr(self.cfg.train, k))
            for k, v in saved.train.__dict__.items()
            if k not in ("epochs", "device") and getattr(self.cfg.train, k) != v
        }
        if changed and self.rank == 0:
            log.warning(
                "resuming %s with training settings other than its own: %s",
                path,
                ", ".join(f"train.{k} {a!r} -> {b!r}" for k, (a, b) in sorted(changed.items())),
            )
        if (self.ema is None) != ("generator_train" not in payload):
            raise ckpt.CheckpointError(
                f"{path}: saved {'with' if self.ema is None else 'without'} train.ema_decay; resume with the same settings"
            )
        self.G.load_state_dict(payload["generator_train" if self.ema is not None else "generator"])
        self.D.load_state_dict(payload["discriminator"])
        self.opt_g.load_state_dict(payload["opt_g"])
        self.opt_d.load_state_dict(payload["opt_d"])
        self.rng.set_state(payload["rng"])
        if self.ema is not None:
            self.ema = [payload["generator"][name].to(self.device).clone() for name, _ in self.G.named_parameters()]
            self.ema_steps = int(payload["ema_steps"])
        self.epoch = int(payload["epoch"])
        self.saved_epoch = self.epoch
        self.history = json.loads(payload["info"]).get("history", [])

    def write_csv(self):
        """Write the per-epoch history to losses.csv, atomically; rank 0 only."""
        if self.rank != 0:
            return
        with atomic_path(self.out_dir / "losses.csv") as tmp:
            with open(tmp, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=CSV_FIELDS)
                w.writeheader()
                for row in self.history:
                    w.writerow({k: row.get(k) for k in CSV_FIELDS})

    # -- the loop -----------------------------------------------------------------------------
    def run(
        self, progress: bool = True, on_epoch: Callable[[dict], None] | None = None, should_stop: Callable[[], bool] | None = None
    ) -> str:
        """Train until ``train.epochs``. Returns "finished" or "stopped"."""
        from tqdm.auto import tqdm

        tc = self.cfg.train
        n_steps = self.steps_per_epoch
        while self.epoch < tc.epochs:
            temp, p_ss = temperature_at(self.epoch, tc), sched_sampling_at(self.epoch, tc)
            t_start = time.perf_counter()
            sums: dict[str, float] = {}
            bar = tqdm(
                range(n_steps), desc=f"epoch {self.epoch + 1}/{tc.epochs}", leave=False, disable=not progress or self.rank != 0
            )
            for _ in bar:
                if should_stop is not None and should_stop():
                    self._save_stopped()
                    return "stopped"
                out = self.step(temp, p_ss)
                for k, v in out.items():
                    sums[k] = sums.get(k, 0.0) + v
                bar.set_postfix(loss=f"{out['loss']:.4f}", mse=f"{out['mse']:.4f}")
            seconds = time.perf_counter() - t_start
            self.epoch += 1
            row = {
                "epoch": self.epoch,
                "train_loss": sums["loss"] / n_steps,
                "train_mse": sums["mse"] / n_steps,
                "entropy": sums["entropy"] / n_steps,
                "g_adv": sums["g_adv"] / n_steps,
                "d_loss": sums["d_loss"] / n_steps,
                "val_mse": self.validate(temp),
                "temperature": temp,
                "sched_sampling": p_ss,
                "frames_per_s": n_steps * tc.batch_size * tc.rollout / seconds,
                "seconds": seconds,
            }
            # (the validation MSE is NaN by design when the corpus has no validation windows)
            if not math.isfinite(row["train_loss"]) or (self.val_w is not None and not math.isfinite(row["val_mse"])):
                # diverged: the last checkpoint (model.pt, checkpoint.pt, losses.csv) is not overwritten
                kept = f"the checkpoint of epoch {self.saved_epoch} is kept" if self.saved_epoch else "nothing was saved"
                raise TrainingDiverged(
                    f"training diverged in epoch {self.epoch} (loss {row['train_loss']}, validation MSE "
                    f"{row['val_mse']}); {kept}. Lower the learning rates (train.lr_g, train.lr_d) or resume "
                    "with other settings"
                )
            self.history.append(row)
            if self.epoch % tc.checkpoint_every == 0 or self.epoch == tc.epochs:
                self.save()
                self.write_csv()
            if self.rank == 0:
                log.info(
                    "epoch %d: loss %.4f mse %.4f val %.4f T %.2f (%.0f frames/s)",
                    self.epoch,
                    row["train_loss"],
                    row["train_mse"],
                    row["val_mse"],
                    temp,
                    row["frames_per_s"],
                )
            if on_epoch is not None:
                on_epoch(row)
        return "finished"

    def _save_stopped(self):
        """On a stop, the last checkpoint stays as it is (model.pt and checkpoint.pt were written
        atomically at the end of epoch ``saved_epoch``: the last finished one unless
        train.checkpoint_every > 1), so resume stays exact."""
        if self.rank == 0:
            log.info("stopped during epoch %d; the checkpoint of epoch %d is kept", self.epoch + 1, self.saved_epoch)


def corpus_info(fs: FeatureSet, corpus_dir: Path) -> dict:
    """The corpus's name, recordings and minutes per split (phase 0), and its build report's summary, for the model's info."""
    by_split = {}
    for name in ("train", "val", "test"):
        seqs = [s for s in fs.split(name) if s.phase == 0]
        by_split[name] = {"recordings": len(seqs), "minutes": round(sum(s.n_frames for s in seqs) / fs.settings.fps / 60, 2)}
    info = {"corpus": corpus_dir.name, "splits": by_split}
    report = corpus_dir / "build_report.json"  # written by the corpus builders
    if report.is_file():
        info["corpus_build"] = {
            k: v for k, v in json.loads(report.read_text()).items() if not isinstance(v, (list, dict)) or k == "splits"
        }
    return info


def _preprocess_once(corpus_dir, cache_dir, progress, dist, rank: int) -> FeatureSet:
    """The corpus's features: process 0 computes and caches them, the others then read the cache.
    Process 0's outcome is sent to every process (the barrier), so a failure there stops them all
    with its reason instead of leaving them waiting."""
    failure = None
    features = None
    if rank == 0:
        try:
            features = preprocess(corpus_dir, cache_dir, progress=progress)
        except Exception as e:  # re-raised below, after the others have heard of it
            failure = e
    if dist is not None:
        said = [None if failure is None else f"{type(failure).__name__}: {failure}"]
        dist.broadcast_object_list(said, src=0)
        if said[0] is not None and rank != 0:
            raise RuntimeError(f"process 0 could not preprocess the corpus ({said[0]}); process {rank} stops too")
    if failure is not None:
        raise failure
    return features if rank == 0 else preprocess(corpus_dir, cache_dir, progress=False)


def train(
    corpus_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    config: Config | None = None,
    resume: bool = False,
    progress: bool = True,
    cache_dir: str | os.PathLike | None = None,
    on_epoch: Callable[[dict], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    features: FeatureSet | None = None,
) -> Path:
    """Train on a GENEA-layout corpus (preprocessing it first when its cache is missing).
    Writes ``out_dir``/model.pt, checkpoint.pt, losses.csv, config.json. Returns model.pt's path."""
    config = config or Config()
    out_dir = Path(out_dir)
    dist, rank, world = _dist()
    # every process checks (they share the folder), so none waits for one that stopped
    cp = out_dir / "checkpoint.pt"
    if not resume and cp.exists():
        raise FileExistsError(f"{out_dir} already holds a training run; pass --resume to continue it or choose another --out")
    if resume and not cp.is_file():  # before preprocessing, which can take minutes
        raise FileNotFoundError(f"--resume: no checkpoint.pt in {out_dir}")
    if rank == 0:
        out_dir.mkdir(parents=True, exist_ok=True)
    if features is None:
        features = _preprocess_once(corpus_dir, cache_dir, progress, dist, rank)
    info = corpus_info(features, Path(corpus_dir))
    trainer = Trainer(features, config, out_dir, info)
    if resume:
        trainer.restore(cp)
    if rank == 0:
        from cgvu.io import atomic_write_text

        atomic_write_text(out_dir / "config.json", json.dumps(trainer.cfg.to_dict(), indent=2))
    trainer.run(progress=progress, on_epoch=on_epoch, should_stop=should_stop)
    return out_dir / "model.pt"
