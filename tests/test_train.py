"""Training on real cached features: finite losses, loadable checkpoints, determinism, resume,
the temperature schedule, and data-parallel equivalence (2 CPU processes with gloo)."""
import csv
import json
import math
import os
import subprocess
import sys

import pytest
import torch

from cgvu import checkpoint as ckpt
from cgvu.config import Config
from cgvu.train import temperature_at, train

FAST = ["model.hidden=32", "model.past_frames=4", "model.future_frames=6", "model.disc_frames=4",
        "train.batch_size=8", "train.rollout=6", "train.steps_per_epoch=3", "train.val_windows=8"]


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
    c = train(tiny_corpus, tmp_path / "c", fast_cfg("train.epochs=1", "train.seed=1"), progress=False,
              features=tiny_features)
    wa, wb, wc = weights(a), weights(b), weights(c)
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert not all(torch.equal(wa[k], wc[k]) for k in wa)


def test_resume_ends_where_an_uninterrupted_run_ends(tiny_corpus, tiny_features, tmp_path):
    full = train(tiny_corpus, tmp_path / "full", fast_cfg("train.epochs=3"), progress=False, features=tiny_features)
    # "killed" after epoch 1: stop as epoch 2 begins, then resume
    calls = {"n": 0}

    def stop_in_epoch_2():
        calls["n"] += 1
        return calls["n"] > 3 + 1  # 3 steps of epoch 1, then one step into epoch 2

    part = tmp_path / "part"
    train(tiny_corpus, part, fast_cfg("train.epochs=3"), progress=False, features=tiny_features,
          should_stop=stop_in_epoch_2)
    assert torch.load(part / "checkpoint.pt", weights_only=True)["epoch"] == 1
    resumed = train(tiny_corpus, part, fast_cfg("train.epochs=3"), resume=True, progress=False, features=tiny_features)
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


def test_temperature_anneals_from_3_to_half():
    tc = Config().train
    temps = [temperature_at(e, tc) for e in range(tc.epochs)]
    assert temps[0] == 3.0 and temps[-1] == 0.5
    assert all(b <= a for a, b in zip(temps, temps[1:]))
    assert temperature_at(int(tc.temp_decay_fraction * tc.epochs) - 2, tc) > 0.5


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


def test_cli_train_with_set_overrides(tiny_corpus, tmp_path):
    out = tmp_path / "cli"
    args = ["train", str(tiny_corpus), "--out", str(out), "--epochs", "1", "--set", *FAST, "model.activation=relu"]
    from cgvu.cli import main

    assert main(args) == 0
    assert ckpt.load(out / "model.pt").config.model.activation == "relu"
    assert main(["train", str(tiny_corpus), "--out", str(tmp_path / "x"), "--set", "model.nope=1"]) == 2


def test_data_parallel_two_processes_match_single_process(tiny_corpus, tiny_features, tmp_path):
    """torchrun --nproc_per_node 2 (gloo) computes what one process computes on the whole batch."""
    single = train(tiny_corpus, tmp_path / "single", fast_cfg("train.epochs=1"), progress=False,
                   features=tiny_features)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29517",
           "-m", "cgvu", "train", str(tiny_corpus), "--out", str(tmp_path / "ddp"), "--set", *FAST,
           "train.epochs=1", "train.device=cpu"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ws, wd = weights(single), weights(tmp_path / "ddp" / "model.pt")
    for k in ws:
        assert torch.allclose(ws[k], wd[k], atol=1e-5, rtol=1e-4), k
    in_checkpoint = torch.load(tmp_path / "single" / "checkpoint.pt", weights_only=True)["generator"]
    assert all(torch.equal(ws[k], in_checkpoint[k]) for k in ws)  # model.pt holds the checkpoint's weights
