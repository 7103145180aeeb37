"""The CGVU generator and discriminator (paper sec. 3.2-3.4). Only torch; no I/O.

Generator, one autoregressive step (shapes for batch B):
    audio window (B, F, 27) + word window (B, F, 32) + past poses (B, P, D)  -> flattened, concatenated
    -> FC + tanh (hidden H) -> 5 x SRRFC -> FC -> next pose (B, D)
All inputs and outputs are normalised (see ``cgvu.features.Normalizer``). The audio/word window of
the pose at frame t covers frames t .. t+F-1 (current and future speech), the past poses frames
t-P .. t-1: frame t never sees speech beyond t+F-1 or any pose at or after t (causality; tested).
"""
from __future__ import annotations

import torch
from torch import nn

from cgvu.config import ModelConfig
from cgvu.layers import SRRFC, SineLayer, gumbel_noise


class Generator(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        if cfg.pose_dim <= 0:
            raise ValueError("ModelConfig.pose_dim must be set from the data (3 + 6 x joints)")
        self.cfg = cfg
        in_dim = cfg.future_frames * (cfg.audio_dim + cfg.word_dim) + cfg.past_frames * cfg.pose_dim
        self.fc_in = nn.Linear(in_dim, cfg.hidden)  # tanh FC (paper sec. 3.3)
        self.blocks = nn.ModuleList(
            SRRFC(cfg.hidden, cfg.n_states, cfg.activation, cfg.omega_0, is_first=(m == 0),
                  use_states=cfg.use_states, residual=cfg.residual, state_init=cfg.state_init)
            for m in range(cfg.n_modules))
        self.fc_out = nn.Linear(cfg.hidden, cfg.pose_dim)

    def step(self, audio_win: torch.Tensor, word_win: torch.Tensor, past: torch.Tensor, temperature: float,
             noise: torch.Tensor | None = None, force: torch.Tensor | None = None):
        """One pose. audio_win (B, F, 27), word_win (B, F, 32), past (B, P, D); noise (B, M, K)
        Gumbel samples or None; force (B, M) state index per module, -1 where unforced.
        Returns pose (B, D) and alpha (B, M, K) (zeros when states are off)."""
        B = past.shape[0]
        x = torch.cat([audio_win.reshape(B, -1), word_win.reshape(B, -1), past.reshape(B, -1)], dim=1)
        return self._trunk(torch.tanh(self.fc_in(x)), temperature, noise, force)  # tanh FC (sec. 3.3)

    def _trunk(self, x: torch.Tensor, temperature: float, noise, force):
        """(B, H) after the tanh FC -> pose (B, D), alpha (B, M, K)."""
        B = x.shape[0]
        alphas = []
        for m, block in enumerate(self.blocks):
            x, a = block(x, temperature, None if noise is None else noise[:, m],
                         None if force is None else force[:, m])
            alphas.append(a if a is not None else x.new_zeros(B, self.cfg.n_states))
        return self.fc_out(x), torch.stack(alphas, dim=1)

    def rollout(self, audio: torch.Tensor, words: torch.Tensor, past: torch.Tensor, n_frames: int,
                temperature: float, generator: torch.Generator | None = None,
                force: torch.Tensor | None = None, target: torch.Tensor | None = None,
                teacher: torch.Tensor | None = None, past_noise: torch.Tensor | None = None,
                gumbel: torch.Tensor | None = None):
        """Autoregressive generation of ``n_frames`` poses.

        audio (B, n_frames + F - 1, 27) and words (B, n_frames + F - 1, 32): padded speech features;
        past (B, P, D): the poses before the first frame.
        Gumbel noise: ``gumbel`` (B, n_frames, M, K) if given, else drawn from ``generator`` frame by
        frame, else none (deterministic softmax).
        force (B, n_frames, M): forced state per module and frame, -1 where free.
        Training only: ``target`` (B, n_frames, D) true poses, ``teacher`` (B, n_frames) bool: feed
        back the true pose instead of the prediction; ``past_noise`` (B, n_frames, D) added to what is
        fed back.
        Returns poses (B, n_frames, D) and alphas (B, n_frames, M, K).
        """
        cfg = self.cfg
        B = past.shape[0]
        need = n_frames + cfg.future_frames - 1
        if audio.shape[1] < need or words.shape[1] < need:
            raise ValueError(f"speech features must cover n_frames + F - 1 = {need} frames, "
                             f"got audio {audio.shape[1]}, words {words.shape[1]}")
        if past.shape[1:] != (cfg.past_frames, cfg.pose_dim):
            raise ValueError(f"past poses must be (B, {cfg.past_frames}, {cfg.pose_dim}), got {tuple(past.shape)}")
        a_win = audio.unfold(1, cfg.future_frames, 1).transpose(2, 3)  # (B, n_frames, F, 27)
        w_win = words.unfold(1, cfg.future_frames, 1).transpose(2, 3)  # (B, n_frames, F, 32)
        # fc_in is linear: project the speech part of every frame's input in one matmul, so the
        # sequential loop only multiplies the fed-back poses (same result as step(), fewer FLOPs)
        n_speech = cfg.future_frames * (cfg.audio_dim + cfg.word_dim)
        w_speech, w_past = self.fc_in.weight[:, :n_speech], self.fc_in.weight[:, n_speech:]
        speech = torch.cat([a_win.reshape(B, n_frames, -1), w_win.reshape(B, n_frames, -1)], dim=2)
        speech_proj = speech @ w_speech.t() + self.fc_in.bias  # (B, n_frames, H)
        poses, alphas = [], []
        for t in range(n_frames):  # autoregressive: inherently sequential over frames
            if gumbel is not None:
                g = gumbel[:, t]
            elif generator is not None and cfg.use_states:
                g = gumbel_noise((B, cfg.n_modules, cfg.n_states), generator, device=past.device)
            else:
                g = None
            x = torch.tanh(speech_proj[:, t] + past.reshape(B, -1) @ w_past.t())
            pose, alpha = self._trunk(x, temperature, g, None if force is None else force[:, t])
            poses.append(pose)
            alphas.append(alpha)
            fed = pose
            if teacher is not None:
                fed = torch.where(teacher[:, t, None], target[:, t], pose)
            if past_noise is not None:
                fed = fed + past_noise[:, t]
            past = torch.cat([past[:, 1:], fed[:, None]], dim=1)
        return torch.stack(poses, dim=1), torch.stack(alphas, dim=1)


class Discriminator(nn.Module):
    """Three FC layers on a flattened stack of ``disc_frames`` consecutive poses (paper sec. 3.4):
    two sine layers (SIREN init) and a linear output giving one real/fake logit."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.net = nn.Sequential(
            SineLayer(cfg.disc_frames * cfg.pose_dim, cfg.disc_hidden, cfg.omega_0, is_first=True),
            SineLayer(cfg.disc_hidden, cfg.disc_hidden, cfg.omega_0),
            nn.Linear(cfg.disc_hidden, 1),
        )

    def forward(self, poses: torch.Tensor) -> torch.Tensor:
        """poses (B, disc_frames, D) -> logits (B,)."""
        return self.net(poses.reshape(poses.shape[0], -1)).squeeze(-1)
