"""Figures: valid PNGs of sane size, wrist lookup by exact name, readable heatmaps, bad input."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from PIL import Image

from cgvu import joints
from cgvu.outputs import plots
from cgvu.speech.words import Word

SEG_ARM = ["Hips", "Chest", "LeftShoulder", "LeftElbow", "LeftWrist", "RightShoulder", "RightElbow", "RightWrist"]
GENEA_ARM = [
    "Hips",
    "Spine",
    "LeftArm",
    "LeftForeArm",
    "LeftHand",
    "LeftHandThumb1",
    "RightArm",
    "RightForeArm",
    "RightHand",
    "RightHandThumb1",
]
WORDS = [
    Word("deep", 0.4, 0.8),
    Word("learning", 0.8, 1.3),
    Word("is", 1.5, 1.7),
    Word("an", 1.7, 1.9),
    Word("algorithm", 1.9, 2.5),
    Word("inspired", 2.5, 2.9),
]


def check_png(path, min_side=300, max_side=4000) -> Image.Image:
    with open(path, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    img = Image.open(path)
    img.load()
    assert min_side <= img.width <= max_side and min_side <= img.height <= max_side, img.size
    arr = np.asarray(img.convert("L"))
    assert arr.std() > 10, "picture is (nearly) blank"
    return img


def random_positions(S, T, names, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(scale=20, size=(S, T, len(names), 3)).cumsum(axis=1) * 0.1 + [0, 120, 0]


def test_wrists_are_found_by_exact_name_in_seg_and_genea():
    assert joints.find_wrists(SEG_ARM) == (4, 7)
    assert joints.find_wrists(GENEA_ARM) == (4, 8)
    with pytest.raises(ValueError, match="no wrist joints"):
        joints.find_wrists(["Hips", "LeftHandThumb1", "RightHandThumb1"])  # no substring matches


def test_wrist_trajectories_png(tmp_path):
    for names, tag in ((SEG_ARM, "seg"), (GENEA_ARM, "genea")):
        out = plots.wrist_trajectories(
            random_positions(3, 60, names), names, tmp_path / f"wrists_{tag}.png", title="three samples"
        )
        img = check_png(out)
        assert img.width > img.height  # front and top views side by side


def test_wrist_trajectories_rejects_bad_input(tmp_path):
    pos = random_positions(2, 10, SEG_ARM)
    with pytest.raises(ValueError, match=r"\(S, T, J, 3\)"):
        plots.wrist_trajectories(pos[0], SEG_ARM, tmp_path / "x.png")
    with pytest.raises(ValueError, match="joint names"):
        plots.wrist_trajectories(pos, SEG_ARM[:-1], tmp_path / "x.png")
    with pytest.raises(ValueError, match="no wrist"):
        plots.wrist_trajectories(pos, [f"j{i}" for i in range(len(SEG_ARM))], tmp_path / "x.png")
    with pytest.raises(ValueError, match=".png"):
        plots.wrist_trajectories(pos, SEG_ARM, tmp_path / "x.jpg")
    assert list(tmp_path.iterdir()) == []


def softmax_alpha(M, T, K, seed=0):
    logits = np.random.default_rng(seed).normal(size=(M, T, K)).cumsum(axis=1) * 0.3
    a = np.exp(logits - logits.max(-1, keepdims=True))
    return a / a.sum(-1, keepdims=True)  # (M, T, K), rows sum to 1


def test_state_heatmaps_10_and_60_seconds(tmp_path):
    fps = 20
    short = plots.state_heatmaps(softmax_alpha(3, 10 * fps, 8), WORDS, fps, tmp_path / "h10.png")
    many = [Word(f"word{i}", 0.35 * i, 0.35 * i + 0.3) for i in range(170)]  # ~3 words a second
    long = plots.state_heatmaps(softmax_alpha(3, 60 * fps, 8), many, fps, tmp_path / "h60.png", title="one minute")
    a, b = check_png(short), check_png(long)
    assert b.width > a.width  # the long clip gets a wider figure
    # Heatmap colours (viridis) dominate the upper part.
    arr = np.asarray(a.convert("RGB"), dtype=int)[: a.height // 2]
    assert ((arr.max(-1) - arr.min(-1)) > 30).mean() > 0.4


def test_state_heatmaps_without_words_and_words_past_the_end(tmp_path):
    alpha = softmax_alpha(2, 40, 4)
    check_png(plots.state_heatmaps(alpha, [], 20, tmp_path / "none.png"), min_side=200)
    late = WORDS + [Word("after", 50.0, 50.5)]  # past the 2 s clip: not drawn, no error
    check_png(plots.state_heatmaps(alpha, late, 20, tmp_path / "late.png"), min_side=200)


def test_state_heatmaps_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match=r"\(M, T, K\)"):
        plots.state_heatmaps(np.zeros((10, 4)), WORDS, 20, tmp_path / "x.png")
    with pytest.raises(ValueError, match="fps"):
        plots.state_heatmaps(softmax_alpha(1, 10, 3), WORDS, 0, tmp_path / "x.png")
    with pytest.raises(ValueError, match="NaN"):
        plots.state_heatmaps(np.full((1, 10, 3), np.nan), WORDS, 20, tmp_path / "x.png")
    with pytest.raises(ValueError, match="start_s"):
        plots.state_heatmaps(softmax_alpha(1, 10, 3), [Word("x", 1.0, 0.5)], 20, tmp_path / "x.png")
    assert list(tmp_path.iterdir()) == []


def test_training_curves_and_run_comparison_from_rows_and_csv(tmp_path):
    rows = [
        {
            "epoch": e,
            "train_mse": 0.9**e,
            "val_mse": 0.92**e + 0.2,
            "entropy": 1.5,
            "d_loss": 1.2,
            "g_adv": 0.9,
            "temperature": 3 * 0.9**e,
            "sched_sampling": 0.01 * e,
        }
        for e in range(1, 31)
    ]
    check_png(plots.training_curves(rows, tmp_path / "rows.png", title="training"))
    csv_path = tmp_path / "losses.csv"
    with open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    check_png(plots.training_curves(csv_path, tmp_path / "csv.png"))
    check_png(plots.loss_curves_compare({"a": csv_path, "b": rows[:10]}, tmp_path / "cmp.png"))
    with pytest.raises(ValueError, match="epoch"):
        plots.training_curves([{"step": 1, "loss": 2.0}], tmp_path / "x.png")
    with pytest.raises(ValueError, match="no rows"):
        plots.training_curves([], tmp_path / "x.png")
    with pytest.raises(ValueError, match="no column"):
        plots.loss_curves_compare({"a": [{"epoch": 1, "x": 2}]}, tmp_path / "x.png")


def test_heatmaps_of_several_samples_are_the_pictures_each_gives_alone(tmp_path):
    """state_heatmaps_many lays the figure out once and swaps the pictures and the title: the same
    pixels as drawing each sample on its own, for probabilities and for other values (a new figure)."""
    fps = 20
    alphas = [softmax_alpha(5, 8 * fps, 5, seed=k) for k in range(3)]
    alphas.append(alphas[0] * 3.0)  # not probabilities: its own colour scale, its own figure
    titles = [f"sample {k}" for k in range(1, 5)]
    many = plots.state_heatmaps_many(alphas, WORDS, fps, [tmp_path / f"m{k}.png" for k in range(4)], titles)
    for k, path in enumerate(many):
        alone = plots.state_heatmaps(alphas[k], WORDS, fps, tmp_path / f"a{k}.png", title=titles[k])
        a, b = np.asarray(Image.open(path)), np.asarray(Image.open(alone))
        assert a.shape == b.shape and np.array_equal(a, b), k
    assert not np.array_equal(np.asarray(Image.open(many[0])), np.asarray(Image.open(many[1])))
    with pytest.raises(ValueError, match="alphas"):
        plots.state_heatmaps_many(alphas[:2], WORDS, fps, [tmp_path / "x.png"])


def test_pictures_are_rgb_pngs_tagged_with_their_dpi_and_keep_transparency(tmp_path):
    """Opaque figures are written as RGB (the alpha channel carried nothing), a figure that is not
    opaque keeps its alpha, and both carry the dpi they were drawn at."""
    from matplotlib.figure import Figure

    for face, mode in (("white", "RGB"), ("none", "RGBA")):
        fig = Figure(figsize=(2, 1), facecolor=face)
        fig.subplots().plot([0, 1], [1, 0])
        path = plots.save_png(fig, tmp_path / f"{face}.png")
        with Image.open(path) as img:
            assert img.mode == mode
            assert img.size == (2 * plots._DPI, 1 * plots._DPI)
            assert [round(v) for v in img.info["dpi"]] == [plots._DPI, plots._DPI]
