"""The generator and discriminator: shapes, causality, determinism, forcing, ablations, overfitting."""

import math

import pytest
import torch

from cgvu import sampling
from cgvu.config import ModelConfig
from cgvu.layers import SRRFC, SineLayer, gumbel_noise
from cgvu.model import Discriminator, Draws, Feedback, Generator, Speech
from cgvu.train_forward import parallel_sampled, teacher_forced

D = 3 + 6 * 4  # a 4-joint skeleton


def tiny_cfg(**kw) -> ModelConfig:
    base = dict(pose_dim=D, hidden=32, past_frames=3, future_frames=4, n_modules=5, n_states=5, disc_frames=4)
    base.update(kw)
    return ModelConfig(**base)


def inputs(cfg, B=2, T=12, seed=0):
    g = torch.Generator().manual_seed(seed)
    n = T + cfg.future_frames - 1
    return (
        torch.randn(B, n, cfg.audio_dim, generator=g),
        torch.randn(B, n, cfg.word_dim, generator=g),
        torch.randn(B, cfg.past_frames, cfg.pose_dim, generator=g),
    )


def make(cfg, seed=0):
    torch.manual_seed(seed)
    return Generator(cfg).eval()


def _named(a, w, T, kw):
    """The old keyword arguments of the frame loop -> (Speech, Draws, Feedback or None)."""
    speech = Speech(a, w, kw.pop("words_before", None))
    draws = Draws(
        T,
        kw.pop("gumbel", None),
        kw.pop("generator", None),
        kw.pop("score_scale", 1.0),
        kw.pop("noise_blend", 0),
        kw.pop("force", None),
        kw.pop("spread", 1.0),
    )
    fb = {k: kw.pop(k) for k in ("target", "teacher", "past_noise", "past_mask") if k in kw}
    assert not kw, kw
    return speech, draws, Feedback(**fb) if fb else None


def loop(G, a, w, past, n, T, generator=None, **kw):
    """The paper's frame loop (Generator.rollout), the reference."""
    speech, draws, fb = _named(a, w, T, {"generator": generator, **kw})
    return G.rollout(speech, past, n, draws, fb)


def sample(G, a, w, past, n, T, generator=None, **kw):
    """Inference (Generator.sample: cgvu.sampling's fast paths)."""
    speech, draws, fb = _named(a, w, T, {"generator": generator, **kw})
    assert fb is None
    return G.sample(speech, past, n, draws)


def tf(G, a, w, past, target, T, gumbel=None, words_before=None, **fb):
    return teacher_forced(G, Speech(a, w, words_before), past, Feedback(target, **fb), T, gumbel)


def ps(G, a, w, past, target, teacher, T, passes, gumbel=None, words_before=None, **fb):
    return parallel_sampled(G, Speech(a, w, words_before), past, Feedback(target, teacher, **fb), T, passes, gumbel)


def test_shapes_and_alpha_is_a_distribution():
    cfg = tiny_cfg()
    G = make(cfg)
    a, w, past = inputs(cfg, B=3, T=7)
    poses, alpha = loop(G, a, w, past, 7, 1.0, torch.Generator().manual_seed(1))
    assert poses.shape == (3, 7, D)
    assert alpha.shape == (3, 7, cfg.n_modules, cfg.n_states)
    assert torch.allclose(alpha.sum(-1), torch.ones(3, 7, cfg.n_modules), atol=1e-5)
    pose, al = G.step(a[:, : cfg.future_frames], w[:, : cfg.future_frames], past, 1.0)
    assert pose.shape == (3, D) and al.shape == (3, cfg.n_modules, cfg.n_states)
    logits = Discriminator(cfg)(torch.randn(5, cfg.disc_frames, D))
    assert logits.shape == (5,)


def test_the_speech_reading_discriminator_judges_poses_with_their_speech():
    """model.disc_speech: the discriminator reads the speech of its poses' frames and the future
    ones; other speech, another logit; without that speech it refuses; off: poses only, as printed."""
    cfg = tiny_cfg(disc_speech=True, phrase_features=True)  # each word frame: its word's and its phrase's vector
    torch.manual_seed(0)
    disc = Discriminator(cfg)
    n = cfg.disc_frames + cfg.future_frames - 1
    assert disc.speech_frames == n
    assert disc.net[0].linear.in_features == cfg.disc_frames * D + n * (cfg.audio_dim + 2 * cfg.word_dim)
    poses, speech = torch.randn(4, cfg.disc_frames, D), torch.randn(4, n, cfg.audio_dim + 2 * cfg.word_dim)
    logits = disc(poses, speech)
    assert logits.shape == (4,) and not torch.allclose(logits, disc(poses, speech.roll(1, dims=0)))
    with pytest.raises(ValueError, match="disc_speech"):
        disc(poses)
    with pytest.raises(ValueError, match="disc_speech"):
        disc(poses, speech[:, 1:])
    plain = Discriminator(tiny_cfg())
    assert plain.net[0].linear.in_features == cfg.disc_frames * D
    assert torch.equal(plain(poses), plain(poses, speech))  # off: the speech is not read


def test_rollout_equals_stepwise_generation():
    """The speech-projection shortcut in rollout gives what step() gives frame by frame."""
    cfg = tiny_cfg()
    G = make(cfg)
    a, w, past = inputs(cfg, T=9)
    gum = gumbel_noise((2, 9, cfg.n_modules, cfg.n_states), torch.Generator().manual_seed(3))
    with torch.no_grad():
        poses, alphas = sample(G, a, w, past, 9, 0.7, gumbel=gum)
        p = past
        for t in range(9):
            pose, al = G.step(a[:, t : t + cfg.future_frames], w[:, t : t + cfg.future_frames], p, 0.7, gum[:, t])
            assert torch.allclose(pose, poses[:, t], atol=1e-5)
            assert torch.allclose(al, alphas[:, t], atol=1e-6)
            p = torch.cat([p[:, 1:], pose[:, None]], 1)


@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"activation": "relu"},
        {"residual": False},
        {"omega_0": 30.0, "sine_init": "siren"},
        {"noise_hold": 3},
        {"noise_hold": 4, "noise_blend": 3},
        {"hard_states": True, "noise_hold": 2},
        {"state_spread": 1.7},
        {"state_spread": 0.0, "residual": False},
    ],
)
def test_sampling_fast_path_gives_the_training_loop_numbers(kw):
    """Without autograd the rollout takes its fast path (each module's arithmetic regrouped: scores
    and affine part from stored products, S W^T precomputed, omega_0 folded in); with autograd the
    module-by-module loop. The same numbers up to float rounding, with noise drawn up front or from a
    generator, and with forced states; and the fast path gives the same bits every time."""
    cfg = tiny_cfg(**kw)
    G = make(cfg)
    a, w, past = inputs(cfg, B=3, T=15)
    gum = gumbel_noise((3, 15, cfg.n_modules, cfg.n_states), torch.Generator().manual_seed(4))
    force = torch.full((3, 15, cfg.n_modules), -1, dtype=torch.long)
    force[1, 5:9, 2] = 3
    for extra in ({"gumbel": gum}, {"gumbel": gum, "force": force}, {"generator": None}):
        runs = []
        for grad in (False, True, False):
            if "generator" in extra:
                extra = {"generator": torch.Generator().manual_seed(9)}
            with torch.set_grad_enabled(grad):
                poses, alphas = (loop if grad else sample)(
                    G, a, w, past, 15, 0.6, score_scale=1.3, noise_blend=cfg.noise_blend, spread=cfg.state_spread, **extra
                )
            runs.append((poses.detach(), alphas.detach()))
        (fast_p, fast_a), (loop_p, loop_a), (again_p, again_a) = runs
        torch.testing.assert_close(fast_p, loop_p, rtol=1e-5, atol=1e-5, msg=lambda m: f"{kw} {list(extra)}: {m}")
        torch.testing.assert_close(fast_a, loop_a, rtol=1e-5, atol=1e-5, msg=lambda m: f"{kw} {list(extra)}: {m}")
        assert torch.equal(fast_p, again_p) and torch.equal(fast_a, again_a)
        if "force" in extra:
            assert torch.equal(fast_a[1, 5:9, 2], torch.eye(cfg.n_states)[3].expand(4, -1))


@pytest.mark.parametrize("changed", [6, 10])
def test_causality_future_speech_never_changes_earlier_frames(changed):
    """Speech frame j is seen first by the pose at frame j - F + 1; earlier poses must not move."""
    cfg = tiny_cfg()
    G = make(cfg)
    a, w, past = inputs(cfg, B=1, T=14)
    gum = gumbel_noise((1, 14, cfg.n_modules, cfg.n_states), torch.Generator().manual_seed(0))
    with torch.no_grad():
        p0, al0 = sample(G, a, w, past, 14, 1.0, gumbel=gum)
        a2, w2 = a.clone(), w.clone()
        a2[:, changed] += 5.0
        w2[:, changed] -= 5.0
        p1, al1 = sample(G, a2, w2, past, 14, 1.0, gumbel=gum)
    first = changed - cfg.future_frames + 1
    assert torch.equal(p0[:, :first], p1[:, :first])
    assert torch.equal(al0[:, :first], al1[:, :first])
    assert not torch.allclose(p0[:, first], p1[:, first])  # the window does reach it


def test_later_noise_never_changes_earlier_frames():
    cfg = tiny_cfg()
    G = make(cfg)
    a, w, past = inputs(cfg, B=1, T=10)
    g1 = gumbel_noise((1, 10, cfg.n_modules, cfg.n_states), torch.Generator().manual_seed(0))
    g2 = g1.clone()
    g2[:, 6:] = gumbel_noise((1, 4, cfg.n_modules, cfg.n_states), torch.Generator().manual_seed(9))
    with torch.no_grad():
        p1, _ = sample(G, a, w, past, 10, 1.0, gumbel=g1)
        p2, _ = sample(G, a, w, past, 10, 1.0, gumbel=g2)
    assert torch.equal(p1[:, :6], p2[:, :6]) and not torch.equal(p1[:, 6:], p2[:, 6:])


def test_same_generator_seed_same_alpha_and_poses():
    cfg = tiny_cfg()
    G = make(cfg)
    a, w, past = inputs(cfg)
    with torch.no_grad():
        r1 = sample(G, a, w, past, 12, 0.5, torch.Generator().manual_seed(42))
        r2 = sample(G, a, w, past, 12, 0.5, torch.Generator().manual_seed(42))
        r3 = sample(G, a, w, past, 12, 0.5, torch.Generator().manual_seed(43))
    assert torch.equal(r1[0], r2[0]) and torch.equal(r1[1], r2[1])
    assert not torch.equal(r1[1], r3[1])


def test_forced_state_is_one_hot_and_leaves_earlier_frames_alone():
    cfg = tiny_cfg()
    G = make(cfg)
    a, w, past = inputs(cfg, B=1, T=12)
    gum = gumbel_noise((1, 12, cfg.n_modules, cfg.n_states), torch.Generator().manual_seed(0))
    force = torch.full((1, 12, cfg.n_modules), -1)
    force[:, 5:9, 2] = 4
    with torch.no_grad():
        p0, al0 = sample(G, a, w, past, 12, 1.0, gumbel=gum)
        p1, al1 = sample(G, a, w, past, 12, 1.0, gumbel=gum, force=force)
    assert torch.equal(al1[0, 5:9, 2], torch.nn.functional.one_hot(torch.tensor([4] * 4), 5).float())
    assert torch.equal(p0[:, :5], p1[:, :5])
    assert not torch.allclose(p0[:, 5:9], p1[:, 5:9])


def test_forcing_makes_its_one_hot_states_on_the_model_s_device(monkeypatch):
    """The forced one-hot rows live where the scores do (a CUDA model forced a state with a CPU
    tensor before): every torch.eye of a forced rollout names the inputs' device."""
    cfg = tiny_cfg()
    a, w, past = inputs(cfg, B=1, T=12)
    force = torch.full((1, 12, cfg.n_modules), -1)
    force[:, 5:9, 2] = 4
    real, seen = torch.eye, []

    def eye(*args, **kw):
        seen.append(kw.get("device"))
        return real(*args, **kw)

    monkeypatch.setattr(torch, "eye", eye)
    for forget in (False, True):  # the frame loop, and every frame at once (no past read)
        G = make(cfg)
        if forget:
            G.forget_past()
        seen.clear()
        with torch.no_grad():
            sample(G, a, w, past, 12, 1.0, gumbel=gumbel_noise((1, 12, cfg.n_modules, cfg.n_states), None), force=force)
        assert seen and all(d is not None and torch.device(d) == a.device for d in seen), (forget, seen)


def test_sine_layer_is_sin_of_affine_with_torch_default_init():
    """Eq. 2: sin(W x + b), PyTorch's default nn.Linear init (paper sec. 4.1), no omega_0."""
    torch.manual_seed(0)
    layer = SineLayer(100, 50)
    torch.manual_seed(0)
    ref = torch.nn.Linear(100, 50)
    assert torch.equal(layer.linear.weight, ref.weight) and torch.equal(layer.linear.bias, ref.bias)
    x = torch.randn(7, 100)
    assert torch.allclose(layer(x), torch.sin(ref(x)))
    assert layer.linear.weight.abs().max() <= 1 / math.sqrt(100)


def test_siren_switch_initialisation_bounds():
    first = SineLayer(100, 50, 30.0, is_first=True, init="siren")
    hidden = SineLayer(100, 50, 30.0, init="siren")
    assert first.linear.weight.abs().max() <= 1 / 100
    assert hidden.linear.weight.abs().max() <= math.sqrt(6 / 100) / 30
    assert hidden.linear.weight.abs().max() > 0.8 * math.sqrt(6 / 100) / 30  # really uniform over the range
    x = torch.randn(3, 100)
    assert torch.allclose(hidden(x), torch.sin(30 * hidden.linear(x)))
    block = SRRFC(64, n_states=5)
    assert block.states.shape == (5, 64) and block.states.abs().max() <= 0.5
    assert block.states.abs().max() > 0.4  # U[-0.5, 0.5], not a narrower range


def _eq6_reference(block: SRRFC, x, T, g, residual=True):
    """The paper's eqs. 3-6 written out: alpha = softmax((x.s + g) / T); phi(x + sum alpha s)."""
    alpha = torch.softmax((x @ block.states.t() + g) / T, dim=-1)
    s_new = alpha @ block.states
    inp = x + s_new if residual else s_new
    return torch.sin(inp @ block.fc.linear.weight.t() + block.fc.linear.bias), alpha


@pytest.mark.parametrize("residual", [True, False])
def test_srrfc_is_equation_6(residual):
    torch.manual_seed(1)
    block = SRRFC(16, n_states=5, residual=residual)
    x = torch.randn(4, 16)
    g = gumbel_noise((4, 5), torch.Generator().manual_seed(2))
    out, alpha = block(x, 0.7, g)
    ref, ref_alpha = _eq6_reference(block, x, 0.7, g, residual)
    assert torch.allclose(out, ref, atol=1e-6) and torch.allclose(alpha, ref_alpha, atol=1e-6)
    # with a forced (one-hot) selection, x reaches the output only through the residual path
    force = torch.full((4,), 2)
    o1, _ = block(x, 0.7, g, force)
    o2, _ = block(x + torch.randn_like(x), 0.7, g, force)
    assert torch.equal(o1, o2) != residual


def test_hard_states_take_one_state_with_the_softmax_s_gradient():
    """model.hard_states: alpha is the one-hot of the soft alpha's argmax, the output eq. 6 with
    it; the gradient reaches the states and the input through the softmax (straight-through),
    where a plain one-hot would give the scores none."""
    torch.manual_seed(1)
    soft, hard = SRRFC(16, n_states=5), SRRFC(16, n_states=5, hard=True)
    hard.load_state_dict(soft.state_dict())
    x = torch.randn(6, 16, requires_grad=True)
    g = gumbel_noise((6, 5), torch.Generator().manual_seed(2))
    _, a_soft = soft(x, 0.7, g)
    out, a_hard = hard(x, 0.7, g)
    assert torch.allclose(a_hard.detach(), torch.eye(5)[a_soft.argmax(dim=-1)], atol=1e-6, rtol=0)
    ref = torch.sin((x + torch.eye(5)[a_soft.argmax(dim=-1)] @ hard.states) @ hard.fc.linear.weight.t() + hard.fc.linear.bias)
    assert torch.allclose(out, ref, atol=1e-6)
    w = torch.randn(out.shape, generator=torch.Generator().manual_seed(3))
    (out * w).sum().backward()
    detached = SRRFC(16, n_states=5)
    detached.load_state_dict(soft.state_dict())
    x2 = x.detach().clone().requires_grad_(True)
    onehot = torch.eye(5)[a_soft.argmax(dim=-1)]
    out2 = torch.sin((x2 + onehot @ detached.states) @ detached.fc.linear.weight.t() + detached.fc.linear.bias)
    (out2 * w).sum().backward()
    assert torch.allclose(out2, out, atol=1e-6)
    assert hard.states.grad.abs().sum() > 0 and not torch.allclose(hard.states.grad, detached.states.grad)
    assert not torch.allclose(x.grad, x2.grad)  # the scores' path: x . s_k


@pytest.mark.parametrize("residual", [True, False])
def test_state_spread_moves_the_mixture_from_the_states_mean(residual):
    """model.state_spread g: the module mixes s_mean + g (sum_k alpha_k s_k - s_mean), s_mean the
    mean state, with alpha the unspread one's (the scores read the learned states); g = 1 is eq. 6
    bit for bit, g = 0 gives every draw the mean state."""
    torch.manual_seed(1)
    block = SRRFC(16, n_states=5, residual=residual)
    x = torch.randn(6, 16)
    g1, g2 = (gumbel_noise((6, 5), torch.Generator().manual_seed(s)) for s in (2, 3))
    out, alpha = block(x, 0.7, g1)
    assert torch.equal(block(x, 0.7, g1, spread=1.0)[0], out)
    mean = block.states.mean(dim=0)
    lin = block.fc.linear
    for spread in (0.0, 2.5):
        got, got_alpha = block(x, 0.7, g1, spread=spread)
        assert torch.equal(got_alpha, alpha)
        s_new = mean + spread * (alpha @ block.states - mean)
        ref = torch.sin(((x if residual else 0) + s_new) @ lin.weight.t() + lin.bias)
        torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(block(x, 0.7, g1, spread=0.0)[0], block(x, 0.7, g2, spread=0.0)[0], rtol=0, atol=1e-6)


def test_state_spread_sets_how_far_samples_of_one_speech_are_apart():
    """Samples of one speech drawn with other noise: at spread 0 one motion, and further apart at
    spread 2 than at 1 (the states' differences doubled before the sines)."""
    cfg = tiny_cfg(past_frames=0)
    G = make(cfg)
    a, w, past = inputs(cfg, B=1, T=20)
    a, w, past = a.expand(4, -1, -1), w.expand(4, -1, -1), past.expand(4, -1, -1)
    gum = gumbel_noise((4, 20, cfg.n_modules, cfg.n_states), torch.Generator().manual_seed(5))
    apart = []
    for spread in (0.0, 1.0, 2.0):
        poses, _ = sample(G, a, w, past, 20, 1.0, gumbel=gum, spread=spread)
        apart.append(torch.cdist(poses.reshape(4, -1), poses.reshape(4, -1)).sum().item() / 12)
    assert apart[0] < 1e-5 < apart[1] and apart[2] > 1.5 * apart[1]


def test_states_off_gives_the_plain_fc_stack():
    """Fig. 4's "fully connected networks": tanh FC -> 5 sine FC -> FC, no skip connections."""
    cfg = tiny_cfg(use_states=False)
    G = make(cfg)
    a, w, past = inputs(cfg, B=2, T=1)
    x = torch.cat([a[:, : cfg.future_frames].reshape(2, -1), w[:, : cfg.future_frames].reshape(2, -1), past.reshape(2, -1)], 1)
    h = torch.tanh(G.fc_in(x))
    for block in G.blocks:
        h = torch.sin(block.fc.linear(h))
    with torch.no_grad():
        pose, _ = sample(G, a, w, past, 1, 1.0)
    assert torch.allclose(pose[:, 0], G.fc_out(h), atol=1e-5)


def test_teacher_forced_batch_equals_the_sequential_rollout():
    cfg = tiny_cfg(noise_hold=3)
    G = make(cfg)
    a, w, past = inputs(cfg, B=3, T=8)
    target = torch.randn(3, 8, D, generator=torch.Generator().manual_seed(4))
    noise = 0.1 * torch.randn(3, 8, D, generator=torch.Generator().manual_seed(5))
    mask = torch.rand(3, 8, generator=torch.Generator().manual_seed(6)) < 0.3
    gum = gumbel_noise((3, 8, cfg.n_modules, cfg.n_states), torch.Generator().manual_seed(7))
    with torch.no_grad():
        p1, a1 = loop(
            G,
            a,
            w,
            past,
            8,
            0.8,
            gumbel=gum,
            target=target,
            teacher=torch.ones(3, 8, dtype=torch.bool),
            past_noise=noise,
            past_mask=mask,
        )
        p2, a2 = tf(G, a, w, past, target, 0.8, gumbel=gum, past_noise=noise, past_mask=mask)
    assert torch.allclose(p1, p2, atol=1e-5) and torch.allclose(a1, a2, atol=1e-6)


def _window_inputs(cfg, B, L, seed, mask_p, word_width):
    """Training-window extras: true poses, fed-back pose noise, past-pose dropout mask, the word
    context before the window (None without one) and Gumbel noise."""
    gen = torch.Generator().manual_seed(seed)
    target = torch.randn(B, L, D, generator=gen)
    noise = 0.1 * torch.randn(B, L, D, generator=gen)
    mask = torch.rand(B, L, generator=gen) < mask_p
    before = torch.randn(B, cfg.word_context, word_width, generator=gen) if cfg.word_context else None
    gum = gumbel_noise((B, L, cfg.n_modules, cfg.n_states), gen)
    return target, dict(gumbel=gum, past_noise=noise, past_mask=mask, words_before=before), gen


@pytest.mark.parametrize("word_context", [0, 3])
def test_parallel_scheduled_sampling_converges_to_the_sequential_rollout(word_context):
    """After L passes the fed-back poses are the frame-by-frame rollout's, so the predictions and
    alphas equal it; with fewer passes the late frames differ (they were fed approximations), the
    first ``passes`` + 1 frames do not (they only see true poses or exact predictions)."""
    cfg = tiny_cfg(noise_hold=3, word_context=word_context)
    G = make(cfg)
    with torch.no_grad():  # an untrained net barely reads its past: make the feedback matter
        G.fc_in.weight[:, -cfg.past_frames * D :] *= 10.0
    B, L = 3, 8
    a, w, past = inputs(cfg, B=B, T=L)
    target, kw, gen = _window_inputs(cfg, B, L, 4, 0.2, w.shape[2])
    teacher = torch.rand(B, L, generator=gen) < 0.5
    with torch.no_grad():
        p_seq, a_seq = loop(G, a, w, past, L, 0.8, target=target, teacher=teacher, **kw)
        p_all, a_all = ps(G, a, w, past, target, teacher, 0.8, L, **kw)
        p_two, _ = ps(G, a, w, past, target, teacher, 0.8, 2, **kw)
    assert torch.allclose(p_seq, p_all, atol=1e-5) and torch.allclose(a_seq, a_all, atol=1e-6)
    assert torch.allclose(p_seq[:, :3], p_two[:, :3], atol=1e-5)
    rounding, approximation = (p_seq - p_all).abs().max(), (p_seq - p_two).abs().max()
    assert approximation > 100 * max(rounding, 1e-7)


def test_parallel_scheduled_sampling_with_true_poses_is_teacher_forcing_value_and_gradient():
    """All frames teacher-forced: whatever the passes, the value and every parameter's gradient are
    teacher forcing's (the reused speech product and the hand-written input-layer backward)."""
    cfg = tiny_cfg(noise_hold=2, word_context=3)
    B, L = 3, 7
    a, w, past = inputs(cfg, B=B, T=L)
    target, kw, _ = _window_inputs(cfg, B, L, 2, 0.3, w.shape[2])
    results = []
    for method in ("teacher_forced", "parallel_sampled"):
        G = make(cfg)
        if method == "teacher_forced":
            pose, alpha = tf(G, a, w, past, target, 0.9, **kw)
        else:
            pose, alpha = ps(G, a, w, past, target, torch.ones(B, L, dtype=torch.bool), 0.9, 2, **kw)
        ((pose**2).mean() + alpha[..., 0].mean()).backward()
        results.append((pose.detach(), {n: p.grad.clone() for n, p in G.named_parameters() if p.grad is not None}))
    (p0, g0), (p1, g1) = results
    assert torch.allclose(p0, p1, atol=1e-5) and g0.keys() == g1.keys() and "fc_in.weight" in g0
    for n in g0:
        assert torch.allclose(g0[n], g1[n], atol=1e-6, rtol=1e-4), n


def test_parallel_scheduled_sampling_gives_every_parameter_a_finite_gradient():
    cfg = tiny_cfg()
    G = make(cfg)
    B, L = 2, 6
    a, w, past = inputs(cfg, B=B, T=L)
    target = torch.randn(B, L, D, generator=torch.Generator().manual_seed(1))
    teacher = torch.zeros(B, L, dtype=torch.bool)
    pred, _ = ps(G, a, w, past, target, teacher, 1.0, 2)
    pred.sum().backward()
    grads = [p.grad for p in G.parameters() if p.requires_grad]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert any(g.abs().sum() > 0 for g in grads)


def test_noise_hold_keeps_each_draw_for_n_frames():
    cfg = tiny_cfg(noise_hold=4)
    G = make(cfg)
    a, w, past = inputs(cfg, B=1, T=10)
    gum = gumbel_noise((1, 10, cfg.n_modules, cfg.n_states), torch.Generator().manual_seed(0))
    held = gum.clone()
    held[:, 1:4], held[:, 5:8], held[:, 9:] = gum[:, :1], gum[:, 4:5], gum[:, 8:9]
    ref = make(tiny_cfg(noise_hold=1))
    with torch.no_grad():
        p1, a1 = sample(G, a, w, past, 10, 1.0, gumbel=gum)
        p2, a2 = sample(ref, a, w, past, 10, 1.0, gumbel=held)
        p3, _ = sample(G, a, w, past, 10, 1.0, torch.Generator().manual_seed(0))  # drawn inside: same rule
    assert torch.equal(p1, p2) and torch.equal(a1, a2)
    assert torch.isfinite(p3).all()


def test_noise_blend_fades_each_new_draw_in_causally_and_zero_is_the_plain_hold():
    """persistent_noise: blend 0 is hold_noise exactly; with blend b the first b frames after a
    switch lie between the previous draw and the new one, the new one's weight rising strictly; from
    offset b on, and in the first block, each frame is its own draw; a later draw never changes an
    earlier frame; and a blend as long as the hold is refused (here and by the Generator)."""
    from cgvu.model import hold_noise, persistent_noise

    hold, blend, T = 5, 3, 17
    per_frame = gumbel_noise((2, T, 3, 4), torch.Generator().manual_seed(1))
    draws = per_frame[:, ::hold]
    assert torch.equal(persistent_noise(draws, T, hold, 0), hold_noise(per_frame, hold))
    faded = persistent_noise(draws, T, hold, blend)
    held = hold_noise(per_frame, hold)
    for t in range(T):
        b, o = divmod(t, hold)
        if b == 0 or o >= blend:
            assert torch.equal(faded[:, t], held[:, t]), t
    for b in (1, 2, 3):
        prev, new = draws[:, b - 1], draws[:, b]
        w = [((faded[:, b * hold + o] - prev) / (new - prev)).mean().item() for o in range(blend) if b * hold + o < T]
        assert all(0 < x < 1 for x in w) and w == sorted(w) and len(set(round(x, 6) for x in w)) == len(w), w
    later = draws.clone()
    later[:, 2:] += 3.0
    changed = persistent_noise(later, T, hold, blend)
    assert torch.equal(changed[:, : 2 * hold], faded[:, : 2 * hold]) and not torch.equal(changed, faded)
    with pytest.raises(ValueError, match="noise_blend"):
        persistent_noise(draws, T, hold, hold)
    with pytest.raises(ValueError, match="noise_blend"):
        Generator(tiny_cfg(noise_hold=4, noise_blend=-1))


def test_a_blend_longer_than_the_hold_is_cut_to_the_hold_so_overriding_the_hold_works():
    """The default samples with noise_blend 5 at noise_hold 10; ``--set model.noise_hold=1`` (or 4)
    on it must still build and sample: the fade is cut to hold - 1 frames (none for a fresh draw
    every frame)."""
    from cgvu.config import preset
    from cgvu.model import effective_noise_blend

    default = preset("default").model
    assert (default.noise_hold, default.noise_blend, effective_noise_blend(default)) == (10, 5, 5)
    for hold, want in ((1, 0), (4, 3), (6, 5)):
        cfg = preset("default").with_overrides([f"model.noise_hold={hold}"]).model
        assert effective_noise_blend(cfg) == want
        Generator(ModelConfig(**{**cfg.__dict__, "pose_dim": D}))  # builds


def test_noise_blend_spreads_a_state_switch_over_frames():
    """With held noise the selection jumps at a new draw; blending moves part of that jump onto the
    next frames: the mean frame-to-frame alpha change into the first frame of a draw is smaller."""
    hold, T = 6, 36
    a, w, past = inputs(tiny_cfg(), B=4, T=T)
    gum = gumbel_noise((4, T, 5, 5), torch.Generator().manual_seed(3))
    jumps = {}
    for blend in (0, 4):
        cfg = tiny_cfg(noise_hold=hold, noise_blend=blend)
        G = make(cfg)
        with torch.no_grad():
            _, alphas = sample(G, a, w, past, T, 0.5, gumbel=gum, noise_blend=blend)
        change = (alphas[:, 1:] - alphas[:, :-1]).abs().sum(-1)  # (B, T - 1, M): into frame t + 1
        jumps[blend] = change[:, hold - 1 :: hold].mean().item()
    assert jumps[4] < 0.6 * jumps[0], jumps


@pytest.mark.parametrize(
    "kw",
    [
        dict(activation="relu"),
        dict(use_states=False),
        dict(residual=False),
        dict(srrfc_form="outer", sine_init="siren", omega_0=30.0),
    ],
)
def test_ablation_switches_build_and_run(kw):
    cfg = tiny_cfg(**kw)
    G = make(cfg)
    a, w, past = inputs(cfg)
    poses, alpha = loop(G, a, w, past, 12, 1.0, torch.Generator().manual_seed(0))
    assert torch.isfinite(poses).all()
    if not cfg.use_states:
        assert torch.equal(alpha, torch.zeros_like(alpha))
    if cfg.activation == "relu":
        assert not any(isinstance(m, SineLayer) for m in G.modules())


def test_bad_config_and_inputs_raise():
    with pytest.raises(ValueError, match="pose_dim"):
        Generator(ModelConfig())
    with pytest.raises(ValueError, match="activation"):
        Generator(tiny_cfg(activation="gelu"))
    with pytest.raises(ValueError, match="sine_init"):
        Generator(tiny_cfg(sine_init="xavier"))
    with pytest.raises(ValueError, match="srrfc_form"):
        Generator(tiny_cfg(srrfc_form="inner"))
    with pytest.raises(ValueError, match="smoothing"):
        Generator(tiny_cfg(smoothing="gaussian"))
    with pytest.raises(ValueError, match="temperature_mode"):
        Generator(tiny_cfg(temperature_mode="softmax"))
    with pytest.raises(ValueError, match="noise_hold"):
        Generator(tiny_cfg(noise_hold=0))
    with pytest.raises(ValueError, match="smoothing_weight"):
        Generator(tiny_cfg(smoothing_weight=0.5))
    with pytest.raises(ValueError, match="smoothing_passes"):
        Generator(tiny_cfg(smoothing_passes=0))
    with pytest.raises(ValueError, match="mel_norm"):
        Generator(tiny_cfg(mel_norm="utterance"))
    with pytest.raises(ValueError, match="sample_temperature"):
        Generator(tiny_cfg(sample_temperature=-1.0))
    cfg = tiny_cfg()
    G = make(cfg)
    a, w, past = inputs(cfg, T=5)
    with pytest.raises(ValueError, match="cover"):
        sample(G, a, w, past, 9, 1.0)


@pytest.mark.slow
def test_tiny_model_overfits_a_tiny_batch():
    cfg = tiny_cfg(hidden=64)
    torch.manual_seed(0)
    G = Generator(cfg)
    a, w, past = inputs(cfg, B=4, T=6)
    target = torch.randn(4, 6, D, generator=torch.Generator().manual_seed(5)) * 0.5
    opt = torch.optim.Adam(G.parameters(), lr=1e-3)
    gum = gumbel_noise((4, 6, cfg.n_modules, cfg.n_states), torch.Generator().manual_seed(1))
    teacher = torch.ones(4, 6, dtype=torch.bool)
    first = None
    for _ in range(300):
        pred, _ = loop(G, a, w, past, 6, 0.5, gumbel=gum, target=target, teacher=teacher)
        loss = ((pred - target) ** 2).mean()
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.02 * first


def test_categorical_temperature_equals_the_paper_at_t0_and_controls_variety():
    from cgvu.model import selection_args

    cfg = tiny_cfg(temperature_mode="categorical")
    G = make(cfg)
    paper = make(tiny_cfg())
    a, w, past = inputs(cfg, B=1, T=6)
    a, w, past = a.expand(64, -1, -1), w.expand(64, -1, -1), past.expand(64, -1, -1)
    gum = gumbel_noise((64, 6, cfg.n_modules, cfg.n_states), torch.Generator().manual_seed(0))
    assert selection_args(cfg, 0.5, 0.5) == (0.5, 1.0) and selection_args(tiny_cfg(), 2.0, 0.5) == (2.0, 1.0)
    with torch.no_grad():
        T, scale = selection_args(cfg, 0.5, 0.5)
        p_cat, _ = sample(G, a, w, past, 6, T, gumbel=gum, score_scale=scale)
        p_pap, _ = sample(paper, a, w, past, 6, 0.5, gumbel=gum)
        assert torch.equal(p_cat, p_pap)  # at the trained temperature: exactly the paper's sampling
        spread = []
        for temp in (0.1, 0.5, 5.0):
            T, scale = selection_args(cfg, temp, 0.5)
            _, al = sample(G, a, w, past, 6, T, gumbel=gum, score_scale=scale)
            spread.append(al.argmax(-1)[:, 0].float().std(0).mean().item())  # how the first frame's pick varies
    assert spread[0] <= spread[1] <= spread[2] and spread[2] > spread[0]


def test_word_context_windows_cover_past_words_and_stay_causal():
    """word_context C: frame t sees words t-C .. t+F-1. step() with that window gives what rollout
    gives; words before the first frame come from words_before (zeros when absent); a word at
    frame j reaches frames j-F+1 .. j+C and no others; teacher forcing agrees with the rollout."""
    C = 3
    cfg = tiny_cfg(word_context=C)
    G = make(cfg)
    a, w, past = inputs(cfg, B=2, T=12)
    before = torch.randn(2, C, cfg.word_dim, generator=torch.Generator().manual_seed(8))
    gum = gumbel_noise((2, 12, cfg.n_modules, cfg.n_states), torch.Generator().manual_seed(3))
    with torch.no_grad():
        poses, alphas = sample(G, a, w, past, 12, 0.7, gumbel=gum, words_before=before)
        full = torch.cat([before, w], 1)
        p = past
        for t in range(12):
            pose, _ = G.step(a[:, t : t + cfg.future_frames], full[:, t : t + C + cfg.future_frames], p, 0.7, gum[:, t])
            assert torch.allclose(pose, poses[:, t], atol=1e-5)
            p = torch.cat([p[:, 1:], pose[:, None]], 1)
        zeros = sample(G, a, w, past, 12, 0.7, gumbel=gum)[0]
        assert torch.equal(zeros, sample(G, a, w, past, 12, 0.7, gumbel=gum, words_before=torch.zeros_like(before))[0])
        assert not torch.allclose(zeros[:, 0], poses[:, 0])  # the context is seen at the first frame
        # a word at frame j = 6 first reaches frame 6 - F + 1 = 3 (its future window), and keeps
        # reaching frames up to 6 + C through the context; frames before 3 never change
        w2 = w.clone()
        w2[:, 6] += 5.0
        moved = sample(G, a, w2, past, 12, 0.7, gumbel=gum, words_before=before)[0]
        assert torch.equal(moved[:, :3], poses[:, :3]) and not torch.allclose(moved[:, 3], poses[:, 3])
        target = torch.randn(2, 12, D, generator=torch.Generator().manual_seed(4))
        forced = tf(G, a, w, past, target, 0.7, gumbel=gum, words_before=before)[0]
        seq = loop(
            G, a, w, past, 12, 0.7, gumbel=gum, target=target, teacher=torch.ones(2, 12, dtype=torch.bool), words_before=before
        )[0]
        assert torch.allclose(forced, seq, atol=1e-5)
        with pytest.raises(ValueError, match="word_context"):
            sample(G, a, w, past, 12, 0.7, words_before=before[:, :1])
    # without the switch the input layer is the paper's (future words only)
    assert make(tiny_cfg()).fc_in.in_features + C * cfg.word_dim == G.fc_in.in_features


@pytest.mark.parametrize("kw", [{}, {"word_context": 6}, {"use_states": False}])
def test_samples_of_one_speech_share_its_projection_with_the_same_bits(kw):
    """The pipeline passes one speech expanded to every sample (batch stride 0); the rollout then
    windows and projects it once. Same poses and alphas, bit for bit, as separate copies."""
    cfg = tiny_cfg(hidden=64, **kw)
    G = make(cfg)
    a, w, _ = inputs(cfg, B=1, T=40)
    past = torch.randn(4, cfg.past_frames, cfg.pose_dim, generator=torch.Generator().manual_seed(2))
    gum = gumbel_noise((4, 40, cfg.n_modules, cfg.n_states), torch.Generator().manual_seed(3))
    before = torch.randn(1, cfg.word_context, cfg.word_dim) if cfg.word_context else None
    runs = []
    for expand in (True, False):
        aa, ww = a.expand(4, -1, -1), w.expand(4, -1, -1)
        bb = None if before is None else before.expand(4, -1, -1)
        if not expand:
            aa, ww = aa.contiguous(), ww.contiguous()
            bb = None if bb is None else bb.contiguous()
        assert (aa.stride(0) == 0) == expand
        with torch.inference_mode():
            runs.append(sample(G, aa, ww, past, 40, 0.5, gumbel=gum, words_before=bb))
    assert torch.equal(runs[0][0], runs[1][0]) and torch.equal(runs[0][1], runs[1][1])


@pytest.mark.parametrize(
    "kw",
    [
        {"noise_hold": 3},
        {"noise_hold": 4, "noise_blend": 3},
        {"activation": "relu"},
        {"residual": False},
        {"omega_0": 30.0, "sine_init": "siren"},
    ],
)
def test_a_model_that_does_not_read_its_past_samples_every_frame_at_once(monkeypatch, kw):
    """A model whose past-pose weights are all zero (train.past_dropout = 1, the shipped default)
    has no frame that depends on another: sampling computes all frames together, in chunks
    (cgvu.sampling.frames_at_once). The poses and alphas equal the frame loop's (which still adds the
    zero past products) to float rounding: with held and fading noise, forced states (also one
    forcing and one noise batch for every sample), no noise and no forcing (the pipeline's usual
    call), one sample, chunks that do not divide the length, and one speech expanded to every
    sample (its first product shared). The same bits on every run; and the frames and samples
    differ. (The same bits on 1 and 2 process threads: tests/test_fast_pipeline.py.)"""
    from cgvu.threads import one_torch_thread

    cfg = tiny_cfg(**kw)
    tol = 1e-4 if cfg.omega_0 > 1 else 1e-5  # omega_0 = 30 amplifies the rounding of each layer
    G = make(cfg)
    G.forget_past()
    a, w, _ = inputs(cfg, B=1, T=17)
    a, w = a.expand(3, -1, -1), w.expand(3, -1, -1)
    past = torch.randn(3, cfg.past_frames, cfg.pose_dim, generator=torch.Generator().manual_seed(1))
    gumbel = gumbel_noise((3, 17, cfg.n_modules, cfg.n_states), torch.Generator().manual_seed(3))
    force = torch.full((3, 17, cfg.n_modules), -1, dtype=torch.long)
    force[2, 4:9, 1] = 2
    calls = []
    monkeypatch.setattr(sampling, "frames_at_once", _counting(sampling.frames_at_once, calls))

    def run(chunk=512, aa=a, ww=w, pp=past, **kw):
        monkeypatch.setattr(sampling, "FRAME_CHUNK", chunk)
        kw = {"gumbel": gumbel, "force": force, **kw}
        with torch.inference_mode(), one_torch_thread():  # as the pipeline samples
            return sample(G, aa, ww, pp, 17, 0.5, noise_blend=cfg.noise_blend, **kw)

    cases = {  # name: rollout arguments
        "noise and forcing": {},
        "chunks of 5": {"chunk": 5},
        "speech copied per sample": {"aa": a.contiguous(), "ww": w.contiguous()},
        "one noise and one forcing for all": {"gumbel": gumbel[2:], "force": force[2:]},
        "no noise, no forcing": {"gumbel": None, "force": None},
        "one sample": {"aa": a[:1], "ww": w[:1], "pp": past[:1], "gumbel": gumbel[:1], "force": force[:1]},
    }
    at_once = {name: run(**args) for name, args in cases.items()}
    assert len(calls) == len(cases)
    again = run()
    assert torch.equal(again[0], at_once["noise and forcing"][0]) and torch.equal(again[1], at_once["noise and forcing"][1])
    for name in ("chunks of 5", "speech copied per sample"):
        torch.testing.assert_close(at_once[name], at_once["noise and forcing"], rtol=tol, atol=tol, msg=lambda m: f"{name}: {m}")
    monkeypatch.setattr(sampling, "_SKIP_UNREAD_PAST", False)  # the frame loop, past products and all
    n_calls = len(calls)
    for name, args in cases.items():
        looped = run(**args)
        torch.testing.assert_close(at_once[name], looped, rtol=tol, atol=tol, msg=lambda m: f"{name}: {m}")
    assert len(calls) == n_calls
    poses, alphas = at_once["noise and forcing"]
    assert torch.equal(alphas[2, 4:9, 1], torch.eye(cfg.n_states)[2].expand(5, -1))  # forced
    assert torch.equal(at_once["one noise and one forcing for all"][1][:, 4:9, 1], torch.eye(cfg.n_states)[2].expand(3, 5, -1))
    assert not torch.equal(poses[:, 0], poses[:, 1])  # it does move
    assert not torch.equal(poses[0], poses[1])  # and the samples differ


def _counting(fn, calls):
    def wrapped(*args, **kwargs):
        calls.append(1)
        return fn(*args, **kwargs)

    return wrapped


def test_cgvu_0_1_srrfc_form_still_builds_and_says_when_it_goes():
    from cgvu.layers import OUTER_FORM_REMOVAL

    with pytest.warns(DeprecationWarning, match=OUTER_FORM_REMOVAL):
        make(tiny_cfg(srrfc_form="outer"))
