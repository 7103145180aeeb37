"""Corpora as users have them: BVH at 24-120 fps (whole ratio to 20 fps or not), any joint count,
3 or 6 channels per joint, any root name. Small synthetic GENEA-layout corpora with an analytic
motion, checked frame by frame at 20 fps after preprocessing, and trained on."""

import json

import numpy as np
import pytest
import soundfile as sf

from cgvu import bvh
from cgvu.features import preprocess
from cgvu.speech.words import Word, write_genea_json
from tests.elementary import rz

DURATION_S = 4.0
AUDIO_SR = 44100


def angle_deg(t):
    """The analytic motion: the first child joint turns about Z by 30 sin(2 pi 0.7 t) degrees."""
    return 30.0 * np.sin(2 * np.pi * 0.7 * t)


def root_x(t):
    return 10.0 * t + 2.0 * np.sin(2 * np.pi * 0.3 * t)


def skeleton_text(root: str, n_joints: int, six_channels: bool) -> str:
    """A chain ``root`` -> j1 -> ... ; every joint has 6 channels when ``six_channels`` (the GENEA
    2022/2023 shape), else only the root."""
    rot = "Zrotation Xrotation Yrotation"
    lines = ["HIERARCHY", f"ROOT {root}", "{", "OFFSET 0.0 90.0 0.0", f"CHANNELS 6 Xposition Yposition Zposition {rot}"]
    for j in range(1, n_joints):
        lines += [
            f"JOINT j{j}",
            "{",
            "OFFSET 0.0 7.5 0.0",
            f"CHANNELS 6 Xposition Yposition Zposition {rot}" if six_channels else f"CHANNELS 3 {rot}",
        ]
    lines += ["End Site", "{", "OFFSET 0.0 5.0 0.0", "}"] + ["}"] * n_joints
    return "\n".join(lines) + "\n"


def write_motion(path, fps: int, root: str, n_joints: int, six_channels: bool):
    n = int(round(DURATION_S * fps))
    t = np.arange(n) / fps
    cols = []
    for j in range(n_joints):
        pos = [root_x(t), np.full(n, 90.0), np.zeros(n)] if j == 0 else [np.zeros(n), np.full(n, 7.5), np.zeros(n)]
        rotc = [angle_deg(t) if j == 1 else np.zeros(n), np.zeros(n), np.zeros(n)]  # Z X Y
        cols += (pos if (j == 0 or six_channels) else []) + rotc
    values = np.stack(cols, axis=1)
    body = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in values)
    path.write_text(skeleton_text(root, n_joints, six_channels) + f"MOTION\nFrames: {n}\nFrame Time: {1 / fps:.6f}\n{body}\n")


def make_rate_corpus(root_dir, fps: int, root: str = "Hips", n_joints: int = 4, six_channels: bool = False):
    for d in ("Audio", "Motion", "Transcripts"):
        (root_dir / d).mkdir(parents=True, exist_ok=True)
    stems = [f"Recording_{k:03d}" for k in (1, 2, 3)]
    t = np.arange(int(DURATION_S * AUDIO_SR)) / AUDIO_SR
    for k, stem in enumerate(stems):
        tone = 0.3 * np.sin(2 * np.pi * (180 + 40 * k) * t) * (0.6 + 0.4 * np.sin(2 * np.pi * 3 * t))
        sf.write(root_dir / "Audio" / f"{stem}.wav", tone.astype(np.float32), AUDIO_SR)
        write_motion(root_dir / "Motion" / f"{stem}.bvh", fps, root, n_joints, six_channels)
        write_genea_json(
            root_dir / "Transcripts" / f"{stem}.json",  # 18 words: PCA to 32 needs 32 in training
            [Word(w, 0.2 * i, 0.2 * i + 0.15) for i, w in enumerate(WORDS.split())],
        )
    (root_dir / "splits.json").write_text(json.dumps({"train": stems[:2], "val": stems[2:], "test": []}))
    return root_dir


WORDS = "so I was walking down the road and then this enormous dog came running right up to me"
EXPECTED_PHASES = {24: [0, 1], 25: [0, 1], 30: [0, 1], 50: [0, 1, 2], 60: [0, 1, 2], 120: [0, 2, 4]}


@pytest.mark.parametrize("fps", [24, 25, 30, 50, 60, 120])
def test_any_frame_rate_gives_the_analytic_motion_at_20_fps(tmp_path, fps):
    corpus = make_rate_corpus(tmp_path / "c", fps)
    fs = preprocess(corpus, tmp_path / "cache", progress=False)
    train = [s for s in fs.split("train") if s.stem == "Recording_001"]
    assert [s.phase for s in train] == EXPECTED_PHASES[fps]  # time-offset copies for augmentation
    assert [s.phase for s in fs.split("val")] == [0]
    for s in train + fs.split("val"):
        t = s.phase / fps + np.arange(s.n_frames) / 20  # phase p starts p source frames later
        assert s.n_frames >= 78 and s.mel.shape == (s.n_frames, 27)
        root, rot = fs.codec.decode(s.pose)
        np.testing.assert_allclose(rot[:, 1], np.stack([rz(np.deg2rad(angle_deg(x))) for x in t]), atol=3e-3)
        np.testing.assert_allclose(rot[:, 2], np.broadcast_to(np.eye(3), rot[:, 2].shape), atol=1e-9)
        np.testing.assert_allclose(root[:, 0], root_x(t), atol=0.05)  # cm; linear between frames


@pytest.mark.parametrize("root, n_joints, six", [("pelvis", 3, True), ("b_root", 9, True), ("Root", 2, False)])
def test_any_root_name_joint_count_and_channel_layout(tmp_path, root, n_joints, six):
    corpus = make_rate_corpus(tmp_path / "c", 30, root=root, n_joints=n_joints, six_channels=six)
    fs = preprocess(corpus, tmp_path / "cache", progress=False)
    assert fs.skeleton.names[0] == root and fs.skeleton.n_joints == n_joints
    assert fs.skeleton.n_channels == (6 * n_joints if six else 6 + 3 * (n_joints - 1))
    s = fs.split("val")[0]
    _, rot = fs.codec.decode(s.pose)
    np.testing.assert_allclose(rot[:, 1], np.stack([rz(np.deg2rad(angle_deg(x))) for x in np.arange(s.n_frames) / 20]), atol=3e-3)
    # back to BVH in the corpus' own layout: non-root position channels hold their offsets
    m = fs.codec.to_motion(s.pose)
    assert m.skeleton.same_as(fs.skeleton)
    text = bvh.dumps(m)
    again = bvh.parse(text)
    assert again.n_frames == s.n_frames and abs(again.fps - 20) < 1e-6


def test_training_on_a_30_fps_corpus_with_six_channels_everywhere(tmp_path):
    import torch

    from cgvu import checkpoint as ckpt
    from cgvu.config import Config
    from cgvu.train import train

    corpus = make_rate_corpus(tmp_path / "c", 30, root="b_root", n_joints=5, six_channels=True)
    cfg = Config().with_overrides(
        [
            "model.hidden=32",
            "model.past_frames=4",
            "model.future_frames=6",
            "model.disc_frames=4",
            "train.batch_size=4",
            "train.rollout=6",
            "train.steps_per_epoch=2",
            "train.val_windows=4",
            "train.epochs=1",
        ]
    )
    path = train(corpus, tmp_path / "run", cfg, progress=False, cache_dir=tmp_path / "cache")
    m = ckpt.load(path)
    assert m.skeleton.n_joints == 5 and m.skeleton.names[0] == "b_root"
    assert all(torch.isfinite(v).all() for v in m.generator.state_dict().values())
