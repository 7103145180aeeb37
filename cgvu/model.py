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
"""

from __future__ import annotations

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


# Frames per block of the sampling path's past-pose product (Generator._rollout_fast). Measured on
# one thread, 56 s x 4 samples (scripts/bench_rollout.py): 2, 3 and 4 frames tie within the noise
# (0.32-0.33 s), 1 and 6 are slower (0.41 / 0.37 s)
PAST_BLOCK = 3
# a model whose past weights are all zero samples every frame at once (no frame depends on
# another; Generator._frames_at_once); a switch only so that a test and scripts/bench_rollout.py
# can compare it with the frame loop (which adds the zero past products)
_SKIP_UNREAD_PAST = True
# Frames per product when a model that does not read its past samples all frames at once
# (Generator._frames_at_once): B x 512 rows bound the buffers (8 samples: 4 MB a product) for any
# length; measured 56 s x 4 samples, one thread: README's Speed
FRAME_CHUNK = 512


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


class Generator(nn.Module):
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

    @torch.no_grad()
    def forget_past(self) -> None:
        """Zero ``fc_in``'s weights on the past poses: the model then does not read them."""
        self.fc_in.weight[:, self.speech_inputs :] = 0.0

    @property
    def word_frames(self) -> int:
        """Frames in one word window: the context C before t plus the F from t on."""
        return self.cfg.word_context + self.cfg.future_frames

    def _with_context(self, words: torch.Tensor, words_before: torch.Tensor | None) -> torch.Tensor:
        """words (B, n + F - 1, W) -> (B, C + n + F - 1, W): ``words_before`` (B, C, W), or zeros (no
        word before the first frame), in front. Unchanged when C = 0."""
        C = self.cfg.word_context
        if C == 0:
            return words
        if words_before is None:
            words_before = words.new_zeros(words.shape[0], C, words.shape[2])
        if words_before.shape[1] != C:
            raise ValueError(f"words_before must hold word_context = {C} frames, got {words_before.shape[1]}")
        return torch.cat([words_before.to(words.dtype), words], dim=1)

    def step(
        self,
        audio_win: torch.Tensor,
        word_win: torch.Tensor,
        past: torch.Tensor,
        temperature: float,
        noise: torch.Tensor | None = None,
        force: torch.Tensor | None = None,
    ):
        """One pose. audio_win (B, F, 27), word_win (B, C + F, 32), past (B, P, D); noise (B, M, K)
        Gumbel samples or None; force (B, M) state index per module, -1 where unforced.
        Returns pose (B, D) and alpha (B, M, K) (zeros when states are off)."""
        B = past.shape[0]
        x = torch.cat([audio_win.reshape(B, -1), word_win.reshape(B, -1), past.reshape(B, -1)], dim=1)
        return self._trunk(torch.tanh(self.fc_in(x)), temperature, noise, force)  # tanh FC (sec. 3.3)

    def _trunk(self, x: torch.Tensor, temperature: float, noise, force, score_scale: float = 1.0):
        """(B, H) after the tanh FC -> pose (B, D), alpha (B, M, K) (zeros where states are off)."""
        B = x.shape[0]
        alphas = []
        for m, block in enumerate(self.blocks):
            x, a = block(
                x, temperature, None if noise is None else noise[:, m], None if force is None else force[:, m], score_scale
            )
            alphas.append(a if a is not None else x.new_zeros(B, self.cfg.n_states))
        return self.fc_out(x), torch.stack(alphas, dim=1)

    def rollout(
        self,
        audio: torch.Tensor,
        words: torch.Tensor,
        past: torch.Tensor,
        n_frames: int,
        temperature: float,
        generator: torch.Generator | None = None,
        force: torch.Tensor | None = None,
        target: torch.Tensor | None = None,
        teacher: torch.Tensor | None = None,
        past_noise: torch.Tensor | None = None,
        gumbel: torch.Tensor | None = None,
        past_mask: torch.Tensor | None = None,
        score_scale: float = 1.0,
        words_before: torch.Tensor | None = None,
        noise_blend: int = 0,
    ):
        """Autoregressive generation of ``n_frames`` poses.

        audio (B, n_frames + F - 1, 27) and words (B, n_frames + F - 1, 32): padded speech features;
        past (B, P, D): the poses before the first frame; words_before (B, C, 32): the word features
        of the ``word_context`` frames before the first (zeros when None).
        Gumbel noise: ``gumbel`` (B, n_frames, M, K) if given, else drawn from ``generator`` (one draw
        per held block, before the loop), else none (deterministic softmax); each draw is held for ``noise_hold`` frames, and
        with ``noise_blend`` > 0 (sampling: the pipeline passes :func:`effective_noise_blend`;
        training never does) fades in over that many frames (:func:`persistent_noise`).
        force (B, n_frames, M): forced state per module and frame, -1 where free.
        Training only: ``target`` (B, n_frames, D) true poses, ``teacher`` (B, n_frames) bool: feed
        back the true pose instead of the prediction; ``past_noise`` (B, n_frames, D) added to what is
        fed back; ``past_mask`` (B, n_frames) bool: frame t sees no past poses (zeros, the mean pose)
        where True (past-pose dropout). ``score_scale``: see :func:`selection_args`.
        Returns poses (B, n_frames, D) and alphas (B, n_frames, M, K).
        """
        cfg = self.cfg
        B = past.shape[0]
        need = n_frames + cfg.future_frames - 1
        if audio.shape[1] < need or words.shape[1] < need:
            raise ValueError(
                f"speech features must cover n_frames + F - 1 = {need} frames, got audio {audio.shape[1]}, words {words.shape[1]}"
            )
        if past.shape[1:] != (cfg.past_frames, cfg.pose_dim):
            raise ValueError(f"past poses must be (B, {cfg.past_frames}, {cfg.pose_dim}), got {tuple(past.shape)}")
        # Samples of one speech share it (the pipeline passes expanded views, batch stride 0): its
        # windows and projection are then computed once and expanded (each row of a matrix product
        # does not depend on the other rows: the same bits, tested; 56 s x 4 samples: -0.1 s)
        shared = B > 1 and audio.stride(0) == 0 and words.stride(0) == 0
        shared = shared and (words_before is None or words_before.stride(0) == 0)
        Bs = 1 if shared else B
        a_win = audio[:Bs, :need].unfold(1, cfg.future_frames, 1).transpose(2, 3)  # (Bs, n_frames, F, 27)
        words = self._with_context(words[:Bs, :need], None if words_before is None else words_before[:Bs])
        w_win = words.unfold(1, self.word_frames, 1).transpose(2, 3)  # (Bs, n_frames, C + F, word_width)
        # fc_in is linear: project the speech part of every frame's input in one matmul, so the
        # sequential loop only multiplies the fed-back poses (same result as step(), fewer FLOPs)
        n_speech = self.speech_inputs
        w_speech, w_past = self.fc_in.weight[:, :n_speech], self.fc_in.weight[:, n_speech:]
        speech = torch.cat([a_win.reshape(Bs, n_frames, -1), w_win.reshape(Bs, n_frames, -1)], dim=2)
        speech_proj = (speech @ w_speech.t() + self.fc_in.bias).expand(B, -1, -1)  # (B, n_frames, H)
        w_past_t = w_past.t()
        # the noise of every frame, resolved once: given per frame (its draws every ``hold`` frames
        # used), or one draw per held block from ``generator`` (in the order a frame loop drew them)
        hold = max(1, cfg.noise_hold)
        if gumbel is not None:
            gumbel = persistent_noise(gumbel[:, ::hold], n_frames, hold, noise_blend)
        elif generator is not None and cfg.use_states:
            shape = (B, cfg.n_modules, cfg.n_states)
            draws = [gumbel_noise(shape, generator, device=past.device) for _ in range(0, n_frames, hold)]
            gumbel = persistent_noise(torch.stack(draws, dim=1), n_frames, hold, noise_blend)
        # Sampling (no autograd, only the prediction fed back, the paper's SRRFC) takes the fast path;
        # everything else (training, teacher forcing, the ablations) the module-by-module loop.
        if (
            not torch.is_grad_enabled()
            and teacher is None
            and past_noise is None
            and past_mask is None
            and cfg.use_states
            and cfg.srrfc_form == "paper"
        ):
            return self._rollout_fast(speech_proj, w_past_t, past, n_frames, temperature, force, gumbel, score_scale, noise_blend)
        poses, alphas = [], []
        for t in range(n_frames):  # autoregressive: inherently sequential over frames
            g = None if gumbel is None else gumbel[:, t]
            hist = past.reshape(B, -1)
            if past_mask is not None:
                hist = hist.masked_fill(past_mask[:, t, None], 0.0)
            x = torch.tanh(speech_proj[:, t] + hist @ w_past_t)
            pose, alpha = self._trunk(x, temperature, g, None if force is None else force[:, t], score_scale)
            poses.append(pose)
            alphas.append(alpha)
            fed = pose
            if teacher is not None:
                fed = torch.where(teacher[:, t, None], target[:, t], pose)
            if past_noise is not None:
                fed = fed + past_noise[:, t]
            past = torch.cat([past[:, 1:], fed[:, None]], dim=1)
        return torch.stack(poses, dim=1), torch.stack(alphas, dim=1)

    def _rollout_fast(self, speech_proj, w_past_t, past, n_frames, temperature, force, gumbel, score_scale, blend=0):
        """``rollout`` for sampling (no autograd, nothing but the prediction fed back, the paper's
        SRRFC). The same model as the module-by-module loop, its arithmetic regrouped so that a frame
        needs fewer torch operations (about 40 instead of ~55) and reads less weight memory:

        * eqs. 3-6 per module in two products: ``[u | scores] = x [W^T | S^T c] + [b | 0]``, then
          ``alpha = softmax(scores + g / T)`` (eqs. 3-4, ``c = score_scale / T``) and
          ``phi(x + alpha S) = sin(u + alpha (S W^T))`` (eqs. 5-6) with ``S W^T`` computed once and
          omega_0 folded into W, b and S W^T: the weight and the states are read in one product
          (4 x 256 inputs, one thread: 24 us against 34 us for the two; over a whole rollout within
          the noise, README's Speed). Without residual ``sin(b + alpha (S W^T))``, the scores a
          product of their own;
        * fc_in's past-pose part, sum_j pose_{t-P+j} W_j over the P slots of the window, in blocks
          of :data:`PAST_BLOCK` frames: at a block's first frame one product gives every frame of
          the block the part of the poses made before the block (the not yet made ones are zeros),
          and each new pose adds its part to the block's later frames through the slots that
          reach them. The past weight (P D x H, 3.2 MB, more than a core's L2 cache) is then read
          once a block instead of once a frame;
        * the noise is scaled once per held draw (and on each frame of its fade-in, ``blend``);
          every pose is written into one sequence whose view [t, t + P) is frame t's past window.

        Regrouping changes the rounding: the poses equal the loop's to float precision (tested),
        not bit for bit, and over a long rollout the last bits grow as two runs of a chaotic system
        do. Results stay bit for bit reproducible for a seed on any thread count (every product runs
        on one thread; tested)."""
        cfg = self.cfg
        B = past.shape[0]
        P, D, M, K = cfg.past_frames, cfg.pose_dim, cfg.n_modules, cfg.n_states
        hold = max(1, cfg.noise_hold)
        c = score_scale / temperature
        H = speech_proj.shape[-1]
        # per module: the product's weight, [W^T | S^T c | 0] (H, H + K + pad) or S^T c (H, K)
        # without residual; its bias, [b | 0] or b (H,); S W^T (K, H); ReLU instead of sine?; residual?
        modules = []
        for block in self.blocks:
            states, weight, bias, sine, omega, residual = block.step_params()
            f = omega if sine else 1.0
            s_t = states.t() * c
            sw_m = (states @ weight.t() * f).contiguous()
            if residual:  # zero columns up to a multiple of 8: MKL's faster kernel (25 against 28 us)
                pad = s_t.new_zeros(H, -(H + K) % 8)
                w_m = torch.cat([weight.t() * f, s_t, pad], dim=1).contiguous()
                modules.append((w_m, torch.cat([bias * f, bias.new_zeros(K + pad.shape[1])]), sw_m, not sine, True))
            else:
                modules.append((s_t.contiguous(), bias * f, sw_m, not sine, False))
        out_w, out_b = self.fc_out.weight.t().contiguous(), self.fc_out.bias
        # a model that does not read its past (fc_in's past weights all zero, train.past_dropout = 1)
        # has no frame that depends on another: all frames at once, without the past products
        # (they would add zeros)
        if _SKIP_UNREAD_PAST and not w_past_t.any():
            return self._frames_at_once(speech_proj, modules, out_w, out_b, temperature, force, gumbel)
        # the frame loop's bias per sample (B, .) and, with residual, the product's output buffer
        # (B, H + K + pad) and its two parts as views, made once: slicing the product every frame
        # cost as much as the fused product saved
        steps = []
        for w_m, b_m, sw_m, relu_m, residual in modules:
            y = b_m.new_empty(B, w_m.shape[1]) if residual else None
            steps.append(
                (w_m, b_m.expand(B, -1), sw_m, relu_m, y, None if y is None else y[:, :H], None if y is None else y[:, H : H + K])
            )
        k = max(1, min(PAST_BLOCK, P))
        w_past = w_past_t.contiguous()  # (P D, H): slot j's rows j D .. (j + 1) D, j = 0 the oldest pose
        # within a block the pose of frame t reaches frame t + d (d = 1 .. k - 1) through slot P - d
        w_near = None
        if k > 1:
            w_near = torch.cat([w_past[(P - d) * D : (P - d + 1) * D] for d in range(1, k)], dim=1).contiguous()
        fed_seq = past.new_zeros(B, P + n_frames, D)  # poses not yet made are zeros (see the docstring)
        fed_seq[:, :P] = past
        # (B, n_frames, H), its own memory per sample (speech_proj may be one speech expanded):
        # fc_in's speech part, the past poses' parts added in place
        pre = speech_proj.new_empty(B, n_frames, H).copy_(speech_proj)
        alphas = []
        forced_at = None if force is None else (force >= 0).any(dim=(0, 2)).tolist()  # frames with a forced state
        onehot = torch.eye(K, dtype=past.dtype, device=past.device)
        noise = None
        pre_t, slots = pre.unbind(1), fed_seq[:, P:].unbind(1)  # views, looked up once
        for t in range(n_frames):
            if t % k == 0:  # a block's known past poses in one product (B k rows: the weight read once)
                e = min(n_frames, t + k)
                win = fed_seq[:, t : e + P - 1].unfold(1, P, 1).transpose(2, 3).reshape(B * (e - t), P * D)
                pre[:, t:e] += (win @ w_past).view(B, e - t, H)
            if gumbel is not None and t % hold <= blend:  # a new, fading or faded-in draw
                noise = (gumbel[:, t] / temperature).transpose(0, 1).contiguous().unbind(0)  # (B, K) per module, held
            x = pre_t[t].tanh()
            f = force[:, t] if forced_at is not None and forced_at[t] else None
            for m, (w_m, b_m, sw_m, relu_m, y, y_u, y_scores) in enumerate(steps):
                if y is not None:
                    torch.addmm(b_m, x, w_m, out=y)  # [x W^T + b | x S^T c | 0]
                    u, scores = y_u, y_scores
                else:  # (a plain product: an addmm is slower for K columns)
                    u, scores = b_m, x @ w_m
                if noise is not None:
                    scores += noise[m]
                a = torch.softmax(scores, dim=-1)  # eqs. 3-4
                if f is not None and (f[:, m] >= 0).any():
                    a = torch.where(f[:, m, None] >= 0, onehot[f[:, m].clamp(min=0)], a)
                alphas.append(a)
                u = torch.addmm(u, a, sw_m)  # eqs. 5-6
                x = u.relu_() if relu_m else u.sin_()
            pose = torch.addmm(out_b, x, out_w, out=slots[t])
            ahead = min(k - 1 - t % k, n_frames - 1 - t)  # the later frames of this block
            if ahead > 0:
                pre[:, t + 1 : t + 1 + ahead].view(B, ahead * H).addmm_(pose, w_near[:, : ahead * H])
        alpha = torch.stack(alphas).view(n_frames, M, B, K).permute(2, 0, 1, 3)
        return fed_seq[:, P:], alpha

    def _frames_at_once(self, speech_proj, modules, out_w, out_b, temperature, force, gumbel):
        """``_rollout_fast`` for a model that does not read its past poses (``train.past_dropout``
        = 1, the shipped default): no frame then depends on another (its input is its speech
        windows, its noise and its forced states), so the frames are computed together, in chunks of
        :data:`FRAME_CHUNK` frames x B samples per product, instead of one after another. The same
        arithmetic per row as the frame loop; the products' kernels differ with the row count, so
        the poses equal the loop's to float rounding (tested), not bit for bit, and with no pose fed
        back the rounding does not grow. Bit for bit reproducible for a seed on any thread count
        (the caller's one-thread products; tested). 56 s x 4 samples: README's Speed."""
        B, T, H = speech_proj.shape
        M, K = len(modules), self.cfg.n_states
        # samples of one speech (an expanded view) share the first module's product: their rows
        # are the same until the noise is added to the scores
        shared = B > 1 and speech_proj.stride(0) == 0
        onehot = torch.eye(K, dtype=speech_proj.dtype, device=speech_proj.device)
        poses = speech_proj.new_empty(B, T, out_w.shape[1])
        alphas = speech_proj.new_empty(B, T, M, K)
        for t0 in range(0, T, FRAME_CHUNK):
            t1 = min(T, t0 + FRAME_CHUNK)
            n = t1 - t0
            x = speech_proj[: 1 if shared else B, t0:t1].reshape(-1, H).tanh()
            # (B, n, M, K) and (B * n, M); a batch of one noise or forcing serves every sample, as in the loop
            noise = None if gumbel is None else gumbel[:, t0:t1].expand(B, -1, -1, -1) / temperature
            f = None if force is None else force[:, t0:t1].expand(B, -1, -1).reshape(B * n, M)
            for m, (w_m, bias, sw_m, relu_m, residual) in enumerate(modules):
                if residual:  # [x W^T + b | x S^T c | 0]
                    prod = torch.addmm(bias, x, w_m)
                    u, scores = prod[:, :H], prod[:, H : H + K]
                else:
                    u, scores = bias.expand(x.shape[0], -1), x @ w_m
                if shared and m == 0:  # the shared first module: one copy per sample from here
                    u, scores = (v.reshape(1, n, -1).expand(B, -1, -1).reshape(B * n, -1) for v in (u, scores))
                if noise is not None:
                    scores = scores + noise[:, :, m].reshape(B * n, K)
                a = torch.softmax(scores, dim=-1)  # eqs. 3-4
                if f is not None and (f[:, m] >= 0).any():
                    a = torch.where(f[:, m, None] >= 0, onehot[f[:, m].clamp(min=0)], a)
                alphas[:, t0:t1, m] = a.view(B, n, K)
                u = torch.addmm(u, a, sw_m)  # eqs. 5-6
                x = u.relu_() if relu_m else u.sin_()
            poses[:, t0:t1] = torch.addmm(out_b, x, out_w).view(B, n, -1)
        return poses, alphas

    def teacher_forced(
        self,
        audio: torch.Tensor,
        words: torch.Tensor,
        past: torch.Tensor,
        target: torch.Tensor,
        temperature: float,
        gumbel: torch.Tensor | None = None,
        past_noise: torch.Tensor | None = None,
        past_mask: torch.Tensor | None = None,
        words_before: torch.Tensor | None = None,
    ):
        """What ``rollout`` computes with ``teacher`` all True, for all frames at once.

        With teacher forcing every frame's past poses are known in advance (the true poses, plus
        ``past_noise``), so the L one-step predictions are independent and run as one batch of
        B * L rows instead of L sequential steps. Same arguments and results as ``rollout``
        (equal to float rounding; tested)."""
        cfg = self.cfg
        B, L, D = target.shape
        hist = self._past_windows(past, target, past_noise, past_mask)
        a_win, w_win = self._speech_windows(audio, words, words_before, L)
        x = torch.tanh(self.fc_in(torch.cat([a_win, w_win, hist], dim=2)))  # (B, L, H)
        pose, alpha = self._trunk(x.reshape(B * L, -1), temperature, self._window_noise(gumbel, B, L), None)
        return pose.reshape(B, L, D), alpha.reshape(B, L, cfg.n_modules, cfg.n_states)

    # -- the windows of a whole training window at once (teacher_forced, parallel_sampled) -----
    def _speech_windows(self, audio, words, words_before, L: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Each of the L frames' audio window (B, L, F * 27) and word window (B, L, (C + F) * width)."""
        Fw = self.cfg.future_frames
        B = audio.shape[0]
        a_win = audio[:, : L + Fw - 1].unfold(1, Fw, 1).transpose(2, 3).reshape(B, L, -1)
        words = self._with_context(words[:, : L + Fw - 1], words_before)
        return a_win, words.unfold(1, self.word_frames, 1).transpose(2, 3).reshape(B, L, -1)

    def _past_windows(self, past, fed, past_noise, past_mask) -> torch.Tensor:
        """(B, L, P * D): frame t's past poses, ``past`` then ``fed`` (+ ``past_noise``) before t,
        zeros where ``past_mask`` drops them."""
        B, L, D = fed.shape
        P = self.cfg.past_frames
        if past_noise is not None:
            fed = fed + past_noise
        hist = torch.cat([past, fed[:, :-1]], dim=1).unfold(1, P, 1).transpose(2, 3).reshape(B, L, P * D)
        return hist if past_mask is None else hist.masked_fill(past_mask[..., None], 0.0)

    def _window_noise(self, gumbel, B: int, L: int):
        """(B, L, M, K) Gumbel noise -> (B * L, M, K), each draw held ``noise_hold`` frames; or None."""
        if gumbel is None:
            return None
        return hold_noise(gumbel, self.cfg.noise_hold).reshape(B * L, self.cfg.n_modules, self.cfg.n_states)

    def parallel_sampled(
        self,
        audio: torch.Tensor,
        words: torch.Tensor,
        past: torch.Tensor,
        target: torch.Tensor,
        teacher: torch.Tensor,
        temperature: float,
        passes: int,
        gumbel: torch.Tensor | None = None,
        past_noise: torch.Tensor | None = None,
        past_mask: torch.Tensor | None = None,
        words_before: torch.Tensor | None = None,
    ):
        """Scheduled sampling computed in parallel over the window (Duckworth et al. 2019,
        "Parallel scheduled sampling"), the ``train.sched_sampling_passes`` switch.

        ``rollout`` with ``teacher`` rolls the window out frame by frame: frame t is fed the true
        pose where ``teacher`` is True and its own earlier prediction elsewhere. Here every frame is
        predicted at once, ``passes`` times without gradient: pass 1 feeds the true poses (teacher
        forcing), each later pass feeds the predictions of the pass before where ``teacher`` is
        False. A last pass, with gradient, is teacher forcing with those fed poses in place of the
        true ones. Frames 0 .. ``passes`` are then exactly the frame-by-frame rollout's, so
        ``passes`` >= L gives its forward to float rounding (tested); with fewer, a later frame is
        fed predictions that were themselves made from partly true history. The gradient does not
        flow through the fed-back predictions (the sequential rollout's does). Cost: ``passes`` + 1
        batched passes that share one speech projection, instead of L sequential steps. Arguments
        as ``rollout``'s training use; returns poses (B, L, D) and alphas (B, L, M, K)."""
        cfg = self.cfg
        B, L, D = target.shape
        g = self._window_noise(gumbel, B, L)
        with torch.no_grad():  # every input of fc_in is data here (the fed poses carry no gradient)
            speech = torch.cat(self._speech_windows(audio, words, words_before, L), dim=2)  # (B, L, n_speech)
            n_speech = speech.shape[2]
            speech_proj = speech @ self.fc_in.weight[:, :n_speech].t() + self.fc_in.bias  # once for all passes
            w_past_t = self.fc_in.weight[:, n_speech:].t().contiguous()
            fed = target
            for _ in range(passes):
                x = torch.tanh(speech_proj + self._past_windows(past, fed, past_noise, past_mask) @ w_past_t)
                pred = self._trunk(x.reshape(B * L, -1), temperature, g, None)[0].reshape(B, L, D)
                fed = torch.where(teacher[..., None], target, pred)
        # the pass with gradient: teacher forcing with the fed poses in place of the true ones, its
        # speech product reused from above (_KnownInputLayer: the same value and gradients, tested)
        hist = self._past_windows(past, fed, past_noise, past_mask)
        pre = _KnownInputLayer.apply(self.fc_in.weight, self.fc_in.bias, speech, hist, speech_proj, w_past_t)
        pose, alpha = self._trunk(torch.tanh(pre).reshape(B * L, -1), temperature, g, None)
        return pose.reshape(B, L, D), alpha.reshape(B, L, cfg.n_modules, cfg.n_states)


class _KnownInputLayer(torch.autograd.Function):
    """fc_in's affine part, [speech, hist] W^T + b, when none of its inputs needs a gradient and
    the speech part's product (with the bias) is already known: forward adds the past part to it,
    backward gives W and b their gradients (two products, no concatenated input of 7,000 columns)."""

    @staticmethod
    def forward(ctx, weight, bias, speech, hist, speech_proj, w_past_t):
        if speech.requires_grad or hist.requires_grad:  # backward gives them none
            raise RuntimeError("_KnownInputLayer: the speech and past inputs must not need a gradient")
        ctx.save_for_backward(speech, hist)
        device = speech.device.type  # under autocast (train.bf16) the backward's products run as the forward's
        ctx.autocast = (device, torch.is_autocast_enabled(device), torch.get_autocast_dtype(device), weight.dtype)
        return speech_proj + hist @ w_past_t

    @staticmethod
    def backward(ctx, grad):
        speech, hist = ctx.saved_tensors
        device, enabled, dtype, weight_dtype = ctx.autocast
        with torch.autocast(device, dtype=dtype, enabled=enabled):
            g = grad.reshape(-1, grad.shape[-1]).t()  # (H, B * L)
            d_weight = torch.cat([g @ speech.reshape(-1, speech.shape[-1]), g @ hist.reshape(-1, hist.shape[-1])], dim=1)
        return d_weight.to(weight_dtype), g.sum(dim=1).to(weight_dtype), None, None, None, None


class Discriminator(nn.Module):
    """Three FC layers on a flattened stack of ``disc_frames`` consecutive poses (paper sec. 3.4):
    two sine layers (initialised as the generator's) and a linear output giving one real/fake logit
    (decision, as for the generator's output: a sine would cap the logit at +-1)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.net = nn.Sequential(
            SineLayer(cfg.disc_frames * cfg.pose_dim, cfg.disc_hidden, cfg.omega_0, is_first=True, init=cfg.sine_init),
            SineLayer(cfg.disc_hidden, cfg.disc_hidden, cfg.omega_0, init=cfg.sine_init),
            nn.Linear(cfg.disc_hidden, 1),
        )

    def forward(self, poses: torch.Tensor) -> torch.Tensor:
        """poses (B, disc_frames, D) -> logits (B,)."""
        return self.net(poses.reshape(poses.shape[0], -1)).squeeze(-1)
