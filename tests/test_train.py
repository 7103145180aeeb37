"""Training on real cached features: finite losses, loadable checkpoints, determinism, resume,
the temperature schedule, and data-parallel equivalence (2 CPU processes with gloo)."""

import copy
import csv
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from cgvu import checkpoint as ckpt
from cgvu.config import Config
from cgvu.train import temperature_at, train

FAST = [
    "model.hidden=32",
    "model.past_frames=4",
    "model.future_frames=6",
    "model.disc_frames=4",
    "train.batch_size=8",
    "train.rollout=6",
    "train.steps_per_epoch=3",
    "train.val_windows=8",
]


def fast_cfg(*extra) -> Config:
    return Config().with_overrides(FAST + list(extra))


def weights(path):
    return torch.load(path, weights_only=True)["generator"]


def test_two_epochs_give_finite_losses_and_a_loadable_self_contained_checkpoint(tiny_corpus, tiny_features, tmp_path):
    out = tmp_path / "run"
    model_path = train(tiny_corpus, out, fast_cfg("train.epochs=2"), progress=False, features=tiny_features)
    rows = list(csv.DictReader(open(out / "losses.csv")))
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    for r in rows:
        for k in ("train_loss", "train_mse", "val_mse", "d_loss", "g_adv", "entropy"):
            assert math.isfinite(float(r[k])), k
    payload = torch.load(model_path, weights_only=True)  # no pickled objects
    assert payload["format"] == "cgvu-model" and payload["format_version"] == ckpt.FORMAT_VERSION
    m = ckpt.load(model_path)
    assert m.skeleton.n_joints == 51 and m.config.model.pose_dim == 3 + 6 * 51
    assert m.pca.components.shape[0] == 32
    assert m.info["epochs_trained"] == 2 and len(m.info["history"]) == 2
    assert json.loads((out / "config.json").read_text())["train"]["epochs"] == 2


def test_same_seed_same_weights_and_other_seed_differs(tiny_corpus, tiny_features, tmp_path):
    a = train(tiny_corpus, tmp_path / "a", fast_cfg("train.epochs=1"), progress=False, features=tiny_features)
    b = train(tiny_corpus, tmp_path / "b", fast_cfg("train.epochs=1"), progress=False, features=tiny_features)
    c = train(tiny_corpus, tmp_path / "c", fast_cfg("train.epochs=1", "train.seed=1"), progress=False, features=tiny_features)
    wa, wb, wc = weights(a), weights(b), weights(c)
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert not all(torch.equal(wa[k], wc[k]) for k in wa)


@pytest.mark.parametrize(
    "extra", [(), ("train.audio_offset_std=0.25", "train.audio_noise_std=0.3")], ids=["plain", "speech_augmented"]
)
def test_resume_ends_where_an_uninterrupted_run_ends(tiny_corpus, tiny_features, tmp_path, extra):
    cfg = fast_cfg("train.epochs=3", *extra)
    full = train(tiny_corpus, tmp_path / "full", cfg, progress=False, features=tiny_features)
    # "killed" after epoch 1: stop as epoch 2 begins, then resume
    calls = {"n": 0}

    def stop_in_epoch_2():
        calls["n"] += 1
        return calls["n"] > 3 + 1  # 3 steps of epoch 1, then one step into epoch 2

    part = tmp_path / "part"
    train(tiny_corpus, part, cfg, progress=False, features=tiny_features, should_stop=stop_in_epoch_2)
    assert torch.load(part / "checkpoint.pt", weights_only=True)["epoch"] == 1
    resumed = train(tiny_corpus, part, cfg, resume=True, progress=False, features=tiny_features)
    wf, wr = weights(full), weights(resumed)
    assert all(torch.equal(wf[k], wr[k]) for k in wf)
    rows = list(csv.DictReader(open(part / "losses.csv")))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3]


def test_refuses_to_overwrite_a_run_and_to_resume_nothing(tiny_corpus, tiny_features, tmp_path):
    train(tiny_corpus, tmp_path / "r", fast_cfg("train.epochs=1"), progress=False, features=tiny_features)
    with pytest.raises(FileExistsError, match="--resume"):
        train(tiny_corpus, tmp_path / "r", fast_cfg("train.epochs=1"), progress=False, features=tiny_features)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train(tiny_corpus, tmp_path / "empty", fast_cfg(), resume=True, progress=False, features=tiny_features)


def test_a_diverged_epoch_keeps_the_last_checkpoint(tiny_corpus, tiny_features, tmp_path, monkeypatch, caplog):
    """A loss that turns NaN stops training with a message and leaves epoch 1's files as they were
    (it had overwritten model.pt and checkpoint.pt with NaN weights); a resume with other training
    settings says which; checkpoint_every 0 is refused before any epoch."""
    from cgvu import train as train_mod

    real = train_mod.Trainer.validate
    calls = {"n": 0}

    def nan_in_epoch_2(self, temp):
        calls["n"] += 1
        return real(self, temp) if calls["n"] == 1 else float("nan")

    monkeypatch.setattr(train_mod.Trainer, "validate", nan_in_epoch_2)
    out = tmp_path / "r"
    with pytest.raises(RuntimeError, match="diverged in epoch 2.*epoch 1 is kept"):
        train(tiny_corpus, out, fast_cfg("train.epochs=3"), progress=False, features=tiny_features)
    assert torch.load(out / "checkpoint.pt", weights_only=True)["epoch"] == 1
    assert [int(r["epoch"]) for r in csv.DictReader(open(out / "losses.csv"))] == [1]
    assert all(torch.isfinite(v).all() for v in weights(out / "model.pt").values())
    monkeypatch.setattr(train_mod.Trainer, "validate", real)
    with caplog.at_level("WARNING", logger="cgvu.train"):
        cfg = fast_cfg("train.epochs=2", "train.lr_g=1e-4")
        train(tiny_corpus, out, cfg, resume=True, progress=False, features=tiny_features)
    assert "train.lr_g 5e-05 -> 0.0001" in caplog.text and "train.epochs" not in caplog.text
    with pytest.raises(ValueError, match="checkpoint_every must be >= 1"):
        train(tiny_corpus, tmp_path / "z", fast_cfg("train.checkpoint_every=0"), progress=False, features=tiny_features)


def test_temperature_is_the_papers_schedule():
    """T = max(0.5, 3 exp(-0.1 e)) (paper sec. 4.1, with the sign typo corrected)."""
    tc = Config().train
    assert (tc.temp_start, tc.temp_end, tc.temp_rate) == (3.0, 0.5, 0.1)
    temps = [temperature_at(e, tc) for e in range(tc.epochs)]
    assert temps[0] == 3.0 and temps[-1] == 0.5
    assert math.isclose(temperature_at(10, tc), 3 * math.exp(-1.0))
    assert temperature_at(17, tc) > 0.5 and temperature_at(18, tc) == 0.5  # 3 e^-1.8 = 0.496
    assert all(b <= a for a, b in zip(temps, temps[1:]))


def test_entropy_terms():
    """per_alpha (eq. 9): mean entropy of every alpha; marginal: entropy of the mean alpha."""
    from cgvu.train import _entropy

    onehots = torch.nn.functional.one_hot(torch.tensor([0, 1, 2, 3, 4] * 2), 5).float().reshape(2, 5, 1, 5)
    assert _entropy(onehots, "per_alpha", None).item() == pytest.approx(0.0, abs=1e-6)
    assert _entropy(onehots, "marginal", None).item() == pytest.approx(math.log(5), rel=1e-5)
    uniform = torch.full((2, 3, 4, 5), 0.2)
    assert _entropy(uniform, "per_alpha", None).item() == pytest.approx(math.log(5), rel=1e-5)
    with pytest.raises(ValueError, match="entropy"):
        _entropy(uniform, "batch", None)


def test_presets_differ_from_the_paper_only_by_named_switches():
    from cgvu.config import FIG4, PRESETS, preset

    paper = preset("paper")
    assert paper == Config()
    assert (paper.model.omega_0, paper.model.sine_init, paper.model.srrfc_form) == (1.0, "torch", "paper")
    assert (paper.train.entropy, paper.train.epochs, paper.model.smoothing) == ("per_alpha", 500, "alternate")
    assert (paper.train.sched_sampling_max, paper.train.past_noise_std) == (0.0, 0.0)  # teacher forcing
    for name in FIG4:
        cfg = preset(name)
        assert cfg.train == paper.train.__class__(**{**paper.train.__dict__, "use_gan": cfg.train.use_gan})
    assert preset("fc_relu").model.activation == "relu" and not preset("fc_sine").model.use_states
    assert not preset("sr_no_residual").model.residual and preset("srrfc").model.use_states
    assert preset("default") != paper and set(PRESETS) >= {"paper", "default", *FIG4}
    with pytest.raises(ValueError, match="unknown configuration"):
        preset("nope")


def test_version_1_checkpoint_configs_migrate():
    from cgvu.config import migrate

    v1 = {"model": {"omega_0": 30.0, "hidden": 384}, "train": {"temp_decay_fraction": 0.6, "epochs": 100}}
    cfg = Config.from_dict(migrate(v1, 1))
    assert (cfg.model.sine_init, cfg.model.srrfc_form, cfg.model.smoothing) == ("siren", "outer", "every_frame")
    assert cfg.train.entropy == "marginal"
    assert cfg.train.temp_rate == pytest.approx(math.log(6) / 60)  # reached 0.5 after 60 % of 100 epochs


def test_teacher_forced_step_matches_the_sequential_rollout(tiny_corpus, tiny_features, tmp_path):
    """With pure teacher forcing the trainer batches the window; scheduled sampling with p = 0
    forced through the frame-by-frame path trains to the same weights (float tolerance)."""
    from cgvu import train_forward
    from cgvu.model import Draws, Feedback
    from cgvu.train import Trainer

    cfg = fast_cfg("train.epochs=1", "train.past_noise_std=0.1", "train.past_dropout=0.2", "train.lambda_velocity=0.5")
    a = Trainer(tiny_features, cfg, tmp_path / "a", {})
    b = Trainer(tiny_features, cfg, tmp_path / "b", {})
    calls = {"n": 0}
    orig = train_forward.teacher_forced

    def counting(*args, **kw):
        calls["n"] += 1
        return orig(*args, **kw)

    train_forward.teacher_forced = counting
    try:
        for _ in range(3):
            a.step(1.0, 0.0)
    finally:
        train_forward.teacher_forced = orig
    assert calls["n"] == 3

    def frame_by_frame(G, speech, past, fb, T, gumbel=None):  # the paper's loop, every pose the true one
        teacher = torch.ones(fb.target.shape[:2], dtype=torch.bool)
        return G.rollout(
            speech, past, fb.target.shape[1], Draws(T, gumbel=gumbel), Feedback(fb.target, teacher, fb.past_noise, fb.past_mask)
        )

    train_forward.teacher_forced = frame_by_frame
    try:
        for _ in range(3):
            b.step(1.0, 0.0)
        wa, wb = a.G.state_dict(), b.G.state_dict()
        assert all(torch.allclose(wa[k], wb[k], atol=1e-5) for k in wa)
    finally:
        train_forward.teacher_forced = orig


def test_broken_and_foreign_checkpoints_fail_clearly(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ckpt.CheckpointError, match="not a loadable"):
        ckpt.load(bad)
    torch.save({"format": "cgvu-model", "format_version": 999}, tmp_path / "v.pt")
    with pytest.raises(ckpt.CheckpointError, match="version 999"):
        ckpt.load(tmp_path / "v.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(ckpt.CheckpointError, match="not a cgvu checkpoint"):
        ckpt.load(tmp_path / "other.pt")
    from tests.random_model import random_checkpoint

    good = random_checkpoint(tmp_path / "rec.pt", mel_norm="recording")
    assert ckpt.load(good).norm.mel_speech_mean is not None
    payload = torch.load(good, weights_only=True)
    del payload["stats"]["mel_speech_mean"]  # a recording-normalised model without its training speech mean
    torch.save(payload, tmp_path / "lacking.pt")
    with pytest.raises(ckpt.CheckpointError, match="mel_speech_mean"):
        ckpt.load(tmp_path / "lacking.pt")


def test_the_same_payload_saves_to_the_same_bytes(tmp_path):
    """checkpoint.save writes through a temporary file; the zip's folder is torch's fixed "archive",
    not that file's random name, so re-shipping unchanged weights leaves the file's bytes as they
    were (it rewrote them every time before) and the model still loads."""
    import zipfile

    from tests.random_model import random_checkpoint

    src = random_checkpoint(tmp_path / "src.pt")
    payload = torch.load(src, weights_only=True)
    a, b = ckpt.save(payload, tmp_path / "a.pt"), ckpt.save(payload, tmp_path / "sub" / "b.pt")
    assert a.read_bytes() == b.read_bytes()
    assert {n.split("/")[0] for n in zipfile.ZipFile(a).namelist()} == {"archive"}
    assert not list(tmp_path.glob(".*.tmp*")) and not list((tmp_path / "sub").glob(".*.tmp*"))
    assert torch.equal(ckpt.load(b).generator.fc_in.weight, ckpt.load(src).generator.fc_in.weight)


def test_cli_train_with_set_overrides(tiny_corpus, tmp_path):
    out = tmp_path / "cli"
    args = ["train", str(tiny_corpus), "--out", str(out), "--epochs", "1", "--set", *FAST, "model.activation=relu"]
    from cgvu.cli import main

    assert main(args) == 0
    assert ckpt.load(out / "model.pt").config.model.activation == "relu"
    assert main(["train", str(tiny_corpus), "--out", str(tmp_path / "x"), "--set", "model.nope=1"]) == 2


def test_data_parallel_two_processes_match_single_process(tiny_corpus, tiny_features, tmp_path):
    """torchrun --nproc_per_node 2 (gloo) computes what one process computes on the whole batch."""
    single = train(tiny_corpus, tmp_path / "single", fast_cfg("train.epochs=1"), progress=False, features=tiny_features)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node",
        "2",
        "--master_port",
        "29517",
        "-m",
        "cgvu",
        "train",
        str(tiny_corpus),
        "--out",
        str(tmp_path / "ddp"),
        "--config",
        "paper",
        "--set",
        *FAST,
        "train.epochs=1",
        "train.device=cpu",
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ws, wd = weights(single), weights(tmp_path / "ddp" / "model.pt")
    for k in ws:
        assert torch.allclose(ws[k], wd[k], atol=1e-5, rtol=1e-4), k
    in_checkpoint = torch.load(tmp_path / "single" / "checkpoint.pt", weights_only=True)["generator"]
    assert all(torch.equal(ws[k], in_checkpoint[k]) for k in ws)  # model.pt holds the checkpoint's weights


def _windows_with_and_without(tiny_features, L: int, P: int, Fw: int, **switch):
    """Training windows without and with a ModelConfig switch, the sequences they were cut from, and
    four window indices to gather (first, fourth, middle, last)."""
    from cgvu.config import ModelConfig
    from cgvu.train import build_windows

    plain = build_windows(tiny_features, "train", ModelConfig(past_frames=P, future_frames=Fw), L)
    other = build_windows(tiny_features, "train", ModelConfig(past_frames=P, future_frames=Fw, **switch), L)
    seqs = [s for s in tiny_features.split("train") if s.n_frames >= L]
    idx = torch.tensor([0, 3, len(other.win_seq) // 2, len(other.win_seq) - 1])
    return plain, other, seqs, idx


def test_word_context_windows_hold_the_words_before_each_window(tiny_features):
    """With model.word_context C the gathered words start C frames before the window: the
    sequence's own word features, zeros (no word) before its first frame; audio and poses are the
    same windows as without the switch, and a trainer with the switch trains and validates."""
    import numpy as np

    from cgvu.timeline import pad_speech
    from cgvu.train import Trainer

    C, L, P, Fw = 7, 6, 4, 6
    plain, ctx, seqs, idx = _windows_with_and_without(tiny_features, L, P, Fw, word_context=C)
    a0, w0, p0, t0 = plain.gather(idx, L, P, Fw)
    a1, w1, p1, t1 = ctx.gather(idx, L, P, Fw)
    assert torch.equal(a0, a1) and torch.equal(p0, p1) and torch.equal(t0, t1)
    assert w1.shape == (len(idx), C + L + Fw - 1, w0.shape[2]) and torch.equal(w1[:, C:], w0)
    for k, i in enumerate(idx.tolist()):
        s, start = seqs[int(ctx.win_seq[i])], int(ctx.win_t0[i])
        _, wf = pad_speech(tiny_features.norm.mel(s.mel), s.word_feats, Fw, tiny_features.norm.silence_mel)
        want = np.concatenate([np.zeros((C, wf.shape[1]), np.float32), wf])[start : start + C + L + Fw - 1]
        assert np.array_equal(w1[k].numpy(), want), (k, start)
    assert int(ctx.win_t0[0]) == 0 and not w1[0, :C].any()  # the first window: nothing before the start
    tr = Trainer(tiny_features, fast_cfg("model.word_context=5", "train.epochs=1", "train.sched_sampling_max=0.5"), None, {})
    out = tr.step(1.0, 0.5)
    assert math.isfinite(out["loss"]) and math.isfinite(tr.validate(1.0))


def test_parallel_scheduled_sampling_switch(tiny_features):
    """train.sched_sampling_passes: the same first loss as the frame-by-frame rollout when the
    passes cover the window (the same forward), another gradient (none through the fed-back poses),
    and seeded steps that repeat exactly."""
    from cgvu.train import Trainer

    base = ["train.epochs=1", "train.sched_sampling_max=0.5", "train.past_noise_std=0.1", "train.past_dropout=0.2"]
    L = fast_cfg(*base).train.rollout
    seq = Trainer(tiny_features, fast_cfg(*base), None, {})
    full = Trainer(tiny_features, fast_cfg(*base, f"train.sched_sampling_passes={L}"), None, {})
    a, b = seq.step(1.0, 0.5), full.step(1.0, 0.5)
    assert a["mse"] == pytest.approx(b["mse"], rel=1e-5) and a["loss"] == pytest.approx(b["loss"], rel=1e-5)
    ga, gb = seq.G.fc_in.weight.grad, full.G.fc_in.weight.grad  # the step's gradients (kept until the next step)
    assert (ga - gb).norm() > 1e-3 * ga.norm()  # the sequential gradient runs through the fed-back poses
    runs = [Trainer(tiny_features, fast_cfg(*base, "train.sched_sampling_passes=2"), None, {}) for _ in range(2)]
    assert [r.step(1.0, 0.5) for r in runs[:1] for _ in range(2)] == [r.step(1.0, 0.5) for r in runs[1:] for _ in range(2)]
    with pytest.raises(ValueError, match="sched_sampling_passes"):
        Trainer(tiny_features, fast_cfg(*base, "train.sched_sampling_passes=-1"), None, {})


def test_phrase_feature_windows_add_the_phrase_vector_to_each_word_frame(tiny_features):
    """With model.phrase_features each word frame holds the word's vector and then its phrase's:
    the first half is the plain windows, the second the sequence's phrase features; a trainer with
    the switch trains and validates."""
    import numpy as np

    from cgvu.representation import pose_dim
    from cgvu.timeline import pad_speech
    from cgvu.train import Trainer

    L, P, Fw = 6, 4, 6
    plain, phr, seqs, idx = _windows_with_and_without(tiny_features, L, P, Fw, phrase_features=True)
    _, w0, _, _ = plain.gather(idx, L, P, Fw)
    _, w1, _, _ = phr.gather(idx, L, P, Fw)
    assert w1.shape == (len(idx), L + Fw - 1, 64) and torch.equal(w1[:, :, :32], w0)
    assert w1[:, :, 32:].any()
    for k, i in enumerate(idx.tolist()):
        s, start = seqs[int(phr.win_seq[i])], int(phr.win_t0[i])
        _, pf = pad_speech(tiny_features.norm.mel(s.mel), s.phrase_feats, Fw, tiny_features.norm.silence_mel)
        assert np.array_equal(w1[k, :, 32:].numpy(), pf[start : start + L + Fw - 1]), (k, start)
    tr = Trainer(tiny_features, fast_cfg("model.phrase_features=true", "model.word_context=5", "train.epochs=1"), None, {})
    assert tr.G.fc_in.in_features == 6 * 27 + (5 + 6) * 64 + 4 * pose_dim(tiny_features.skeleton)
    out = tr.step(1.0, 0.5)
    assert math.isfinite(out["loss"]) and math.isfinite(tr.validate(1.0))


def test_the_fused_optimiser_switch_gives_the_same_update_to_rounding(tiny_features):
    """train.fused_optimizer: AdamW's fused kernel (a switch) makes the per-parameter loop's
    update to float rounding, and seeded runs with it repeat exactly."""
    from cgvu.train import Trainer

    loop = Trainer(tiny_features, fast_cfg(), None, {})
    fused = Trainer(tiny_features, fast_cfg("train.fused_optimizer=true"), None, {})
    assert not loop.opt_g.defaults.get("fused") and fused.opt_g.defaults["fused"] and fused.opt_d.defaults["fused"]
    assert not preset_fused("default") and not preset_fused("paper")  # the shipped weights were trained without it
    for p, q in zip(loop.G.parameters(), fused.G.parameters()):
        assert torch.equal(p, q)  # the same initial weights
    g = torch.Generator().manual_seed(0)
    for _ in range(5):
        for p, q in zip(loop.G.parameters(), fused.G.parameters()):
            p.grad = torch.randn(p.shape, generator=g)
            q.grad = p.grad.clone()
        loop.opt_g.step()
        fused.opt_g.step()
    diff = max(float((p - q).detach().abs().max()) for p, q in zip(loop.G.parameters(), fused.G.parameters()))
    moved = max(
        float((p - q).detach().abs().max())
        for p, q in zip(loop.G.parameters(), Trainer(tiny_features, fast_cfg(), None, {}).G.parameters())
    )
    assert diff < 1e-6 < moved
    runs = [Trainer(tiny_features, fast_cfg("train.fused_optimizer=true"), None, {}) for _ in range(2)]
    assert [runs[0].step(1.0, 0.5) for _ in range(2)] == [runs[1].step(1.0, 0.5) for _ in range(2)]


def preset_fused(name: str) -> bool:
    from cgvu.config import preset

    return preset(name).train.fused_optimizer


def test_the_acceleration_loss_adds_its_weight_times_the_mse_of_second_differences(tiny_features, tmp_path, monkeypatch):
    """train.lambda_acceleration: with every prediction off the target by a two-frame zig-zag, the
    step's loss grows by lambda times the mean square of that zig-zag's second differences (the
    two true past poses before the window included); a model without two past poses is refused."""
    from cgvu import train_forward
    from cgvu.train import Trainer

    L, c = 6, 0.05
    zigzag = c * torch.tensor([(-1.0) ** t for t in range(L)])
    seq = torch.cat([torch.zeros(2), zigzag])  # the past poses are the true ones: no offset there
    d2 = seq[2:] - 2 * seq[1:-1] + seq[:-2]
    expected = (d2**2).mean().item()  # the same in every pose dimension

    losses = {}
    for lam in (0.0, 2.0):
        tr = Trainer(tiny_features, fast_cfg("train.use_gan=false", f"train.lambda_acceleration={lam}"), tmp_path / str(lam), {})
        orig = train_forward.teacher_forced

        def off_by_zigzag(G, speech, past, fb, *args, _orig=orig, **kw):
            _, alpha = _orig(G, speech, past, fb, *args, **kw)
            return fb.target + zigzag[None, :, None], alpha

        monkeypatch.setattr(train_forward, "teacher_forced", off_by_zigzag)
        losses[lam] = tr.step(1.0, 0.0)
        monkeypatch.setattr(train_forward, "teacher_forced", orig)
    assert losses[2.0]["mse"] == pytest.approx(losses[0.0]["mse"])
    assert losses[2.0]["loss"] - losses[0.0]["loss"] == pytest.approx(2.0 * expected, rel=1e-4)
    with pytest.raises(ValueError, match="past_frames >= 2"):
        Trainer(tiny_features, fast_cfg("model.past_frames=1", "train.lambda_acceleration=1"), tmp_path / "p1", {})


def test_the_weight_average_switch_ships_the_average_and_resumes_exactly(tiny_corpus, tiny_features, tmp_path):
    """train.ema_decay: training runs on the raw weights (the same steps as without it), the
    model file holds their moving average (checked against the average computed here from each
    step's weights), validation scores the average, and a resumed run ends where a whole one ends."""
    from cgvu.train import Trainer

    d = 0.9
    raw = Trainer(tiny_features, fast_cfg(), None, {})
    avg = Trainer(tiny_features, fast_cfg(f"train.ema_decay={d}"), None, {})
    expected = [p.detach().clone() for p in avg.G.parameters()]
    for n in range(1, 5):
        assert raw.step(1.0, 0.5) == avg.step(1.0, 0.5)  # the switch does not touch training
        w = min(d, (1 + n) / (10 + n))
        expected = [w * e + (1 - w) * p.detach() for e, p in zip(expected, avg.G.parameters())]
    for p, q in zip(raw.G.parameters(), avg.G.parameters()):
        assert torch.equal(p, q)
    shipped = avg.model_payload()["generator"]
    names = [n for n, _ in avg.G.named_parameters()]
    for name, e in zip(names, expected):
        torch.testing.assert_close(shipped[name], e, rtol=1e-5, atol=1e-6)
    assert not all(torch.equal(shipped[n], p) for n, p in zip(names, avg.G.parameters()))  # not the raw weights
    for p, q in zip(raw.G.parameters(), avg.G.parameters()):
        assert torch.equal(p, q)  # writing the model file put the training weights back
    assert avg.validate(1.0) != raw.validate(1.0)
    with pytest.raises(ValueError, match="ema_decay"):
        Trainer(tiny_features, fast_cfg("train.ema_decay=1"), None, {})

    cfg = fast_cfg("train.epochs=3", f"train.ema_decay={d}")
    full = train(tiny_corpus, tmp_path / "full", cfg, progress=False, features=tiny_features)
    calls = {"n": 0}

    def stop_in_epoch_2():
        calls["n"] += 1
        return calls["n"] > 3 + 1

    part = tmp_path / "part"
    train(tiny_corpus, part, cfg, progress=False, features=tiny_features, should_stop=stop_in_epoch_2)
    with pytest.raises(ckpt.CheckpointError, match="ema_decay"):
        train(tiny_corpus, part, fast_cfg("train.epochs=3"), resume=True, progress=False, features=tiny_features)
    resumed = train(tiny_corpus, part, cfg, resume=True, progress=False, features=tiny_features)
    wf, wr = weights(full), weights(resumed)
    assert all(torch.equal(wf[k], wr[k]) for k in wf)
    assert weights(tmp_path / "full" / "checkpoint.pt").keys() == wf.keys()
    assert all(torch.equal(weights(tmp_path / "full" / "checkpoint.pt")[k], wf[k]) for k in wf)  # the average in both


@pytest.mark.parametrize("extra", [(), ("train.sched_sampling_passes=0",), ("train.sched_sampling_passes=2",)])
def test_the_bfloat16_switch_keeps_the_losses_to_its_precision_and_repeats(tiny_features, extra):
    """train.bf16: the step's products in bfloat16 (teacher forcing, the frame-by-frame rollout and
    the parallel passes): the losses of the first steps within bfloat16's precision of float32's,
    the weights stay float32 and move by about as much, a seed repeats bit for bit, and validation
    scores the float32 model."""
    from cgvu.train import Trainer

    cfg = fast_cfg("train.sched_sampling_max=0.5", *extra)
    ref = Trainer(tiny_features, cfg, None, {})
    runs = [Trainer(tiny_features, cfg.with_overrides(["train.bf16=true"]), None, {}) for _ in range(2)]
    differs = False
    for p_ss in (0.0, 0.5, 0.5):  # a teacher-forced step, then scheduled sampling
        want = ref.step(1.0, p_ss)
        got, again = (tr.step(1.0, p_ss) for tr in runs)
        assert got == again  # bit for bit for a seed
        differs = differs or got != want
        for k in ("mse", "entropy", "d_loss", "loss"):
            assert got[k] == pytest.approx(want[k], rel=2e-2), k
    assert differs  # the products did run in bfloat16
    for p, q in zip(ref.G.parameters(), runs[0].G.parameters()):
        assert q.dtype == torch.float32
        torch.testing.assert_close(q, p, rtol=0.0, atol=5e-3)
    start = Trainer(tiny_features, cfg, None, {}).G.parameters()
    assert max(float((p - q).detach().abs().max()) for p, q in zip(runs[0].G.parameters(), start)) > 0
    assert runs[0].validate(1.0) == pytest.approx(ref.validate(1.0), rel=2e-2)
    assert not torch.is_autocast_enabled("cpu")  # nothing left switched on


def test_the_known_input_layer_gives_float32_gradients_under_bfloat16(tiny_features):
    """The parallel passes' fc_in product (_KnownInputLayer) runs its backward products under the
    forward's autocast and returns float32 gradients close to the float32 ones."""
    from cgvu.train_forward import _KnownInputLayer

    g = torch.Generator().manual_seed(0)
    speech, hist = torch.randn(2, 5, 12, generator=g), torch.randn(2, 5, 8, generator=g)
    weight = torch.randn(4, 20, generator=g, requires_grad=True)
    bias = torch.randn(4, generator=g, requires_grad=True)
    grads = {}
    for bf16 in (False, True):
        weight.grad = bias.grad = None
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            proj = (speech @ weight[:, :12].t() + bias).detach()
            out = _KnownInputLayer.apply(weight, bias, speech, hist, proj, weight[:, 12:].t().detach())
        (out.float() ** 2).sum().backward()
        grads[bf16] = (weight.grad.clone(), bias.grad.clone())
    for a, b in zip(grads[False], grads[True]):
        assert b.dtype == torch.float32
        assert 0 < float((b - a).norm() / a.norm()) < 1e-2  # bfloat16 products: close, not equal


def test_a_model_trained_without_past_poses_does_not_read_them(tiny_features, monkeypatch):
    """past_dropout = 1 drops every frame's past, so the input layer's past weights are zeroed at
    the start: the training is the same bit for bit as with them left random, and the model's
    poses then do not depend on the poses fed back (inference computes the function fitted)."""
    from cgvu import model as model_mod
    from cgvu.model import Draws, Speech
    from cgvu.train import Trainer

    cfg = fast_cfg("train.past_dropout=1.0", "train.sched_sampling_max=0.5", "train.sched_sampling_passes=2")
    zeroed = Trainer(tiny_features, cfg, None, {})
    monkeypatch.setattr(model_mod.Generator, "forget_past", lambda self: None)
    kept = Trainer(tiny_features, cfg, None, {})
    n = zeroed.G.speech_inputs
    assert kept.G.fc_in.weight[:, n:].abs().sum() > 0  # without it the past weights are random
    for _ in range(3):
        a, b = zeroed.step(1.0, 0.5), kept.step(1.0, 0.5)
        assert a == b
    for (name, p), q in zip(zeroed.G.named_parameters(), kept.G.parameters()):
        if name == "fc_in.weight":
            assert torch.equal(p[:, :n], q[:, :n]) and not p[:, n:].any()
        else:
            assert torch.equal(p, q), name
    G, mc = zeroed.G.eval(), zeroed.G.cfg
    g = torch.Generator().manual_seed(0)
    audio = torch.randn(2, 12 + mc.future_frames - 1, mc.audio_dim, generator=g)
    words = torch.randn(2, 12 + mc.future_frames - 1, mc.word_width, generator=g)
    past = torch.randn(2, mc.past_frames, mc.pose_dim, generator=g)
    gumbel = torch.rand(2, 12, mc.n_modules, mc.n_states, generator=g)
    with torch.no_grad():
        one = G.sample(Speech(audio, words), past, 12, Draws(0.5, gumbel=gumbel))[0]
        other = G.sample(Speech(audio, words), 3.0 * past + 1.0, 12, Draws(0.5, gumbel=gumbel))[0]
    assert torch.equal(one, other)


def test_speech_augmentation_offsets_bands_per_window_adds_frame_noise_and_is_off_by_default(tiny_features, monkeypatch):
    """train.audio_offset_std moves each window's bands by one draw held over the window;
    train.audio_noise_std adds independent noise per frame; off, the trainer draws nothing more
    (the same losses as before the switch existed); on, seeded runs repeat and differ from off."""
    from cgvu.train import Trainer

    off = Trainer(tiny_features, fast_cfg(), None, {})
    zeros = torch.zeros(64, 30, 27)
    assert torch.equal(off._augment_speech(zeros), zeros)
    state = off.rng.get_state()
    off._augment_speech(zeros)
    assert torch.equal(off.rng.get_state(), state)  # off: nothing drawn

    held = Trainer(tiny_features, fast_cfg("train.audio_offset_std=0.5"), None, {})._augment_speech(zeros)
    assert torch.equal(held, held[:, :1].expand_as(held))  # one offset per window and band
    assert 0.45 < float(held[:, 0].std()) < 0.55
    assert float(held[:, 0].std(0).min()) > 0.2  # each band moves, not one shared gain
    noisy = Trainer(tiny_features, fast_cfg("train.audio_noise_std=0.3"), None, {})._augment_speech(zeros)
    assert 0.27 < float(noisy.std()) < 0.33 and float(noisy.mean(1).std()) < 0.3 / 3  # averages out over the window

    # the step uses it: with both on, two seeded runs repeat and differ from the run without
    on = [Trainer(tiny_features, fast_cfg("train.audio_offset_std=0.5", "train.audio_noise_std=0.3"), None, {}) for _ in range(2)]
    plain = Trainer(tiny_features, fast_cfg(), None, {})
    a, b, c = on[0].step(1.0, 0.0), on[1].step(1.0, 0.0), plain.step(1.0, 0.0)
    assert a == b and a["mse"] != c["mse"]
    seen = []
    monkeypatch.setattr(Trainer, "_augment_speech", lambda self, audio: seen.append(audio) or audio)
    Trainer(tiny_features, fast_cfg("train.audio_noise_std=0.3"), None, {}).step(1.0, 0.0)
    assert len(seen) == 1 and seen[0].shape[-1] == 27

    with pytest.raises(ValueError, match="audio_noise_std"):
        Trainer(tiny_features, fast_cfg("train.audio_noise_std=-1"), None, {})


def test_room_simulation_lays_a_noise_floor_and_a_reverberant_tail_on_a_fraction_of_windows(tiny_features):
    """train.audio_room: on that fraction of windows, pauses get a noise floor that falls with the
    signal-to-noise ratio, a loud frame leaves a decaying tail after it (never before it), the
    window's power is kept by the room; seeded draws repeat; off, nothing is drawn (test above)."""
    from cgvu.train import Trainer

    norm = tiny_features.norm
    silent = torch.as_tensor(norm.mel(np.full((1, 27), np.log(1e-6))), dtype=torch.float32).expand(64, 30, 27).clone()

    def room(p, snr, rt60=0.0):
        return Trainer(
            tiny_features,
            fast_cfg(
                f"train.audio_room={p}",
                f"train.room_snr_db_min={snr}",
                f"train.room_snr_db_max={snr}",
                f"train.room_rt60_max={rt60}",
            ),
            None,
            {},
        ).room

    assert Trainer(tiny_features, fast_cfg(), None, {}).room is None
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    quiet, loud = room(1.0, 40.0)(silent, g()), room(1.0, 10.0)(silent, g())
    assert float((quiet - silent).min()) > 0  # every window, every frame: a floor above digital silence
    assert float(loud.mean()) > float(quiet.mean()) + 0.2  # 30 dB more noise reaches the network higher
    assert torch.equal(loud, room(1.0, 10.0)(silent, g()))
    half = room(0.5, 10.0)(silent, g())
    untouched = (half == silent).all(2).all(1).float().mean()
    assert 0.3 < float(untouched) < 0.7

    speech = silent.clone()
    speech[:, 10] = torch.as_tensor(norm.mel(np.full((1, 27), 2.0)), dtype=torch.float32)  # one loud frame
    dry, wet = room(1.0, 300.0, rt60=0.0)(speech, g()), room(1.0, 300.0, rt60=0.8)(speech, g())
    assert torch.allclose(dry, speech, atol=1e-3)  # no room, no audible noise: the window as it was
    assert torch.allclose(wet[:, :10], speech[:, :10], atol=1e-3)  # nothing before the sound
    rose = (wet[:, 11:16] - speech[:, 11:16]).mean((0, 2))
    assert bool((rose > 0.5).all()) and bool((rose[1:] <= rose[:-1] + 1e-4).all())  # a tail that decays
    power = lambda x: torch.exp(x * torch.as_tensor(norm.mel_std) + torch.as_tensor(norm.mel_mean)).mean()  # noqa: E731
    assert abs(float(power(wet) / power(speech)) - 1.0) < 0.01  # the room moves energy, adds none

    with pytest.raises(ValueError, match="audio_room"):
        Trainer(tiny_features, fast_cfg("train.audio_room=1.5"), None, {})
    with pytest.raises(ValueError, match="room_snr_db_min"):
        Trainer(tiny_features, fast_cfg("train.audio_room=0.5", "train.room_snr_db_min=30", "train.room_snr_db_max=10"), None, {})


def test_the_variety_loss_counts_each_window_s_closest_draw(tiny_features):
    """train.variety_draws = K: the window runs once per state draw in one batch; the MSE and the
    velocity loss are those of each window's closest draw, as K separate forwards give them; K = 1
    draws nothing more and is the paper's loss."""
    from cgvu import train_forward
    from cgvu.model import Feedback, Speech
    from cgvu.train import Trainer

    cfg = fast_cfg("train.variety_draws=3", "train.lambda_velocity=1.0", "train.use_gan=false")
    tr = Trainer(tiny_features, cfg, None, {})
    mc, L, B = tr.cfg.model, tr.cfg.train.rollout, 4
    g = torch.Generator().manual_seed(0)
    idx = torch.arange(B)
    audio, words, past, target = tr.train_w.gather(idx, L, mc.past_frames, mc.future_frames)
    before, words = words[:, : mc.word_context], words[:, mc.word_context :]
    draws = torch.stack([tr._gumbel((B, L), g) for _ in range(3)])
    teacher = torch.ones(B, L, dtype=torch.bool)
    with torch.no_grad():
        loss, out, pred = tr._generator_loss(audio, words, past, target, before, draws[0], None, teacher, None, 0.7, draws[1:])
        each = [
            train_forward.teacher_forced(tr.G, Speech(audio, words, before), past, Feedback(target, teacher), 0.7, d)[0]
            for d in draws
        ]
    assert pred.shape == (3 * B, L, mc.pose_dim)
    torch.testing.assert_close(pred.view(3, B, L, -1), torch.stack(each), rtol=1e-5, atol=1e-5)
    err = torch.stack([((p - target) ** 2).mean(dim=(1, 2)) for p in each])  # (draws, windows)
    best = torch.stack([each[int(d)][b] for b, d in enumerate(err.argmin(0))])
    assert out["mse"] == pytest.approx(float(err.min(0).values.mean()), rel=1e-5)
    last = past[:, -1:]
    vel = torch.nn.functional.mse_loss(
        torch.diff(torch.cat([last, best], 1), dim=1), torch.diff(torch.cat([last, target], 1), dim=1)
    )
    assert float(loss) == pytest.approx(out["mse"] - tr.cfg.train.lambda_entropy * out["entropy"] + float(vel), rel=1e-5)
    assert err.min(0).values.mean() < err[0].mean()  # the closest of 3 beats the first draw alone
    plain = Trainer(tiny_features, fast_cfg(), None, {})
    twin = Trainer(tiny_features, fast_cfg("train.variety_draws=1"), None, {})
    assert plain.step(1.0, 0.0) == twin.step(1.0, 0.0)  # 1 is the paper's loss, the same draws
    assert Trainer(tiny_features, cfg, None, {}).step(1.0, 0.0)["mse"] > 0


def test_the_closest_draw_alone_gets_the_variety_loss_s_gradient(tiny_features):
    """train.variety_grad = "closest": the K draws scored without the gradient, then one pass with
    each window's closest draw: the same loss and the same update as running all K with the gradient
    (the entropy and the GAN off, the two differ only there); a pass of the first draw alone does not."""
    from cgvu.train import Trainer

    base = ("train.variety_draws=4", "train.lambda_velocity=1.0", "train.use_gan=false", "train.lambda_entropy=0")
    runs = {}
    for grad in ("all", "closest"):
        torch.manual_seed(0)
        tr = Trainer(tiny_features, fast_cfg(*base, f"train.variety_grad={grad}"), None, {})
        out = tr.step(0.7, 0.0)
        runs[grad] = (out, [p.detach().clone() for p in tr.G.parameters()])
    torch.manual_seed(0)
    plain = Trainer(tiny_features, fast_cfg(*base[1:]), None, {})
    first = plain.step(0.7, 0.0)
    (a, wa), (c, wc) = runs["all"], runs["closest"]
    assert c["mse"] == pytest.approx(a["mse"], rel=1e-5) and c["loss"] == pytest.approx(a["loss"], rel=1e-5)
    assert c["mse"] < first["mse"]  # the closest of 4 beats the first draw alone
    for pa, pc in zip(wa, wc):
        torch.testing.assert_close(pc, pa, rtol=1e-5, atol=1e-6)
    moved = [p.detach() for p in plain.G.parameters()]
    assert max(float((pm - pc).abs().max()) for pm, pc in zip(moved, wc)) > 1e-6  # another update
    with pytest.raises(ValueError, match="variety_grad"):
        fast_cfg("train.variety_grad=some")


def test_the_variety_mean_weight_adds_every_draw_s_mse(tiny_features):
    """train.variety_mean_weight w: the loss adds w times the mean MSE over all K draws to the
    closest draw's (the same draws, prediction and reported MSE as without it); it needs every
    draw's gradient."""
    from cgvu.train import Trainer

    base = ("train.variety_draws=3", "train.use_gan=false", "train.lambda_entropy=0")
    tr = Trainer(tiny_features, fast_cfg(*base), None, {})
    mc, L, B = tr.cfg.model, tr.cfg.train.rollout, 4
    audio, words, past, target = tr.train_w.gather(torch.arange(B), L, mc.past_frames, mc.future_frames)
    before, words = words[:, : mc.word_context], words[:, mc.word_context :]
    g = torch.Generator().manual_seed(0)
    draws = torch.stack([tr._gumbel((B, L), g) for _ in range(3)])
    teacher = torch.ones(B, L, dtype=torch.bool)
    args = (audio, words, past, target, before, draws[0], None, teacher, None, 0.7, draws[1:])
    with torch.no_grad():
        loss, out, pred = tr._generator_loss(*args)
        heavy = Trainer(tiny_features, fast_cfg(*base, "train.variety_mean_weight=0.5"), None, {})
        heavy.G.load_state_dict(tr.G.state_dict())
        loss_w, out_w, pred_w = heavy._generator_loss(*args)
    err = (pred.view(3, B, L, -1) - target).pow(2).mean(dim=(2, 3))
    assert torch.equal(pred, pred_w) and out_w["mse"] == out["mse"]
    assert out["mse"] == pytest.approx(float(err.min(0).values.mean()), rel=1e-5)
    assert float(loss) == pytest.approx(out["mse"], rel=1e-5)  # no entropy, no velocity
    assert float(loss_w) == pytest.approx(float(err.min(0).values.mean() + 0.5 * err.mean()), rel=1e-5)
    with pytest.raises(ValueError, match="variety_mean_weight"):
        fast_cfg(*base, "train.variety_mean_weight=0.5", "train.variety_grad=closest")
    with pytest.raises(ValueError, match="variety_mean_weight"):
        fast_cfg("train.variety_mean_weight=0.5")  # one draw: the weight would do nothing


def test_the_speech_reading_discriminator_calls_real_motion_with_other_speech_fake(tiny_features):
    """model.disc_speech: the discriminator's loss is real + (generated + real with another
    window's speech) / 2, each judged with the speech of its frames (every draw with its window's);
    the generator's term is the generated draws' judged with their speech; a step trains."""
    import torch.nn.functional as F

    from cgvu.train import Trainer

    cfg = fast_cfg("model.disc_speech=true", "model.phrase_features=true", "train.variety_draws=2")
    tr = Trainer(tiny_features, cfg, None, {})
    mc, L, B = tr.cfg.model, tr.cfg.train.rollout, 4
    audio, words, past, target = tr.train_w.gather(torch.arange(B), L, mc.past_frames, mc.future_frames)
    speech = torch.cat([audio, words[:, mc.word_context :]], dim=-1)
    pred = torch.randn(2 * B, L, mc.pose_dim)  # two draws, draw-major
    D0 = copy.deepcopy(tr.D)
    heard = speech[:, L - mc.disc_frames : L + mc.future_frames - 1]
    real, fake = target[:, -mc.disc_frames :], pred[:, -mc.disc_frames :]
    with torch.no_grad():
        one, zero = torch.ones(B), torch.zeros(B)
        want_d = (
            F.binary_cross_entropy_with_logits(D0(real, heard), one)
            + (
                F.binary_cross_entropy_with_logits(D0(fake, heard.repeat(2, 1, 1)), torch.zeros(2 * B))
                + F.binary_cross_entropy_with_logits(D0(real, heard.roll(1, dims=0)), zero)
            )
            / 2
        )
    g_adv, d_loss = tr._adversarial(target, pred, speech)
    assert d_loss == pytest.approx(float(want_d), rel=1e-5)
    with torch.no_grad():  # after the discriminator's step, on every draw with its window's speech
        want_g = F.binary_cross_entropy_with_logits(tr.D(fake, heard.repeat(2, 1, 1)), torch.ones(2 * B))
    assert g_adv.item() == pytest.approx(float(want_g), rel=1e-5)
    assert not torch.equal(D0.net[0].linear.weight, tr.D.net[0].linear.weight)
    out = tr.step(1.0, 0.0)
    assert all(math.isfinite(out[k]) for k in ("loss", "g_adv", "d_loss"))


def test_the_variety_loss_starts_at_its_epoch_and_draws_nothing_before(tiny_features):
    """train.variety_from_epoch = e: the epochs before e are the plain run's, step for step (the
    same draws, the same losses), so a candidate may resume from the plain run's checkpoint of epoch e."""
    from cgvu.train import Trainer

    torch.manual_seed(0)
    plain = Trainer(tiny_features, fast_cfg(), None, {})
    torch.manual_seed(0)
    late = Trainer(tiny_features, fast_cfg("train.variety_draws=3", "train.variety_from_epoch=1"), None, {})
    assert not late.variety_on and plain.step(1.0, 0.0) == late.step(1.0, 0.0)
    assert torch.equal(plain.rng.get_state(), late.rng.get_state())
    late.epoch = plain.epoch = 1
    assert late.variety_on and not plain.variety_on
    assert late.step(1.0, 0.0) != plain.step(1.0, 0.0)
    assert not torch.equal(plain.rng.get_state(), late.rng.get_state())  # the K - 1 more draws


def _rank_of_two(rank: int, port: int, out: str) -> None:
    """One of two data-parallel processes whose process 0 fails to preprocess the corpus."""
    import torch.distributed as dist

    import cgvu.train as train_mod

    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=2)

    def preprocess(corpus_dir, cache_dir, progress=False):
        if rank == 0:
            raise ValueError("Motion/Recording_001.bvh is not a BVH file")
        raise AssertionError("process 1 must not preprocess before process 0 has")

    train_mod.preprocess = preprocess
    try:
        train_mod.train("corpus", Path(out) / "run", Config(), progress=False)
        said = "trained"
    except Exception as e:  # noqa: BLE001 - what each process stopped with is the test's result
        said = f"{type(e).__name__}: {e}"
    Path(out, f"rank{rank}.txt").write_text(said)
    dist.destroy_process_group()


def test_a_failure_in_process_0_stops_every_process_with_its_reason(tmp_path):
    """Under torchrun, process 0 preprocesses while the others wait; its failure reaches them (they
    waited at a barrier for ever before)."""
    import socket

    import torch.multiprocessing as mp

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ctx = mp.spawn(_rank_of_two, args=(port, str(tmp_path)), nprocs=2, join=False)
    deadline = time.time() + 120
    while not ctx.join(timeout=1):
        if time.time() > deadline:
            for p in ctx.processes:
                p.kill()
            pytest.fail("a process waited for process 0 after it had failed")
    assert (tmp_path / "rank0.txt").read_text() == "ValueError: Motion/Recording_001.bvh is not a BVH file"
    said = (tmp_path / "rank1.txt").read_text()
    assert said.startswith("RuntimeError: process 0 could not preprocess the corpus") and "not a BVH file" in said
