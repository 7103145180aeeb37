"""The trainer's forwards over a whole training window at once, instead of the frame loop
(``Generator.rollout``): teacher forcing (the paper's training) and parallel scheduled sampling
(Duckworth et al. 2019, the ``train.sched_sampling_passes`` switch). Both equal the frame loop to
float rounding where they compute the same thing (tested)."""

from __future__ import annotations

import torch

from cgvu.model import Feedback, Generator, Speech, hold_noise


def teacher_forced(G: Generator, speech: Speech, past: torch.Tensor, fb: Feedback, temperature: float, gumbel=None):
    """What ``G.rollout`` computes with ``fb.teacher`` all True, for all frames at once: every
    frame's past poses are then known in advance (the true poses ``fb.target``, plus
    ``fb.past_noise``, none where ``fb.past_mask``), so the L one-step predictions are independent
    and run as one batch of B L rows. gumbel (B, L, M, K) or None. Returns poses (B, L, D), alphas
    (B, L, M, K)."""
    cfg = G.cfg
    B, L, D = fb.target.shape
    hist = _past_windows(G, past, fb.target, fb.past_noise, fb.past_mask)
    a_win, w_win = _speech_windows(G, speech, L)
    x = torch.tanh(G.fc_in(torch.cat([a_win, w_win, hist], dim=2)))  # (B, L, H)
    pose, alpha = G.trunk(x.reshape(B * L, -1), temperature, _window_noise(G, gumbel, B, L), None)
    return pose.reshape(B, L, D), alpha.reshape(B, L, cfg.n_modules, cfg.n_states)


def parallel_sampled(
    G: Generator, speech: Speech, past: torch.Tensor, fb: Feedback, temperature: float, passes: int, gumbel=None
):
    """Scheduled sampling computed in parallel over the window. The frame loop feeds frame t the
    true pose where ``fb.teacher`` is True and its own earlier prediction elsewhere; here every frame
    is predicted at once, ``passes`` times without gradient: pass 1 feeds the true poses, each later
    pass the predictions of the pass before where ``fb.teacher`` is False. A last pass, with
    gradient, is teacher forcing with those fed poses in place of the true ones. Frames 0 ..
    ``passes`` are then exactly the frame loop's, so ``passes`` >= L gives its forward to float
    rounding (tested); the gradient does not flow through the fed-back predictions (the loop's
    does). Cost: ``passes`` + 1 batched passes sharing one speech projection. Returns poses (B, L,
    D), alphas (B, L, M, K)."""
    cfg = G.cfg
    target, teacher = fb.target, fb.teacher
    B, L, D = target.shape
    g = _window_noise(G, gumbel, B, L)
    with torch.no_grad():  # every input of fc_in is data here (the fed poses carry no gradient)
        speech_in = torch.cat(_speech_windows(G, speech, L), dim=2)  # (B, L, n_speech)
        n_speech = speech_in.shape[2]
        speech_proj = speech_in @ G.fc_in.weight[:, :n_speech].t() + G.fc_in.bias  # once for all passes
        w_past_t = G.fc_in.weight[:, n_speech:].t().contiguous()
        fed = target
        for _ in range(passes):
            x = torch.tanh(speech_proj + _past_windows(G, past, fed, fb.past_noise, fb.past_mask) @ w_past_t)
            pred = G.trunk(x.reshape(B * L, -1), temperature, g, None)[0].reshape(B, L, D)
            fed = torch.where(teacher[..., None], target, pred)
    # the pass with gradient: teacher forcing with the fed poses in place of the true ones, its
    # speech product reused from above (_KnownInputLayer: the same value and gradients, tested)
    hist = _past_windows(G, past, fed, fb.past_noise, fb.past_mask)
    pre = _KnownInputLayer.apply(G.fc_in.weight, G.fc_in.bias, speech_in, hist, speech_proj, w_past_t)
    pose, alpha = G.trunk(torch.tanh(pre).reshape(B * L, -1), temperature, g, None)
    return pose.reshape(B, L, D), alpha.reshape(B, L, cfg.n_modules, cfg.n_states)


def _speech_windows(G: Generator, speech: Speech, L: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Each of the L frames' audio window (B, L, F * 27) and word window (B, L, (C + F) * width)."""
    Fw = G.cfg.future_frames
    B = speech.audio.shape[0]
    a_win = speech.audio[:, : L + Fw - 1].unfold(1, Fw, 1).transpose(2, 3).reshape(B, L, -1)
    words = G.with_context(speech.words[:, : L + Fw - 1], speech.before)
    return a_win, words.unfold(1, G.word_frames, 1).transpose(2, 3).reshape(B, L, -1)


def _past_windows(G: Generator, past, fed, past_noise, past_mask) -> torch.Tensor:
    """(B, L, P * D): frame t's past poses, ``past`` then ``fed`` (+ ``past_noise``) before t,
    zeros where ``past_mask`` drops them."""
    B, L, D = fed.shape
    P = G.cfg.past_frames
    if past_noise is not None:
        fed = fed + past_noise
    hist = torch.cat([past, fed[:, :-1]], dim=1).unfold(1, P, 1).transpose(2, 3).reshape(B, L, P * D)
    return hist if past_mask is None else hist.masked_fill(past_mask[..., None], 0.0)


def _window_noise(G: Generator, gumbel, B: int, L: int):
    """(B, L, M, K) Gumbel noise -> (B * L, M, K), each draw held ``noise_hold`` frames; or None."""
    if gumbel is None:
        return None
    return hold_noise(gumbel, G.cfg.noise_hold).reshape(B * L, G.cfg.n_modules, G.cfg.n_states)


class _KnownInputLayer(torch.autograd.Function):
    """fc_in's affine part, [speech, hist] W^T + b, when none of its inputs needs a gradient and
    the speech part's product (with the bias) is already known: forward adds the past part to it,
    backward gives W and b their gradients (two products, no concatenated input of 7,000 columns)."""

    @staticmethod
    def forward(ctx, weight, bias, speech, hist, speech_proj, w_past_t):
        """speech_proj (..., H) + hist (..., P * D) @ w_past_t (P * D, H); refuses inputs that need a gradient."""
        if speech.requires_grad or hist.requires_grad:  # backward gives them none
            raise RuntimeError("_KnownInputLayer: the speech and past inputs must not need a gradient")
        ctx.save_for_backward(speech, hist)
        device = speech.device.type  # under autocast (train.bf16) the backward's products run as the forward's
        ctx.autocast = (device, torch.is_autocast_enabled(device), torch.get_autocast_dtype(device), weight.dtype)
        return speech_proj + hist @ w_past_t

    @staticmethod
    def backward(ctx, grad):
        """Gradients of the weight (H, S + P * D) and the bias (H,) only; the inputs get none."""
        speech, hist = ctx.saved_tensors
        device, enabled, dtype, weight_dtype = ctx.autocast
        with torch.autocast(device, dtype=dtype, enabled=enabled):
            g = grad.reshape(-1, grad.shape[-1]).t()  # (H, B * L)
            d_weight = torch.cat([g @ speech.reshape(-1, speech.shape[-1]), g @ hist.reshape(-1, hist.shape[-1])], dim=1)
        return d_weight.to(weight_dtype), g.sum(dim=1).to(weight_dtype), None, None, None, None
