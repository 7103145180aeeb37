"""The generator and discriminator: shapes, causality, determinism, forcing, ablations, overfitting."""
import math

import pytest
import torch

from cgvu.config import ModelConfig
from cgvu.layers import SRRFC, SineLayer, gumbel_noise
from cgvu.model import Discriminator, Generator

D = 3 + 6 * 4  # a 4-joint skeleton


def tiny_cfg(**kw) -> ModelConfig:
    base = dict(pose_dim=D, hidden=32, past_frames=3, future_frames=4, n_modules=5, n_states=5, disc_frames=4)
    base.update(kw)
    return ModelConfig(**base)


def inputs(cfg, B=2, T=12, seed=0):
    g = torch.Generator().manual_seed(seed)
    n = T + cfg.future_frames - 1
    return (torch.randn(B, n, cfg.audio_dim, generator=g), torch.randn(B, n, cfg.word_dim, generator=g),
            torch.randn(B, cfg.past_frames, cfg.pose_dim, generator=g))


def make(cfg, seed=0):
    torch.manual_seed(seed)
    return Generator(cfg).eval()


def test_shapes_and_alpha_is_a_distribution():
    cfg = tiny_cfg()
    G = make(cfg)
    a, w, past = inputs(cfg, B=3, T=7)
    poses, alpha = G.rollout(a, w, past, 7, 1.0, torch.Generator().manual_seed(1))
    assert poses.shape == (3, 7, D)
    assert alpha.shape == (3, 7, cfg.n_modules, cfg.n_states)
    assert torch.allclose(alpha.sum(-1), torch.ones(3, 7, cfg.n_modules), atol=1e-5)
    pose, al = G.step(a[:, :cfg.future_frames], w[:, :cfg.future_frames], past, 1.0)
    assert pose.shape == (3, D) and al.shape == (3, cfg.n_modules, cfg.n_states)
    logits = Discriminator(cfg)(torch.randn(5, cfg.disc_frames, D))
    assert logits.shape == (5,)


def test_rollout_equals_stepwise_generation():
    """The speech-projection shortcut in rollout gives what step() gives frame by frame."""
    cfg = tiny_cfg()
    G = make(cfg)
    a, w, past = inputs(cfg, T=9)
    gum = gumbel_noise((2, 9, cfg.n_modules, cfg.n_states), torch.Generator().manual_seed(3))
    with torch.no_grad():
        poses, alphas = G.rollout(a, w, past, 9, 0.7, gumbel=gum)
        p = past
        for t in range(9):
            pose, al = G.step(a[:, t:t + cfg.future_frames], w[:, t:t + cfg.future_frames], p, 0.7, gum[:, t])
            assert torch.allclose(pose, poses[:, t], atol=1e-5)
            assert torch.allclose(al, alphas[:, t], atol=1e-6)
            p = torch.cat([p[:, 1:], pose[:, None]], 1)


@pytest.mark.parametrize("changed", [6, 10])
def test_causality_future_speech_never_changes_earlier_frames(changed):
    """Speech frame j is seen first by the pose at frame j - F + 1; earlier poses must not move."""
    cfg = tiny_cfg()
    G = make(cfg)
    a, w, past = inputs(cfg, B=1, T=14)
    gum = gumbel_noise((1, 14, cfg.n_modules, cfg.n_states), torch.Generator().manual_seed(0))
    with torch.no_grad():
        p0, al0 = G.rollout(a, w, past, 14, 1.0, gumbel=gum)
        a2, w2 = a.clone(), w.clone()
        a2[:, changed] += 5.0
        w2[:, changed] -= 5.0
        p1, al1 = G.rollout(a2, w2, past, 14, 1.0, gumbel=gum)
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
        p1, _ = G.rollout(a, w, past, 10, 1.0, gumbel=g1)
        p2, _ = G.rollout(a, w, past, 10, 1.0, gumbel=g2)
    assert torch.equal(p1[:, :6], p2[:, :6]) and not torch.equal(p1[:, 6:], p2[:, 6:])


def test_same_generator_seed_same_alpha_and_poses():
    cfg = tiny_cfg()
    G = make(cfg)
    a, w, past = inputs(cfg)
    with torch.no_grad():
        r1 = G.rollout(a, w, past, 12, 0.5, torch.Generator().manual_seed(42))
        r2 = G.rollout(a, w, past, 12, 0.5, torch.Generator().manual_seed(42))
        r3 = G.rollout(a, w, past, 12, 0.5, torch.Generator().manual_seed(43))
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
        p0, al0 = G.rollout(a, w, past, 12, 1.0, gumbel=gum)
        p1, al1 = G.rollout(a, w, past, 12, 1.0, gumbel=gum, force=force)
    assert torch.equal(al1[0, 5:9, 2], torch.nn.functional.one_hot(torch.tensor([4] * 4), 5).float())
    assert torch.equal(p0[:, :5], p1[:, :5])
    assert not torch.allclose(p0[:, 5:9], p1[:, 5:9])


def test_siren_initialisation_bounds():
    first = SineLayer(100, 50, 30.0, is_first=True)
    hidden = SineLayer(100, 50, 30.0)
    assert first.linear.weight.abs().max() <= 1 / 100
    assert hidden.linear.weight.abs().max() <= math.sqrt(6 / 100) / 30
    assert hidden.linear.weight.abs().max() > 0.8 * math.sqrt(6 / 100) / 30  # really uniform over the range
    block = SRRFC(64, n_states=5)
    assert block.states.shape == (5, 64) and block.states.abs().max() <= 0.5


@pytest.mark.parametrize("kw", [dict(activation="relu"), dict(use_states=False), dict(residual=False)])
def test_ablation_switches_build_and_run(kw):
    cfg = tiny_cfg(**kw)
    G = make(cfg)
    a, w, past = inputs(cfg)
    poses, alpha = G.rollout(a, w, past, 12, 1.0, torch.Generator().manual_seed(0))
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
    cfg = tiny_cfg()
    G = make(cfg)
    a, w, past = inputs(cfg, T=5)
    with pytest.raises(ValueError, match="cover"):
        G.rollout(a, w, past, 9, 1.0)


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
        pred, _ = G.rollout(a, w, past, 6, 0.5, gumbel=gum, target=target, teacher=teacher)
        loss = ((pred - target) ** 2).mean()
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.02 * first
