"""cgvu.eval.study: information measures with their chance level, kinematics, manifest annotations."""

import numpy as np
import pytest

from cgvu import timeline
from cgvu.eval import study
from cgvu.speech import audio


def test_entropy_and_mutual_information_by_hand():
    assert study.entropy_bits([0, 1, 0, 1]) == pytest.approx(1.0)
    assert study.entropy_bits([3, 3, 3]) == 0.0
    x = np.array([0, 0, 1, 1, 2, 2, 3, 3])
    assert study.mutual_information_bits(x, x) == pytest.approx(2.0)
    assert study.mutual_information_bits(x, 7 - 2 * x) == pytest.approx(2.0)  # any relabelling
    assert study.mutual_information_bits(x, x // 2) == pytest.approx(1.0)  # y a function of x: H(y)
    # independent by construction: every (x, y) pair occurs once
    xi, yi = np.meshgrid(np.arange(4), np.arange(3))
    assert study.mutual_information_bits(xi.ravel(), yi.ravel()) == pytest.approx(0.0, abs=1e-12)
    # a hand-computed 2x2 table: p = [[3/8, 1/8], [1/8, 3/8]] -> I = 1 - H(1/4) bits
    a = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    b = np.array([0, 0, 0, 1, 1, 1, 1, 0])
    h = -(0.25 * np.log2(0.25) + 0.75 * np.log2(0.75))
    assert study.mutual_information_bits(a, b) == pytest.approx(1 - h)


def test_mutual_information_rejects_bad_input():
    with pytest.raises(ValueError, match="same length"):
        study.mutual_information_bits([0, 1], [0, 1, 1])
    with pytest.raises(ValueError, match="integers"):
        study.mutual_information_bits([0.5, 1.0], [0, 1])
    with pytest.raises(ValueError, match="1-D"):
        study.mutual_information_bits(np.zeros((2, 2), int), np.zeros((2, 2), int))


def _blocky(rng, n, k, block):
    """A discrete series holding each value for a random run of ~``block`` frames (autocorrelated,
    like states); runs start at random frames, so two such series share no change points."""
    runs = rng.geometric(1 / block, n)
    return np.repeat(rng.integers(0, k, n), runs)[:n]


def test_shift_baseline_separates_dependence_from_chance():
    rng = np.random.default_rng(1)
    states = [_blocky(rng, 600, 5, 15) for _ in range(3)]
    independent = [_blocky(rng, 600, 4, 15) for _ in range(3)]
    dep = [(s + (rng.random(600) < 0.2)) % 5 for s in states]  # states, mostly copied
    r_ind = study.mi_against_shifts(states, independent, n_shifts=99, min_shift_frames=50, seed=0)
    r_dep = study.mi_against_shifts(states, dep, n_shifts=99, min_shift_frames=50, seed=0)
    assert r_ind.n_frames == 1800 and r_ind.n_shifts == 99
    assert r_ind.mi_bits > 0  # the plug-in estimate is biased up ...
    assert r_ind.p_value > 0.05 and abs(r_ind.excess_bits) < 0.02  # ... and the baseline sees it
    assert r_dep.p_value == pytest.approx(1 / 100) and r_dep.excess_bits > 1.0
    assert r_dep.null_p95_bits < r_dep.mi_bits
    assert r_dep.feature_entropy_bits == pytest.approx(study.entropy_bits(np.concatenate(dep)))
    # deterministic given the seed
    assert study.mi_against_shifts(states, independent, 20, 50, seed=3) == study.mi_against_shifts(
        states, independent, 20, 50, seed=3
    )


def test_shift_baseline_rejects_short_or_mismatched_sequences():
    s = np.zeros(100, int)
    with pytest.raises(ValueError, match="too short"):
        study.mi_against_shifts([s], [s], min_shift_frames=50)
    with pytest.raises(ValueError, match="pair 0"):
        study.mi_against_shifts([s], [s[:-1]], min_shift_frames=10)
    with pytest.raises(ValueError, match="same, non-zero number"):
        study.mi_against_shifts([s], [s, s], min_shift_frames=10)


def test_quantile_bins_are_equal_count_and_follow_the_reference():
    v = np.arange(100.0)
    b = study.quantile_bins(v, 4)
    assert np.array_equal(np.bincount(b), [25, 25, 25, 25])
    assert np.all(np.diff(b) >= 0)
    ref = np.arange(1000.0)
    assert np.array_equal(study.quantile_bins([-5.0, 400.0, 2000.0], 4, reference=ref), [0, 1, 3])
    with pytest.raises(ValueError, match="n_bins"):
        study.quantile_bins(v, 1)


def test_wrist_speed_height_is_hip_centric():
    names = [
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
    T = 5
    pos = np.zeros((T, len(names), 3))
    pos[:, names.index("LeftWrist"), 1] = 10.0
    pos[:, names.index("RightWrist"), 1] = 20.0 + np.arange(T)  # rises 1 cm per frame
    walk = np.arange(T)[:, None] * np.array([3.0, 0.0, 4.0])  # the whole body moves 5 cm per frame
    pos += walk[:, None, :]
    speed, height = study.wrist_speed_height(pos, names, fps=20)
    assert speed.shape == height.shape == (T,)
    assert np.allclose(speed, 0.5 * 20.0)  # mean of 0 and 20 cm/s; walking does not count
    assert np.allclose(height, 15.0 + 0.5 * np.arange(T))


def test_per_state_means_counts_and_unused_states():
    means, counts = study.per_state_means([0, 0, 2, 2, 2], [1.0, 3.0, 5.0, 6.0, 7.0], n_states=4)
    assert np.array_equal(counts, [2, 0, 3, 0])
    assert means[0] == 2.0 and means[2] == 6.0 and np.isnan(means[1]) and np.isnan(means[3])
    with pytest.raises(ValueError, match="states must lie"):
        study.per_state_means([0, 5], [1.0, 2.0], n_states=4)


def test_frame_annotations_from_a_hand_written_manifest():
    manifest = [
        {
            "recording": "R1",
            "start_s": 0.0,
            "end_s": 1.0,
            "speech_start_s": 0.2,
            "speech_end_s": 0.6,
            "active_start_s": 0.1,
            "active_end_s": 0.5,
            "label": "WAVE",
        },
        {
            "recording": "R1",
            "start_s": 1.5,
            "end_s": 2.0,
            "speech_start_s": 1.6,
            "speech_end_s": 1.8,
            "active_start_s": 1.7,
            "active_end_s": 1.9,
            "label": "NOD",
        },
        {
            "recording": "R2",
            "start_s": 0.0,
            "end_s": 9.0,
            "speech_start_s": 0.0,
            "speech_end_s": 9.0,
            "active_start_s": 0.0,
            "active_end_s": 9.0,
            "label": "OTHER",
        },
    ]
    a = study.frame_annotations(manifest, "R1", n_frames=42, fps=20)
    assert a.labels == [study.NO_LABEL, "WAVE", "NOD"]
    t = np.arange(42) / 20
    assert np.array_equal(a.speech, ((t >= 0.2) & (t < 0.6)) | ((t >= 1.6) & (t < 1.8)))
    assert a.phase[0] == 1 and a.phase[2] == 2 and a.phase[9] == 2 and a.phase[10] == 1  # [0.1, 0.5)
    assert np.all(a.phase[20:30] == 0) and np.all(a.label[20:30] == 0)  # the pause 1.0-1.5 s
    assert a.label[5] == 1 and a.label[35] == 2 and a.phase[40] == 0  # 2.0 s: after the last segment
    with pytest.raises(ValueError, match="no segment"):
        study.frame_annotations(manifest, "R3", 10)


def test_speech_energy_follows_loudness():
    sr = audio.SAMPLE_RATE
    t = np.arange(sr) / sr
    y = np.where(t < 0.5, 0.5, 0.05) * np.sin(2 * np.pi * 440 * t)
    e = study.speech_energy_db(y.astype(np.float32), sr)
    assert e.shape == (timeline.n_frames(len(y), sr),)
    assert e[2:8].mean() - e[12:18].mean() == pytest.approx(20.0, abs=1.0)  # 10x amplitude = 20 dB


def test_the_forcing_study_moves_each_state_against_its_free_twin(speech_clip, tiny_model):
    """Every (module, state) forced over 1-2 s against the free samples of the same seed: the
    distances are measured where the forcing is (0 before it, by the twin construction), the
    forcing of the selected state only where it was not already selected."""
    from dataclasses import replace

    from cgvu.eval import metrics
    from cgvu.pipeline import ForceState, GenerationRequest, Pipeline

    wav, text = speech_clip
    pipe = Pipeline(tiny_model)
    req = GenerationRequest(audio=wav, text=text, checkpoint=tiny_model, samples=2, seed=1, fps=30, check_text=False)
    res = study.forcing_study(pipe, req, (1.0, 2.0))
    cfg = pipe.model.config.model
    assert res.inside_cm.shape == res.after_cm.shape == (cfg.n_modules, cfg.n_states) and res.samples == 2
    assert (res.inside_cm > 0).any() and np.isfinite(res.after_cm).all() and res.free_apart_cm > 0
    # one cell by hand: module 2, state 4, as the pipeline gives it
    names = pipe.model.skeleton.names
    plain = replace(req, fps=timeline.FPS)
    free = [metrics.upper_body_positions(s.positions, names) for s in pipe.generate(plain).samples]
    forced = pipe.generate(replace(plain, force=[ForceState(1, 3, 1.0, 2.0)])).samples
    d = np.mean(
        [
            np.linalg.norm(metrics.upper_body_positions(s.positions, names) - f, axis=-1).mean(-1)[20:40].mean()
            for s, f in zip(forced, free)
        ]
    )
    assert res.inside_cm[1, 3] == pytest.approx(d)
    moved = res.modules_moved(float(res.inside_cm.max()))
    assert moved.dtype == bool and moved.sum() >= 1 and not res.modules_moved(float(res.inside_cm.max()) + 1).any()
    with pytest.raises(ValueError, match="inside the speech"):
        study.forcing_study(pipe, req, (50.0, 51.0))
