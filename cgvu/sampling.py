"""Fast sampling: ``Generator.sample``. The poses of the paper's frame loop (``Generator.rollout``)
for inference, with the arithmetic regrouped; equal to the loop's to float rounding (tested), bit
for bit reproducible for a seed on any thread count (every product runs on one thread; tested).

Each SRRFC module (eqs. 3-6) in two products instead of four: ``[u | scores] = x [W^T | S^T c] +
[b | 0]``, then ``alpha = softmax(scores + g / T)`` (eqs. 3-4, ``c = score_scale / T``) and
``phi(x + alpha S) = sin(u + alpha (S W^T))`` (eqs. 5-6), with ``S W^T`` computed once and omega_0
folded into W, b and S W^T. Without residual ``sin(b + alpha (S W^T))``. The selection and the mix
(:func:`_select_and_mix`) are written once for both paths below:

* :func:`frame_loop`, for a model that reads its past poses: frame after frame;
* :func:`frames_at_once`, for one that does not (``train.past_dropout`` = 1, the shipped default):
  no frame depends on another, so frames are computed together, :data:`FRAME_CHUNK` at a time.

Models without states, or with cgvu 0.1's SRRFC form, sample through the frame loop itself.
"""

from __future__ import annotations

import torch

from cgvu.layers import spread_states

# Frames per block of the frame loop's past-pose product: 2, 3 and 4 frames tie within the noise
# on one thread (scripts/bench_rollout.py), 1 and 6 are slower
PAST_BLOCK = 3
# A model whose past weights are all zero samples every frame at once; a switch only so that a test
# and scripts/bench_rollout.py can compare it with the frame loop (which adds the zero past products)
_SKIP_UNREAD_PAST = True
# Frames per product when all frames are sampled at once: B x 512 rows bound the buffers (8
# samples: 4 MB a product) for any length (256 and 512 were the fastest of 64-4,096)
FRAME_CHUNK = 512


def sample(G, speech, past: torch.Tensor, n_frames: int, draws):
    """``G.rollout(speech, past, n_frames, draws)``'s poses and alphas (B, n_frames, D), (B,
    n_frames, M, K), by the fastest regrouping that computes them for this model. No autograd."""
    cfg = G.cfg
    if not (cfg.use_states and cfg.srrfc_form == "paper"):
        return G.rollout(speech, past, n_frames, draws)
    speech_proj, w_past_t, gumbel = G.prepare(speech, past, n_frames, draws)
    modules = _fused_modules(G, draws.score_scale / draws.temperature, speech_proj.shape[-1], draws.spread)
    out_w, out_b = G.fc_out.weight.t().contiguous(), G.fc_out.bias
    if _SKIP_UNREAD_PAST and not w_past_t.any():  # no frame depends on another
        return frames_at_once(G, speech_proj, modules, out_w, out_b, draws.temperature, draws.force, gumbel)
    return frame_loop(G, speech_proj, w_past_t, modules, out_w, out_b, past, n_frames, draws, gumbel)


def _fused_modules(G, c: float, H: int, spread: float = 1.0) -> list[tuple]:
    """Per module: the product's weight, [W^T | S^T c | 0] (H, H + K + pad) with residual, else
    S^T c (H, K); its bias, [b | 0] or b; S' W^T (K, H), S' the states moved by ``spread``
    (cgvu.layers.spread_states; S itself at 1); ReLU instead of sine?; residual?"""
    K = G.cfg.n_states
    modules = []
    for block in G.blocks:
        states, weight, bias, sine, omega, residual = block.step_params()
        f = omega if sine else 1.0
        s_t = states.t() * c
        sw_m = (spread_states(states, spread) @ weight.t() * f).contiguous()
        if residual:  # zero columns up to a multiple of 8: MKL's faster kernel
            pad = s_t.new_zeros(H, -(H + K) % 8)
            w_m = torch.cat([weight.t() * f, s_t, pad], dim=1).contiguous()
            modules.append((w_m, torch.cat([bias * f, bias.new_zeros(K + pad.shape[1])]), sw_m, not sine, True))
        else:
            modules.append((s_t.contiguous(), bias * f, sw_m, not sine, False))
    return modules


def _select_and_mix(u, scores, noise, force_m, onehot, sw_m, relu: bool, hard: bool = False):
    """One SRRFC module after its product: alpha = softmax(scores + noise) (eqs. 3-4; the noise
    already divided by T), with ``hard`` (model.hard_states) the one-hot of its argmax, one-hot
    where ``force_m`` >= 0; x_next = phi(u + alpha (S W^T)) (eqs. 5-6). Returns (x_next, alpha)."""
    if noise is not None:
        scores = scores + noise
    a = onehot[scores.argmax(dim=-1)] if hard else torch.softmax(scores, dim=-1)
    if force_m is not None and (force_m >= 0).any():
        a = torch.where(force_m[:, None] >= 0, onehot[force_m.clamp(min=0)], a)
    x = torch.addmm(u, a, sw_m)
    return (x.relu_() if relu else x.sin_()), a


def frame_loop(G, speech_proj, w_past_t, modules, out_w, out_b, past, n_frames: int, draws, gumbel):
    """Frame after frame, for a model that reads its past. fc_in's past-pose part, sum_j
    pose_{t-P+j} W_j, runs in blocks of :data:`PAST_BLOCK` frames: at a block's first frame one
    product gives every frame of the block the part of the poses made before it (the ones not yet
    made are zeros), and each new pose adds its part to the block's later frames through the slots
    that reach them, so the past weight (P D x H, more than a core's L2 cache) is read once a block.
    The noise is scaled once per held draw (and on each frame of its fade-in); every pose is written
    into one sequence whose view [t, t + P) is frame t's past window."""
    cfg = G.cfg
    B, H = past.shape[0], speech_proj.shape[-1]
    P, D, M, K = cfg.past_frames, cfg.pose_dim, cfg.n_modules, cfg.n_states
    hold, blend, temperature, force = max(1, cfg.noise_hold), draws.blend, draws.temperature, draws.force
    hard = cfg.hard_states
    # the bias per sample (B, .) and, with residual, the product's output buffer (B, H + K + pad)
    # and its two parts as views, made once: slicing the product every frame cost as much as the
    # fused product saved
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
    fed_seq = past.new_zeros(B, P + n_frames, D)  # poses not yet made are zeros
    fed_seq[:, :P] = past
    # (B, n_frames, H), its own memory per sample: fc_in's speech part, the past parts added in place
    pre = speech_proj.new_empty(B, n_frames, H).copy_(speech_proj)
    alphas = []
    forced_at = None if force is None else (force >= 0).any(dim=(0, 2)).tolist()  # frames with a forced state
    onehot = torch.eye(K, dtype=past.dtype, device=past.device)
    noise = [None] * M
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
            x, a = _select_and_mix(u, scores, noise[m], None if f is None else f[:, m], onehot, sw_m, relu_m, hard)
            alphas.append(a)
        pose = torch.addmm(out_b, x, out_w, out=slots[t])
        ahead = min(k - 1 - t % k, n_frames - 1 - t)  # the later frames of this block
        if ahead > 0:
            pre[:, t + 1 : t + 1 + ahead].view(B, ahead * H).addmm_(pose, w_near[:, : ahead * H])
    alpha = torch.stack(alphas).view(n_frames, M, B, K).permute(2, 0, 1, 3)
    return fed_seq[:, P:], alpha


def frames_at_once(G, speech_proj, modules, out_w, out_b, temperature: float, force, gumbel):
    """Every frame at once, for a model that does not read its past poses: its input is its speech
    windows, its noise and its forced states, so frames x samples are computed together in chunks of
    :data:`FRAME_CHUNK` frames. The same arithmetic per row as the frame loop; the products' kernels
    differ with the row count, so the poses equal the loop's to float rounding, and with no pose fed
    back the rounding does not grow."""
    B, T, H = speech_proj.shape
    M, K, hard = len(modules), G.cfg.n_states, G.cfg.hard_states
    # samples of one speech (an expanded view) share the first module's product: their rows are the
    # same until the noise is added to the scores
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
            g = None if noise is None else noise[:, :, m].reshape(B * n, K)
            x, a = _select_and_mix(u, scores, g, None if f is None else f[:, m], onehot, sw_m, relu_m, hard)
            alphas[:, t0:t1, m] = a.view(B, n, K)
        poses[:, t0:t1] = torch.addmm(out_b, x, out_w).view(B, n, -1)
    return poses, alphas
