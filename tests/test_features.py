"""Preprocessing: feature shapes and alignment of modalities, the cache and its invalidation."""

import json

import numpy as np
import pytest

import cgvu.features as features
from cgvu import timeline
from cgvu.features import preprocess
from cgvu.representation import pose_dim
from cgvu.speech import audio, text
from cgvu.speech.words import frame_word_index, read_genea_json


def test_feature_shapes_and_frame_alignment(tiny_corpus, tiny_features):
    fs = tiny_features
    assert fs.skeleton.n_joints == 51
    for s in fs.sequences:
        T = s.n_frames
        assert s.mel.shape == (T, 27) and s.word_feats.shape == (T, 32) and s.pose.shape == (T, pose_dim(fs.skeleton))
        if s.phase == 0:
            y = audio.load(tiny_corpus / "Audio" / f"{s.stem}.wav")
            assert T <= timeline.n_frames(len(y), audio.SAMPLE_RATE) and T >= timeline.n_frames(len(y), audio.SAMPLE_RATE) - 1
        words = read_genea_json(tiny_corpus / "Transcripts" / f"{s.stem}.json")
        uncovered = frame_word_index(words, T) < 0
        assert np.all(s.word_feats[uncovered] == 0) and np.all(np.abs(s.word_feats[~uncovered]).sum(1) > 0)


def test_training_split_has_three_phases_and_stats_come_from_training(tiny_features):
    fs = tiny_features
    assert sorted({s.phase for s in fs.split("train")}) == [0, 1, 2]
    assert {s.phase for s in fs.split("val")} == {0} and {s.phase for s in fs.split("test")} == {0}
    train_pose = np.concatenate([s.pose for s in fs.split("train")])
    assert np.allclose(fs.norm.pose_mean, train_pose.mean(0), atol=1e-4)
    assert fs.pca.components.shape == (32, 384)


def test_training_speech_mean_comes_from_training_recordings(tiny_features):
    fs = tiny_features
    means = [features.speech_band_mean(s.mel) for s in fs.split("train") if s.phase == 0]
    assert fs.norm.mel_speech_mean.shape == (27,)
    assert np.allclose(fs.norm.mel_speech_mean, np.mean(means, axis=0), atol=1e-5)


def _speech_like(seed=0, T=200):
    rng = np.random.default_rng(seed)
    mel = rng.normal(-4.0, 1.5, (T, 27)).astype(np.float32) + np.linspace(1, -2, 27, dtype=np.float32)
    mel[40:70] = np.log(audio.LOG_EPS)  # a pause of digital silence
    return mel


def test_speech_band_mean_ignores_pauses_and_follows_the_voice():
    mel = _speech_like()
    m = features.speech_band_mean(mel)
    assert np.allclose(m, np.concatenate([mel[:40], mel[70:]]).mean(0), atol=1e-5)  # the pause is left out
    longer = np.concatenate([mel, np.full((300, 27), np.log(audio.LOG_EPS), np.float32)])  # 15 s more silence
    assert np.allclose(features.speech_band_mean(longer), m, atol=1e-5)
    shift = np.linspace(-0.7, 0.5, 27, dtype=np.float32)  # another voice's spectrum: some bands up, some down
    assert np.allclose(features.speech_band_mean(mel + shift), m + shift, atol=1e-4)
    silence = np.full((400, 27), np.log(audio.LOG_EPS), np.float32)
    assert features.speech_band_mean(np.zeros((0, 27), np.float32)) is None
    assert features.speech_band_mean(silence) is None
    assert features.speech_band_mean(np.where(np.arange(400)[:, None] == 3, np.nan, silence)) is None
    sparse = silence.copy()
    sparse[:12] = mel[:12]  # 3 % speech: the loud-frame percentile is silence, the speech still counts
    assert np.allclose(features.speech_band_mean(sparse), mel[:12].mean(0), atol=1e-5)


def test_recording_mel_norm_removes_a_voice_offset_that_the_corpus_norm_keeps():
    norm = features.Normalizer(
        np.full(27, -5.0, np.float32),
        np.full(27, 3.0, np.float32),
        np.zeros(4, np.float32),
        np.ones(4, np.float32),
        np.linspace(-3, -6, 27).astype(np.float32),
    )
    mel = _speech_like()
    shift = np.linspace(-0.7, 0.5, 27, dtype=np.float32)
    a, b = norm.speech_mel(mel, "recording"), norm.speech_mel(mel + shift, "recording")
    assert np.abs(a - b).max() < 1e-4  # the same features whatever the voice's spectral offset
    assert np.abs(norm.speech_mel(mel, "corpus") - norm.speech_mel(mel + shift, "corpus")).max() > 0.2
    assert np.array_equal(norm.speech_mel(mel, "corpus"), norm.mel(mel))
    # the recording's speech now sits where the training speech sat
    assert np.allclose(features.speech_band_mean(a * norm.mel_std + norm.mel_mean), norm.mel_speech_mean, atol=1e-4)
    assert np.abs(np.diff(a, axis=0) - np.diff(norm.mel(mel), axis=0)).max() < 1e-5  # changes within it kept
    silence = np.full((100, 27), np.log(audio.LOG_EPS), np.float32)
    assert np.array_equal(norm.speech_mel(silence, "recording"), norm.mel(silence))  # no speech: not moved
    with pytest.raises(ValueError, match="mel_norm"):
        norm.speech_mel(mel, "utterance")
    old = features.Normalizer(norm.mel_mean, norm.mel_std, norm.pose_mean, norm.pose_std)
    with pytest.raises(ValueError, match="training speech mean"):
        old.speech_mel(mel, "recording")
    assert features.Normalizer.from_arrays(old.to_arrays()).mel_speech_mean is None  # statistics saved before it load
    assert np.array_equal(features.Normalizer.from_arrays(norm.to_arrays()).mel_speech_mean, norm.mel_speech_mean)


def test_pose_features_decode_back_to_the_motion(tiny_corpus, tiny_features):
    from cgvu import bvh
    from cgvu.skeleton import forward_kinematics, motion_positions, resample_motion

    s = next(x for x in tiny_features.sequences if x.stem == "Recording_001" and x.phase == 0)
    root, rot = tiny_features.codec.decode(s.pose)
    ours = forward_kinematics(tiny_features.skeleton, root, rot)
    ref = motion_positions(resample_motion(bvh.read(tiny_corpus / "Motion" / "Recording_001.bvh"), 20))[: s.n_frames]
    assert np.abs(ours - ref).max() < 0.05  # cm (float32 storage)


def test_rerun_uses_the_cache_and_a_changed_input_invalidates_it(tiny_corpus, tmp_path, monkeypatch):
    import shutil

    corpus = tmp_path / "c"
    shutil.copytree(tiny_corpus, corpus, ignore=shutil.ignore_patterns(".cgvu_cache"))
    first = preprocess(corpus, progress=False)
    calls = []
    real_load = features.audio.load
    monkeypatch.setattr(features.audio, "load", lambda *a, **k: calls.append(a[0]) or real_load(*a, **k))
    again = preprocess(corpus, progress=False)
    assert calls == []  # everything from the cache
    assert all(np.array_equal(a.pose, b.pose) for a, b in zip(first.sequences, again.sequences))
    tr = corpus / "Transcripts" / "Recording_002.json"
    data = json.loads(tr.read_text())
    data[0]["alternatives"][0]["words"][0]["word"] = "changed"
    tr.write_text(json.dumps(data))
    preprocess(corpus, progress=False)
    assert [p.stem for p in calls] == ["Recording_002"]


def test_a_changed_setting_invalidates_the_cache(tiny_corpus, tmp_path, monkeypatch):
    import shutil

    corpus = tmp_path / "c"
    shutil.copytree(tiny_corpus, corpus, ignore=shutil.ignore_patterns(".cgvu_cache"))
    preprocess(corpus, progress=False)
    calls = []
    real_load = features.audio.load
    monkeypatch.setattr(features.audio, "load", lambda *a, **k: calls.append(a[0]) or real_load(*a, **k))
    preprocess(corpus, settings=features.FeatureSettings(bert_model=text.model_name(), train_phases=1), progress=False)
    assert len(calls) == 8


def test_encode_words_pools_subwords_and_handles_long_transcripts(monkeypatch):
    words = "the zorblaxification of unbelievably long words".split()
    v = text.encode_words(words)
    assert v.shape == (len(words), 384) and np.isfinite(v).all()
    monkeypatch.setattr(text, "MAX_TOKENS", 12)  # force several overlapping chunks
    long = (words * 30)[:130]
    v2 = text.encode_words(long)
    assert v2.shape == (130, 384) and np.all(np.abs(v2).sum(1) > 0)
    # context matters: the same word in different sentences gets different vectors
    a = text.encode_words("I sat by the river bank".split())[-1]
    b = text.encode_words("I paid money into the bank".split())[-1]
    assert not np.allclose(a, b, atol=1e-3)


def test_pca_refuses_vectors_of_another_model():
    pca = text.WordPCA.fit(np.random.default_rng(0).normal(size=(100, 384)).astype(np.float32))
    assert pca.transform(np.zeros((3, 384), np.float32)).shape == (3, 32)
    with pytest.raises(ValueError, match="different BERT"):
        pca.transform(np.zeros((3, 768), np.float32))


def test_corpus_statistics_are_cached_and_reused(tiny_corpus, tmp_path, monkeypatch):
    import shutil

    corpus = tmp_path / "c"
    shutil.copytree(tiny_corpus, corpus, ignore=shutil.ignore_patterns(".cgvu_cache"))
    first = preprocess(corpus, progress=False)
    assert len(list((corpus / ".cgvu_cache").glob("corpus-*.npz"))) == 1
    monkeypatch.setattr(features.text.WordPCA, "fit", lambda *a, **k: pytest.fail("PCA refitted"))
    again = preprocess(corpus, progress=False)
    assert np.array_equal(first.pca.components, again.pca.components)
    assert np.array_equal(first.norm.pose_std, again.norm.pose_std) and np.array_equal(first.start_pose, again.start_pose)


def test_corpus_key_follows_recordings_and_splits_not_their_order():
    raw = {"b": {"key": "k2"}, "a": {"key": "k1"}}
    key = features._corpus_key(raw, {"a": "train", "b": "test"})
    assert len(key) == 16
    assert features._corpus_key(dict(reversed(raw.items())), {"b": "test", "a": "train"}) == key
    assert features._corpus_key(raw, {"a": "train", "b": "train"}) != key  # a changed split
    assert features._corpus_key({**raw, "b": {"key": "k3"}}, {"a": "train", "b": "test"}) != key  # a changed recording


def test_fitted_normalizer_floors_the_pose_std_and_starts_at_the_mean_first_pose():
    from types import SimpleNamespace

    rng = np.random.default_rng(0)
    D = 9
    seqs = [
        SimpleNamespace(mel=rng.normal(size=(10, 4)).astype(np.float32), pose=np.ones((10, D)), phase=k % 2) for k in range(4)
    ]
    seqs[0].pose[:, 0] += np.arange(10) * 100.0  # a moving root coordinate: its std is above the floor
    seqs[2].pose[0] = 3.0  # phase 0: its first pose counts for the start pose
    seqs[1].pose[0] = 50.0  # phase 1: does not
    norm, start = features._fit_normalizer(seqs, np.zeros(4, np.float32))
    assert norm.pose_std[0] > features.STD_FLOOR_ROOT_CM
    assert np.all(norm.pose_std[3:] >= features.STD_FLOOR_6D)
    np.testing.assert_allclose(start, [2.0] * D)  # the mean of 1 (sequence 0) and 3 (sequence 2)
    assert start.dtype == np.float32
    still = [SimpleNamespace(mel=s.mel, pose=np.ones((10, D)), phase=0) for s in seqs]
    norm, _ = features._fit_normalizer(still, np.zeros(4, np.float32))
    np.testing.assert_array_equal(norm.pose_std, [features.STD_FLOOR_ROOT_CM] * 3 + [features.STD_FLOOR_6D] * (D - 3))
