"""The CGVU generator and discriminator (paper sec. 3.2-3.4). Only torch; no I/O.

Generator, one autoregressive step (shapes for batch B):
    audio window (B, F, 27) + word window (B, F, 32) + past poses (B, P, D)  -> flattened, concatenated
    -> FC + tanh (hidden H) -> 5 x SRRFC -> FC -> next pose (B, D)
All inputs and outputs are normalised (see ``cgvu.features.Normalizer``). The audio/word window of
the pose at frame t covers frames t .. t+F-1 (current and future speech), the past poses frames
t-P .. t-1: frame t never sees speech beyond t+F-1 or any pose at or after t (causality; tested).
With ``word_context`` C > 0 (a switch; the paper feeds future words only) the word window also
covers the C frames before t, t-C .. t+F-1, so a frame in the middle of a gesture still sees the
words that started it; before the first frame there are no words (zero vectors, the paper's
"no word" value) unless the caller passes ``words_before``. With ``phrase_features`` (a switch)
each word frame holds 64 numbers, the word's vector and its phrase's (``cfg.word_width``); the
shapes below say 32.

Three ways of running the network, each reached by its own name:
- ``Generator.rollout``: the paper's frame loop, one ``step`` per frame (eqs. 2-6), the reference;
  with ``Feedback`` it is also the frame-by-frame training rollout (scheduled sampling).
- ``Generator.sample``: the same poses for inference, fast (``cgvu.sampling``: each module's
  arithmetic regrouped; every frame at once for a model that does not read its past).
- the training forwards over a whole window (``cgvu.train_forward``: teacher forcing, parallel
  scheduled sampling).
Tests hold every fast path to the frame loop (tests/test_model.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from cgvu.config import TEMPERATURE_MODES, ModelConfig
from cgvu.layers import SRRFC, SineLayer, gumbel_noise


def hold_noise(gumbel: torch.Tensor, hold: int) -> torch.Tensor:
    """(B, T, M, K) Gumbel noise -> the same with each draw held for ``hold`` frames: frame t uses
    the draw of frame hold * (t // hold) (state persistence; hold = 1 is the paper's per-frame
    noise). Causal: no frame uses a later frame's draw."""
    return gumbel if hold <= 1 else persistent_noise(gumbel[:, ::hold], gumbel.shape[1], hold)


def persistent_noise(draws: torch.Tensor, n_frames: int, hold: int, blend: int = 0) -> torch.Tensor:
    """(B, n_draws, M, K) Gumbel draws, one per ``hold`` frames -> (B, n_frames, M, K) per-frame
    noise: frame t uses draw t // hold; with ``blend`` > 0 the first ``blend`` frames after each
    switch mix the previous draw and the new one, the new one's weight rising on a raised cosine
    (w = (1 - cos(pi (o + 1) / (blend + 1))) / 2 at offset o), so a state change spreads over
    blend + 1 frames instead of one. Causal: no frame uses a later draw. blend = 0 is exactly
    :func:`hold_noise` of the draws."""
    if not 0 <= blend < max(1, hold):
        raise ValueError(f"noise_blend must be in [0, noise_hold) = [0, {hold}), got {blend}")
    t = torch.arange(n_frames, device=draws.device)
    block, offset = t // hold, t % hold
    noise = draws[:, block]
    if blend == 0:
        return noise
    fading = (offset < blend) & (block > 0)
    w = (1 - torch.cos(torch.pi * (offset[fading] + 1).to(draws.dtype) / (blend + 1))) / 2
    noise[:, fading] = w[None, :, None, None] * noise[:, fading] + (1 - w[None, :, None, None]) * draws[:, block[fading] - 1]
    return noise


def effective_noise_blend(cfg: ModelConfig) -> int:
    """The fade a model samples with: ``noise_blend`` frames, at most ``noise_hold - 1`` (a draw
    held for fewer frames than the fade would be replaced before it had faded in; with a fresh draw
    every frame there is nothing to fade), so ``--set model.noise_hold=1`` on the default works."""
    return min(cfg.noise_blend, max(0, cfg.noise_hold - 1))


def selection_args(cfg: ModelConfig, temperature: float, trained_temperature: float) -> tuple[float, float]:
    """The sampling temperature a user asks for -> (Gumbel-softmax temperature, score scale).

    "gumbel" (the paper): alpha = softmax((e + g) / T). Lowering T sharpens alpha towards the
    one-hot argmax(e + g), a categorical draw from softmax(e) whatever T is, so T changes how
    sharp a selection is, not how varied the draws are.
    "categorical" (a switch): the noise keeps the temperature the model was trained to end at, T0,
    and T scales the scores instead: alpha = softmax((e T0 / T + g) / T0), a relaxed draw from
    softmax(e / T). T = T0 is exactly the paper's sampling; above it the states are drawn more
    uniformly (more varied samples), below it the most likely state wins more often."""
    if cfg.temperature_mode == "gumbel":
        return temperature, 1.0
    if cfg.temperature_mode == "categorical":
        return trained_temperature, trained_temperature / temperature
    raise ValueError(f"temperature_mode must be one of {TEMPERATURE_MODES}, got {cfg.temperature_mode!r}")


@dataclass(frozen=True)
class Speech:
    """What the frames hear: padded speech features of ``n`` frames (normalised), batch B.
    audio (B, n + F - 1, 27), words (B, n + F - 1, W); before (B, C, W): the word features of the
    ``word_context`` frames before the first (zeros when None: no word before the speech)."""

    audio: torch.Tensor
    words: torch.Tensor
    before: torch.Tensor | None = None


@dataclass(frozen=True)
class Draws:
    """How the states are drawn (eq. 4) and forced. ``temperature``: the Gumbel-softmax's;
    ``score_scale`` multiplies the scores first (:func:`selection_args`). The noise: ``gumbel``
    (B, n, M, K) per frame if given (its draws every ``noise_hold`` frames are used), else one draw
    per held block from ``generator``, else none (a deterministic softmax); ``blend`` > 0 fades each
    new draw in over that many frames (sampling: :func:`effective_noise_blend`; training: 0).
    ``force`` (B, n, M): a state index per module and frame, -1 where free. ``spread``: how far
    the mixture is moved from the states' mean (sampling: ``model.state_spread``; training: 1)."""

    temperature: float
    gumbel: torch.Tensor | None = None
    generator: torch.Generator | None = None
    score_scale: float = 1.0
    blend: int = 0
    force: torch.Tensor | None = None
    spread: float = 1.0


@dataclass(frozen=True)
class Feedback:
    """Training only, what the frame loop feeds back: ``target`` (B, n, D) true poses; ``teacher``
    (B, n) bool, feed the true pose instead of the prediction; ``past_noise`` (B, n, D) added to
    what is fed back; ``past_mask`` (B, n) bool, frame t sees no past poses (zeros) where True."""

    target: torch.Tensor | None = None
    teacher: torch.Tensor | None = None
    past_noise: torch.Tensor | None = None
    past_mask: torch.Tensor | None = None


class Generator(nn.Module):
    """The CGVU generator (paper sec. 3.3): tanh FC, ``n_modules`` SRRFC modules, FC out."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        if cfg.pose_dim <= 0:
            raise ValueError("ModelConfig.pose_dim must be set from the data (3 + 6 x joints)")
        # every field's type and range is checked where the configuration is made (cgvu.config)
        self.cfg = cfg
        in_dim = cfg.future_frames * cfg.audio_dim + self.word_frames * cfg.word_width + cfg.past_frames * cfg.pose_dim
        self.fc_in = nn.Linear(in_dim, cfg.hidden)  # tanh FC (paper sec. 3.3)
        self.blocks = nn.ModuleList(
            SRRFC(
                cfg.hidden,
                cfg.n_states,
                cfg.activation,
                cfg.omega_0,
                is_first=(m == 0),
                use_states=cfg.use_states,
                residual=cfg.residual,
                state_init=cfg.state_init,
                init=cfg.sine_init,
                form=cfg.srrfc_form,
                hard=cfg.hard_states,
            )
            for m in range(cfg.n_modules)
        )
        # Decision: the output FC is linear. A sine output could not reach poses more than one
        # standard deviation from the mean (the poses are normalised), and the paper gives none.
        self.fc_out = nn.Linear(cfg.hidden, cfg.pose_dim)

    @property
    def speech_inputs(self) -> int:
        """Inputs of ``fc_in`` that are speech (audio, then words); the past poses follow them."""
        return self.cfg.future_frames * self.cfg.audio_dim + self.word_frames * self.cfg.word_width

    @property
    def word_frames(self) -> int:
        """Frames in one word window: the context C before t plus the F from t on."""
        return self.cfg.word_context + self.cfg.future_frames

    @torch.no_grad()
    def forget_past(self) -> None:
        """Zero ``fc_in``'s weights on the past poses: the model then does not read them."""
        self.fc_in.weight[:, self.speech_inputs :] = 0.0

    def with_context(self, words: torch.Tensor, before: torch.Tensor | None) -> torch.Tensor:
        """words (B, n + F - 1, W) -> (B, C + n + F - 1, W): ``before`` (B, C, W), or zeros (no word
        before the first frame), in front. Unchanged when C = 0."""
        C = self.cfg.word_context
        if C == 0:
            return words
        if before is None:
            before = words.new_zeros(words.shape[0], C, words.shape[2])
        if before.shape[1] != C:
            raise ValueError(f"words_before must hold word_context = {C} frames, got {before.shape[1]}")
        return torch.cat([before.to(words.dtype), words], dim=1)

    # -- one frame (eqs. 2-6) ----------------------------------------------------------------
    def step(self, audio_win, word_win, past, temperature: float, noise=None, force=None, score_scale: float = 1.0):
        """One pose. audio_win (B, F, 27), word_win (B, C + F, 32), past (B, P, D); noise (B, M, K)
        Gumbel samples or None; force (B, M) state index per module, -1 where unforced.
        Returns pose (B, D) and alpha (B, M, K) (zeros when states are off)."""
        B = past.shape[0]
        x = torch.cat([audio_win.reshape(B, -1), word_win.reshape(B, -1), past.reshape(B, -1)], dim=1)
        return self.trunk(torch.tanh(self.fc_in(x)), temperature, noise, force, score_scale)  # tanh FC (sec. 3.3)

    def trunk(self, x: torch.Tensor, temperature: float, noise, force, score_scale: float = 1.0, spread: float = 1.0):
        """(B, H) after the tanh FC -> pose (B, D), alpha (B, M, K) (zeros where states are off):
        x_{i+1} = phi_{i+1}(x_i + sum_k alpha_k s_k) per module (eqs. 3-6, cgvu.layers.srrfc_step),
        then the output FC."""
        B = x.shape[0]
        alphas = []
        for m, block in enumerate(self.blocks):
            x, a = block(
                x,
                temperature,
                None if noise is None else noise[:, m],
                None if force is None else force[:, m],
                score_scale,
                spread,
            )
            alphas.append(a if a is not None else x.new_zeros(B, self.cfg.n_states))
        return self.fc_out(x), torch.stack(alphas, dim=1)

    # -- a sequence of frames ----------------------------------------------------------------
    def prepare(self, speech: Speech, past: torch.Tensor, n_frames: int, draws: Draws):
        """What every way of running ``n_frames`` frames needs, computed once: fc_in's speech part
        of every frame (B, n_frames, H) (fc_in is linear: one product for all frames, so a frame
        only multiplies its past poses), the transposed past weight (P D, H), and the noise of
        every frame (B, n_frames, M, K), held and faded, or None. Samples of one speech share it (the
        pipeline passes expanded views, batch stride 0): its windows and projection are computed
        once and expanded (each row of a product does not depend on the others: the same bits)."""
        cfg = self.cfg
        B = past.shape[0]
        need = n_frames + cfg.future_frames - 1
        audio, words, before = speech.audio, speech.words, speech.before
        if audio.shape[1] < need or words.shape[1] < need:
            raise ValueError(
                f"speech features must cover n_frames + F - 1 = {need} frames, got audio {audio.shape[1]}, words {words.shape[1]}"
            )
        if past.shape[1:] != (cfg.past_frames, cfg.pose_dim):
            raise ValueError(f"past poses must be (B, {cfg.past_frames}, {cfg.pose_dim}), got {tuple(past.shape)}")
        shared = B > 1 and audio.stride(0) == 0 and words.stride(0) == 0 and (before is None or before.stride(0) == 0)
        Bs = 1 if shared else B
        a_win = audio[:Bs, :need].unfold(1, cfg.future_frames, 1).transpose(2, 3)  # (Bs, n_frames, F, 27)
        words = self.with_context(words[:Bs, :need], None if before is None else before[:Bs])
        w_win = words.unfold(1, self.word_frames, 1).transpose(2, 3)  # (Bs, n_frames, C + F, word_width)
        n_speech = self.speech_inputs
        w_speech, w_past = self.fc_in.weight[:, :n_speech], self.fc_in.weight[:, n_speech:]
        speech_in = torch.cat([a_win.reshape(Bs, n_frames, -1), w_win.reshape(Bs, n_frames, -1)], dim=2)
        speech_proj = (speech_in @ w_speech.t() + self.fc_in.bias).expand(B, -1, -1)  # (B, n_frames, H)
        hold = max(1, cfg.noise_hold)
        gumbel = None
        if draws.gumbel is not None:
            gumbel = persistent_noise(draws.gumbel[:, ::hold], n_frames, hold, draws.blend)
        elif draws.generator is not None and cfg.use_states:  # one draw per held block, in frame order
            shape = (B, cfg.n_modules, cfg.n_states)
            blocks = [gumbel_noise(shape, draws.generator, device=past.device) for _ in range(0, n_frames, hold)]
            gumbel = persistent_noise(torch.stack(blocks, dim=1), n_frames, hold, draws.blend)
        return speech_proj, w_past.t(), gumbel

    def rollout(self, speech: Speech, past: torch.Tensor, n_frames: int, draws: Draws, feedback: Feedback | None = None):
        """The paper's autoregressive generation of ``n_frames`` poses, frame by frame: each frame's
        tanh FC of its speech windows and its P past poses, then the trunk; the pose is fed back
        (with ``feedback``, the true pose where ``teacher`` says so, plus ``past_noise``, and no past
        where ``past_mask`` says so). past (B, P, D): the poses before the first frame.
        Returns poses (B, n_frames, D) and alphas (B, n_frames, M, K)."""
        speech_proj, w_past_t, gumbel = self.prepare(speech, past, n_frames, draws)
        fb = feedback or Feedback()
        B = past.shape[0]
        poses, alphas = [], []
        for t in range(n_frames):  # autoregressive: inherently sequential over frames
            hist = past.reshape(B, -1)
            if fb.past_mask is not None:
                hist = hist.masked_fill(fb.past_mask[:, t, None], 0.0)
            x = torch.tanh(speech_proj[:, t] + hist @ w_past_t)
            g = None if gumbel is None else gumbel[:, t]
            f = None if draws.force is None else draws.force[:, t]
            pose, alpha = self.trunk(x, draws.temperature, g, f, draws.score_scale, draws.spread)
            poses.append(pose)
            alphas.append(alpha)
            fed = pose if fb.teacher is None else torch.where(fb.teacher[:, t, None], fb.target[:, t], pose)
            if fb.past_noise is not None:
                fed = fed + fb.past_noise[:, t]
            past = torch.cat([past[:, 1:], fed[:, None]], dim=1)
        return torch.stack(poses, dim=1), torch.stack(alphas, dim=1)

    def sample(self, speech: Speech, past: torch.Tensor, n_frames: int, draws: Draws):
        """Inference: the poses ``rollout`` gives (to float rounding), without autograd, by the
        fastest exact regrouping for this model (``cgvu.sampling.sample``). Same arguments and
        returns as ``rollout`` without feedback; bit for bit reproducible for a seed."""
        from cgvu.sampling import sample

        with torch.no_grad():
            return sample(self, speech, past, n_frames, draws)


class Discriminator(nn.Module):
    """Three FC layers on a flattened stack of ``disc_frames`` consecutive poses (paper sec. 3.4;
    with model.disc_speech, and on the speech those poses were made from):
    two sine layers (initialised as the generator's) and a linear output giving one real/fake logit
    (decision, as for the generator's output: a sine would cap the logit at +-1)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        n_in = cfg.disc_frames * cfg.pose_dim + (self.speech_frames * (cfg.audio_dim + cfg.word_width) if cfg.disc_speech else 0)
        self.net = nn.Sequential(
            SineLayer(n_in, cfg.disc_hidden, cfg.omega_0, is_first=True, init=cfg.sine_init),
            SineLayer(cfg.disc_hidden, cfg.disc_hidden, cfg.omega_0, init=cfg.sine_init),
            nn.Linear(cfg.disc_hidden, 1),
        )

    @property
    def speech_frames(self) -> int:
        """Frames of speech a stack's poses were made from (model.disc_speech): its own and the future ones."""
        return self.cfg.disc_frames + self.cfg.future_frames - 1

    def forward(self, poses: torch.Tensor, speech: torch.Tensor | None = None) -> torch.Tensor:
        """poses (B, disc_frames, D) -> logits (B,); with model.disc_speech also ``speech``
        (B, disc_frames + future_frames - 1, audio_dim + word_width), the features those poses heard."""
        x = poses.reshape(poses.shape[0], -1)
        if self.cfg.disc_speech:
            if speech is None or speech.shape[1:] != (self.speech_frames, self.cfg.audio_dim + self.cfg.word_width):
                got = None if speech is None else tuple(speech.shape)
                raise ValueError(f"model.disc_speech: the discriminator needs the speech of its poses, got {got}")
            x = torch.cat([x, speech.reshape(speech.shape[0], -1)], dim=1)
        return self.net(x).squeeze(-1)
