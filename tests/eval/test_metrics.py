"""Tests of cgvu.eval.metrics: analytic values, invariances, determinism, real skeletons."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from cgvu import bvh, joints, paths, skeleton
from cgvu.eval import fgd as F
from cgvu.eval import metrics as M

FPS = 20


# --------------------------------------------------------------------------- helpers / fixtures


def _smooth_clips(n_clips: int, T: int, J: int, seed: int) -> list[np.ndarray]:
    """Random smooth motion (T, J, 3) in cm: a few sinusoids per coordinate, ~10 cm amplitude."""
    rng = np.random.default_rng(seed)
    t = np.arange(T)[:, None, None, None] / FPS  # (T, 1, 1, 1)
    out = []
    for _ in range(n_clips):
        f = rng.uniform(0.3, 1.5, (1, J, 3, 3))  # Hz
        ph = rng.uniform(0, 2 * np.pi, (1, J, 3, 3))
        amp = rng.uniform(2, 10, (1, J, 3, 3))
        base = rng.normal(0, 20, (J, 3))
        out.append(base + (amp * np.sin(2 * np.pi * f * t + ph)).sum(-1))
    return out


def _seg_take(name: str) -> bvh.Motion:
    try:
        root = paths.seg_dir()
    except FileNotFoundError:
        pytest.skip("SeG data not available")
    return bvh.read(root / "bvh" / name)


def _genea_file() -> bvh.Motion:
    path = paths.genea_format_dir() / "bvhFile.bvh"
    if not path.is_file():
        pytest.skip("GENEA-format BVH not available")
    return bvh.read(path)


# --------------------------------------------------------------------------- joint sets


def test_upper_body_seg_names():
    names = _seg_take("ARMS_AKIMBO-1.bvh").skeleton.names
    assert len(names) == 51
    got = [names[i] for i in joints.upper_body_indices(names)]
    assert got == [
        "Hips",
        "Chest",
        "Chest2",
        "Neck",
        "Head",
        "LeftCollar",
        "LeftShoulder",
        "LeftElbow",
        "LeftWrist",
        "RightCollar",
        "RightShoulder",
        "RightElbow",
        "RightWrist",
    ]
    assert [names[i] for i in joints.upper_body_indices(names, include_hips=False)] == got[1:]
    assert [names[i] for i in joints.wrist_indices(names)] == ["LeftWrist", "RightWrist"]


def test_upper_body_genea_names():
    names = _genea_file().skeleton.names
    assert len(names) == 57
    got = [names[i] for i in joints.upper_body_indices(names)]
    assert got == [
        "Hips",
        "Spine",
        "Spine1",
        "Spine2",
        "Spine3",
        "Neck",
        "Neck1",
        "Head",
        "RightShoulder",
        "RightArm",
        "RightForeArm",
        "RightHand",
        "LeftShoulder",
        "LeftArm",
        "LeftForeArm",
        "LeftHand",
    ]
    assert not any("Thumb" in n or "Index" in n or "Leg" in n or n == "pCube4" for n in got)
    assert [names[i] for i in joints.wrist_indices(names)] == ["LeftHand", "RightHand"]


def test_upper_body_exact_names_not_substrings():
    genea = list(joints.GENEA_UPPER_BODY)
    # "Spine1" present but "Spine" missing: a substring match would accept this skeleton
    broken = [n for n in genea if n != "Spine"] + ["SpineX"]
    with pytest.raises(ValueError, match="missing"):
        joints.upper_body_indices(broken)
    with pytest.raises(ValueError):
        joints.wrist_indices(["Hips", "Head"])
    # extra joints with look-alike names are not picked up
    names = genea + ["LeftHandThumb1", "Spine1_end", "LeftArmRoll"]
    assert len(joints.upper_body_indices(names)) == len(genea)


def test_hip_centric_and_upper_body_positions():
    names = list(joints.SEG_UPPER_BODY) + ["LeftHip", "LeftFinger0"]
    pos = np.random.default_rng(0).normal(0, 50, (7, len(names), 3))
    hc = M.hip_centric(pos, names)
    np.testing.assert_allclose(hc[:, 0], 0.0)
    np.testing.assert_allclose(hc[:, 3], pos[:, 3] - pos[:, 0])
    ub = M.upper_body_positions(pos, names)
    assert ub.shape == (7, 13, 3)
    with pytest.raises(ValueError):
        M.hip_centric(pos, names[:-1])
    with pytest.raises(ValueError):
        M.hip_centric(pos, ["Root"] + names[1:])


# --------------------------------------------------------------------------- jerk / acceleration


def test_constant_velocity_has_zero_jerk_and_acceleration():
    t = np.arange(40)[:, None, None] / FPS
    v = np.array([[10.0, -3.0, 2.0], [0.5, 7.0, -1.0]])  # (J, 3) cm/s
    pos = 5.0 + v[None] * t
    assert M.average_jerk(pos) == pytest.approx(0.0, abs=1e-6)
    assert M.average_acceleration(pos) == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("fps", [20, 60])
def test_polynomial_jerk_and_acceleration_are_analytic(fps):
    t = np.arange(50)[:, None, None] / fps
    c = np.array([[1.0, 2.0, 2.0], [0.0, 3.0, 4.0]])  # (J, 3): |c| = 3 and 5
    cubic = c[None] * t**3 + 7.0 * t  # jerk = 6c everywhere (third difference of t^3 is exact)
    assert M.average_jerk(cubic, fps) == pytest.approx(6 * (3 + 5) / 2, rel=1e-6)
    quad = c[None] * t**2 - 2.0 * t  # acceleration = 2c everywhere
    assert M.average_acceleration(quad, fps) == pytest.approx(2 * (3 + 5) / 2, rel=1e-6)
    assert M.average_jerk(quad, fps) == pytest.approx(0.0, abs=1e-6)


def test_kinematics_reject_bad_shapes():
    with pytest.raises(ValueError, match="T, J, 3"):
        M.average_jerk(np.zeros((10, 3)))
    with pytest.raises(ValueError, match="T, J, 3"):
        M.average_acceleration(np.zeros((10, 4, 2)))
    with pytest.raises(ValueError, match="at least 4"):
        M.average_jerk(np.zeros((3, 2, 3)))
    with pytest.raises(ValueError):
        M.joint_speeds(np.zeros((10, 2, 3)), fps=0)
    with pytest.raises(ValueError, match="NaN"):
        M.average_jerk(np.full((10, 2, 3), np.nan))


# --------------------------------------------------------------------------- speed histograms, Hellinger


def test_speed_histogram_bins():
    t = np.arange(21)[:, None, None] / FPS
    pos = np.concatenate(
        [
            12.0 * t * np.array([1.0, 0, 0]),  # 12 cm/s -> bin [10, 15)
            400.0 * t * np.array([0, 1.0, 0]),
        ],
        axis=1,
    )  # above 300 -> last bin
    h = M.speed_histograms(pos)
    assert h.shape == (2, len(M.SPEED_BIN_EDGES_CM_S) - 1)
    np.testing.assert_allclose(h.sum(1), 1.0)
    assert h[0, 2] == pytest.approx(1.0) and h[1, -1] == pytest.approx(1.0)
    np.testing.assert_allclose(M.joint_speeds(pos)[:, 0], 12.0)


def test_hellinger_identical_disjoint_symmetric():
    rng = np.random.default_rng(1)
    p = rng.random((5, 12))
    p /= p.sum(1, keepdims=True)
    q = rng.random((5, 12))
    q /= q.sum(1, keepdims=True)
    np.testing.assert_allclose(M.hellinger(p, p), 0.0, atol=1e-7)
    a = np.array([0.5, 0.5, 0.0, 0.0])
    b = np.array([0.0, 0.0, 0.25, 0.75])
    assert M.hellinger(a, b) == pytest.approx(1.0)
    d_pq, d_qp = M.hellinger(p, q), M.hellinger(q, p)
    assert d_pq.shape == (5,)
    np.testing.assert_allclose(d_pq, d_qp)
    assert np.all((d_pq > 0) & (d_pq < 1))
    # vectorised over joints == one at a time
    np.testing.assert_allclose(d_pq, [M.hellinger(p[i], q[i]) for i in range(5)])


def test_hellinger_rejects_bad_input():
    with pytest.raises(ValueError, match="normalised"):
        M.hellinger(np.array([1.0, 1.0]), np.array([0.5, 0.5]))
    with pytest.raises(ValueError, match="same shape"):
        M.hellinger(np.ones(3) / 3, np.ones(4) / 4)
    with pytest.raises(ValueError, match="non-negative"):
        M.hellinger(np.array([1.5, -0.5]), np.array([0.5, 0.5]))


def test_hellinger_speed_pools_clips():
    clips = _smooth_clips(3, 60, 4, seed=2)
    np.testing.assert_allclose(M.hellinger_speed(clips, clips, [0, 3]), 0.0, atol=1e-7)
    fast = [3.0 * c for c in clips]
    d = M.hellinger_speed(fast, clips, [0, 3])
    assert d.shape == (2,) and np.all(d > 0.3)
    # pooling == one histogram of all per-clip speeds (no speed across a clip boundary)
    sp = np.concatenate([M.joint_speeds(c) for c in clips])[:, [1]]
    h_pooled = M._histograms(sp, M.SPEED_BIN_EDGES_CM_S)
    h_other = M._histograms(np.concatenate([M.joint_speeds(c) for c in fast])[:, [1]], M.SPEED_BIN_EDGES_CM_S)
    np.testing.assert_allclose(M.hellinger_speed(fast, clips, [1]), M.hellinger(h_other, h_pooled))
    with pytest.raises(ValueError):
        M.hellinger_speed([], clips, [0])
    with pytest.raises(ValueError):
        M.hellinger_speed(clips, clips, [9])


# --------------------------------------------------------------------------- FGD


def test_frechet_distance_analytic():
    rng = np.random.default_rng(3)
    f = rng.normal(0, 1, (400, 6)) @ rng.normal(0, 1, (6, 6))
    assert F.frechet_distance(f, f) == pytest.approx(0.0, abs=1e-6)
    v = np.array([1.0, -2.0, 0.5, 0.0, 3.0, 1.0])
    assert F.frechet_distance(f, f + v) == pytest.approx(v @ v, rel=1e-6)  # same covariance
    # f2 = 2 (f - mean): S2 = 4 S1 -> Tr(S + 4S - 2 * 2S) = Tr(S)
    fc = f - f.mean(0)
    expected = np.sum(f.mean(0) ** 2) + np.trace(np.cov(f, rowvar=False))
    assert F.frechet_distance(f, 2 * fc) == pytest.approx(expected, rel=1e-6)
    # fewer samples than dimensions: singular covariances still give a finite, real distance
    small = rng.normal(0, 1, (5, 32))
    assert np.isfinite(F.frechet_distance(small, small + 1.0))
    with pytest.raises(ValueError):
        F.frechet_distance(f, f[:, :5])
    with pytest.raises(ValueError):
        F.frechet_distance(f[:1], f)


@pytest.fixture(scope="module")
def fgd_setup():
    train = _smooth_clips(24, 90, 4, seed=4)
    test = _smooth_clips(24, 90, 4, seed=5)
    rng_state = torch.get_rng_state()
    threads = torch.get_num_threads()
    enc = F.train_fgd_autoencoder(train, window=30, epochs=4, seed=7)
    assert torch.equal(torch.get_rng_state(), rng_state), "training touched the global torch RNG"
    assert torch.get_num_threads() == threads
    return enc, train, test


def test_fgd_self_zero_and_perturbations_larger(fgd_setup):
    enc, train, test = fgd_setup
    assert enc.encode(F.clip_windows(test[0], 30)).shape == (5, 32)  # 90 frames, stride 15
    self_d = F.fgd(enc, test, test)
    assert abs(self_d) < 1e-6
    rng = np.random.default_rng(6)
    shifted = [F.fgd(enc, [c + np.array([d, 0, 0]) for c in test], test) for d in (1.0, 3.0, 10.0)]
    noisy = [F.fgd(enc, [c + rng.normal(0, sd, c.shape) for c in test], test) for sd in (1.0, 3.0, 10.0)]
    # grows with the size of the perturbation, from ~0 for the set itself
    assert self_d + 1e-5 < shifted[0] < shifted[1] < shifted[2]
    assert self_d + 1e-5 < noisy[0] < noisy[1] < noisy[2]
    assert F.fgd(enc, test, train) > 100 * noisy[0]  # other motion is farther than 1 cm jitter


def test_fgd_deterministic_with_seed(fgd_setup):
    enc, train, test = fgd_setup
    again = F.train_fgd_autoencoder(train, window=30, epochs=4, seed=7)
    other = F.train_fgd_autoencoder(train, window=30, epochs=4, seed=8)
    for k, v in enc.state_dict().items():
        assert torch.equal(v, again.state_dict()[k]), k
    assert not torch.equal(enc.to_latent.weight, other.to_latent.weight)
    assert F.fgd(enc, test, train) == F.fgd(again, test, train)


def test_fgd_save_load_weights_only(fgd_setup, tmp_path):
    enc, _, test = fgd_setup
    path = enc.save(tmp_path / "fgd.pt")
    ckpt = torch.load(path, weights_only=True)
    json.dumps(ckpt["config"])  # config is JSON-able
    assert all(isinstance(v, torch.Tensor) for v in ckpt["state_dict"].values())
    loaded = F.FGDEncoder.load(path)
    np.testing.assert_array_equal(loaded.features(test), enc.features(test))
    np.testing.assert_array_equal(loaded.std.numpy(), enc.std.numpy())
    torch.save({"config": {"format": "other"}, "state_dict": {}}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="checkpoint"):
        F.FGDEncoder.load(tmp_path / "bad.pt")


def test_fgd_window_60_and_bad_input(fgd_setup):
    enc, train, _ = fgd_setup
    enc60 = F.train_fgd_autoencoder(train[:6], window=60, epochs=1, seed=0)
    assert enc60.features(train[:2]).shape == (4, 32)  # 90 frames: windows at 0 and 30
    with pytest.raises(ValueError, match="features"):
        enc.features([np.zeros((40, 5, 3))])  # wrong joint count for this encoder
    with pytest.raises(ValueError, match="frames"):
        enc.features([np.zeros((20, 4, 3))])  # shorter than the window
    with pytest.raises(ValueError, match="T, J, 3"):
        enc.features([np.zeros((40, 12))])
    with pytest.raises(ValueError):
        F.train_fgd_autoencoder(train, window=4)


# --------------------------------------------------------------------------- beat consistency

SR = 22050
ONSETS_S = np.arange(1.0, 10.0)  # clicks at 1, 2, ..., 9 s
DURATION_S = 10.5


def _clicks() -> np.ndarray:
    import librosa

    return librosa.clicks(times=ONSETS_S, sr=SR, length=int(DURATION_S * SR))


def _oscillation(shift_s: float, n_joints: int = 3) -> np.ndarray:
    """Joints moving as A cos(pi (t - shift)): speed minima at integer seconds + shift."""
    t = np.arange(int(DURATION_S * FPS))[:, None] / FPS  # (T, 1)
    amp = np.linspace(10.0, 30.0, n_joints)[None, :]  # (1, J) cm
    pos = np.zeros((len(t), n_joints, 3))
    pos[..., 0] = amp * np.cos(np.pi * (t - shift_s))
    pos[..., 1] = 0.3 * amp * np.cos(np.pi * (t - shift_s))
    return pos


def test_audio_onsets_find_clicks():
    on = M.audio_onsets(_clicks(), SR)
    assert len(on) == len(ONSETS_S)
    np.testing.assert_allclose(on, ONSETS_S, atol=0.05)


def test_motion_beats_at_speed_minima_and_not_in_noise():
    beats = M.motion_beats(_oscillation(0.0))
    times = np.nonzero(beats[:, 0])[0] / FPS
    np.testing.assert_allclose(times, np.arange(1.0, 11.0)[: len(times)], atol=1e-9)
    assert len(times) == 10  # 1 ... 10 s (0 s is the first frame, never a beat)
    rng = np.random.default_rng(9)
    still = np.zeros((2000, 5, 3)) + rng.normal(0, 0.3, (2000, 5, 3))  # 100 s of 3 mm jitter
    assert M.motion_beats(still).sum() / 5 / 100 < 0.05  # beats per second per joint


def test_beat_consistency_aligned_beats_shifted():
    y = _clicks()
    aligned = M.beat_consistency(y, SR, _oscillation(0.0))
    shifted = M.beat_consistency(y, SR, _oscillation(0.5))
    assert aligned > 0.95
    assert shifted < 0.4  # exp(-0.5^2 / (2 * 0.3^2)) = 0.25
    assert aligned > shifted
    assert M.beat_consistency(y, SR, _oscillation(0.0), joint_idx=[1]) > 0.95


def test_beat_alignment_exact():
    T = 200
    beats = np.zeros((T, 2), bool)
    beats[[20, 60, 100], 0] = True  # joint 1 never has a beat
    # onsets: before the first beat, on a beat, just before a beat, just after one
    scores = M.beat_alignment(np.array([0.5, 1.0, 2.9, 5.15]), beats, FPS, sigma_s=0.3)
    d = np.array([0.5, 0.0, 0.1, 0.15])
    expected0 = np.exp(-(d**2) / (2 * 0.3**2)).mean()
    np.testing.assert_allclose(scores, [expected0, 0.0])
    with pytest.raises(ValueError, match="onsets"):
        M.beat_alignment(np.array([50.0]), beats, FPS)


def test_beat_consistency_bad_input():
    with pytest.raises(ValueError, match="mono"):
        M.beat_consistency(np.zeros((2, 100)), SR, _oscillation(0.0))
    with pytest.raises(ValueError, match="T, J, 3"):
        M.beat_consistency(_clicks(), SR, np.zeros((100, 3)))


# --------------------------------------------------------------------------- diversity


def test_pairwise_diversity():
    one = _smooth_clips(1, 30, 4, seed=10)[0]
    assert M.pairwise_diversity(np.stack([one] * 3)) == 0.0
    two = np.stack([one, one + np.array([3.0, 4.0, 0.0])])
    assert M.pairwise_diversity(two) == pytest.approx(5.0)
    # three samples offset by 0, 5, 10 cm along x: pair distances 5, 10, 5 -> mean 20/3
    three = np.stack([one + np.array([d, 0, 0]) for d in (0.0, 5.0, 10.0)])
    assert M.pairwise_diversity(three) == pytest.approx(20 / 3)
    with pytest.raises(ValueError, match="S >= 2"):
        M.pairwise_diversity(one[None])
    with pytest.raises(ValueError):
        M.pairwise_diversity(one)


def test_distances_to_reference_best_and_mean_of_s():
    nat = _smooth_clips(1, 30, 4, seed=12)[0]
    assert M.distances_to_reference(np.stack([nat] * 3), nat).tolist() == [0.0, 0.0, 0.0]
    # samples offset by 3, 5 (3-4-0) and 13 (5-12-0) cm: each distance is its offset, whatever the motion
    offsets = np.array([[3.0, 0, 0], [3.0, 4.0, 0], [5.0, 0, 12.0]])
    d = M.distances_to_reference(np.stack([nat + o for o in offsets]), nat)
    np.testing.assert_allclose(d, [3.0, 5.0, 13.0])
    assert d.min() == pytest.approx(3.0) and d.mean() == pytest.approx(7.0)
    rng = np.random.default_rng(13)
    noisy = nat[None] + rng.normal(0, 2, (5, *nat.shape))
    d = M.distances_to_reference(noisy, nat)
    assert d.min() <= d.mean() and (d > 0).all()
    assert M.distances_to_reference(noisy[:1], nat).shape == (1,)  # one sample: best = mean
    with pytest.raises(ValueError, match="same frames"):
        M.distances_to_reference(noisy[:, :-1], nat)
    with pytest.raises(ValueError, match="S >= 1"):
        M.distances_to_reference(nat, nat)


def test_time_normalise_keeps_ends_and_linear_motion():
    T, n = 37, 80
    ramp = np.linspace(0.0, 36.0, T)[:, None, None] * np.array([1.0, -2.0, 0.5])  # (T, 1, 3), linear in time
    out = M.time_normalise(ramp, n)
    assert out.shape == (n, 1, 3)
    np.testing.assert_allclose(out[[0, -1]], ramp[[0, -1]])
    np.testing.assert_allclose(out[:, 0, 0], np.linspace(0.0, 36.0, n))  # linear stays linear
    np.testing.assert_allclose(M.time_normalise(ramp, T), ramp)  # its own length: unchanged
    with pytest.raises(ValueError, match="n_frames"):
        M.time_normalise(ramp, 1)
    with pytest.raises(ValueError, match="at least 2 frames"):
        M.time_normalise(ramp[:1], n)


def test_take_pair_distances_are_time_normalised():
    """Three takes of one gesture performed at different speeds (40, 61 and 100 frames: the same path
    in normalised time, linear so resampling is exact), offset by 0, 3 and 7 cm along x: after time
    normalisation the pair distances are the offsets' differences, 3, 7 and 4 cm."""

    def take(n, dx):
        s = np.linspace(0.0, 1.0, n)[:, None, None]  # normalised time
        return np.concatenate([s * [20.0, 10.0, 0.0], s * [0.0, -15.0, 5.0]], axis=1) + [dx, 0.0, 0.0]

    takes = [take(40, 0.0), take(61, 3.0), take(100, 7.0)]
    np.testing.assert_allclose(M.take_pair_distances(takes, 80), [3.0, 7.0, 4.0])
    np.testing.assert_allclose(M.take_pair_distances(takes, 17), [3.0, 7.0, 4.0])  # any common length
    # without time normalisation the same takes would not even share a frame count
    assert M.take_pair_distances(takes[:1], 80).shape == (0,)
    # the same path at another speed is the same gesture: 0 cm
    assert M.take_pair_distances([take(40, 0.0), take(90, 0.0)], 80) == pytest.approx([0.0], abs=1e-9)


def test_l1_diversity():
    pose = np.random.default_rng(11).normal(0, 10, (1, 4, 3))
    assert M.l1_diversity([np.repeat(pose, 10, 0)] * 3) == pytest.approx(0.0, abs=1e-12)
    a = np.zeros((10, 4, 3))
    a[..., 0] = 1.0
    # mean pose x = 0; |x| = 1 on one axis of three -> 1/3
    assert M.l1_diversity([a, -a]) == pytest.approx(1 / 3)
    assert M.l1_diversity(np.stack([a, -a])) == pytest.approx(1 / 3)
    with pytest.raises(ValueError):
        M.l1_diversity([])
    with pytest.raises(ValueError):
        M.l1_diversity([a, np.zeros((10, 5, 3))])


# --------------------------------------------------------------------------- real SeG takes


@pytest.mark.slow
def test_metrics_on_real_seg_takes():
    takes = [
        "ARMS_AKIMBO-1.bvh",
        "HANDS_T_SIGN-3.bvh",
        "NECK_RUB-1.bvh",
        "PALMS_RUB-2.bvh",
        "FOREARM_CUT-1.bvh",
        "HAND_WAG-1.bvh",
    ]
    clips, fulls = [], []
    for name in takes:
        m = _seg_take(name)
        pos = skeleton.motion_positions(m)[::3]  # 60 -> 20 fps: every third frame
        fulls.append(pos)
        clips.append(M.upper_body_positions(pos, m.skeleton.names))
    names = m.skeleton.names
    jerk = np.mean([M.average_jerk(c) for c in clips])
    acc = np.mean([M.average_acceleration(c) for c in clips])
    assert 100 < jerk < 20000 and 10 < acc < 1000  # cm/s^3, cm/s^2: human gesture range
    rng = np.random.default_rng(12)
    noisy = [c + rng.normal(0, 1.0, c.shape) for c in clips]
    assert np.mean([M.average_jerk(c) for c in noisy]) > 5 * jerk
    wr = joints.wrist_indices(names)
    assert np.all(M.hellinger_speed(fulls, fulls, wr) < 1e-7)
    assert np.all(M.hellinger_speed([f + rng.normal(0, 1.0, f.shape) for f in fulls], fulls, wr) > 0.1)
    enc = F.train_fgd_autoencoder(clips, window=30, epochs=3, seed=0)
    assert abs(F.fgd(enc, clips, clips)) < 1e-6
    assert F.fgd(enc, [c + rng.normal(0, 3.0, c.shape) for c in clips], clips) > 1e-3
    samples = np.stack([clips[0], clips[0] + rng.normal(0, 1.0, clips[0].shape)])
    assert M.pairwise_diversity(samples) > 0 and M.l1_diversity(clips) > 0
