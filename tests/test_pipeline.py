"""The generation pipeline: files and keys, frame counts, determinism, forcing, bad input."""

import json

import numpy as np
import pytest

from cgvu import bvh, timeline
from cgvu.checkpoint import CheckpointError
from cgvu.outputs import generate_to_dir
from cgvu.pipeline import ForceState, GenerationError, GenerationRequest, Pipeline, parse_force_state, smooth
from cgvu.skeleton import motion_positions
from cgvu.speech import audio


def req(clip, model, **kw):
    wav, text = clip
    return GenerationRequest(audio=wav, text=kw.pop("text", text), checkpoint=model, **kw)


def test_outputs_files_keys_and_lengths(speech_clip, tiny_model, tmp_path):
    out = tmp_path / "gen"
    summary = generate_to_dir(req(speech_clip, tiny_model, samples=3, seed=4), out)
    res = json.loads((out / "result.json").read_text())
    for key in ("fps", "n_frames", "duration_s", "samples", "words", "words_source", "seed", "temperature", "timings_s"):
        assert key in res, key
    for key in ("load", "features", "alignment", "generation", "export", "render"):
        assert key in res["timings_s"], key
    assert res == summary
    y = audio.load(speech_clip[0])
    assert res["fps"] == 20 and res["n_frames"] == timeline.n_frames(len(y), audio.SAMPLE_RATE)
    assert res["samples"] == ["sample_1.bvh", "sample_2.bvh", "sample_3.bvh"]
    assert res["words_source"] == "aligned" and [w["word"] for w in res["words"]] == speech_clip[1].split()
    from cgvu.checkpoint import load

    model_skeleton = load(tiny_model).skeleton
    for name in res["samples"]:
        m = bvh.read(out / name)
        assert m.n_frames == res["n_frames"] and m.frame_time == pytest.approx(0.05)
        assert m.skeleton.signature() == model_skeleton.signature()  # exactly the checkpoint's skeleton
    states = np.load(out / "states.npz")
    assert states["alpha"].shape == (3, 5, res["n_frames"], 5)
    assert np.allclose(states["alpha"].sum(-1), 1, atol=1e-5)


def test_same_seed_gives_byte_identical_files_and_other_seeds_differ(speech_clip, tiny_model, tmp_path):
    generate_to_dir(req(speech_clip, tiny_model, samples=2, seed=7), tmp_path / "a")
    generate_to_dir(req(speech_clip, tiny_model, samples=2, seed=7), tmp_path / "b")
    generate_to_dir(req(speech_clip, tiny_model, samples=2, seed=8), tmp_path / "c")
    for name in ("sample_1.bvh", "sample_2.bvh"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
        assert (tmp_path / "a" / name).read_bytes() != (tmp_path / "c" / name).read_bytes()
    assert (tmp_path / "a" / "sample_1.bvh").read_bytes() != (tmp_path / "a" / "sample_2.bvh").read_bytes()
    assert np.array_equal(np.load(tmp_path / "a" / "states.npz")["alpha"], np.load(tmp_path / "b" / "states.npz")["alpha"])


def test_sample_one_draws_the_same_noise_however_many_samples_are_drawn(speech_clip, tiny_model):
    """Each sample has its own noise stream. Batched float rounding (1e-7) still grows over an
    autoregressive rollout, so only the first frames are compared."""
    p = Pipeline(tiny_model)
    one = p.generate(req(speech_clip, tiny_model, samples=1, seed=3))
    three = p.generate(req(speech_clip, tiny_model, samples=3, seed=3))
    assert np.allclose(one.samples[0].alpha[:, :5], three.samples[0].alpha[:, :5], atol=1e-4)
    assert not np.allclose(three.samples[1].alpha[:, :5], three.samples[0].alpha[:, :5], atol=1e-2)


def test_bvh_positions_match_the_result_positions(speech_clip, tiny_model, tmp_path):
    p = Pipeline(tiny_model)
    r = p.generate(req(speech_clip, tiny_model, samples=1))
    generate_to_dir(req(speech_clip, tiny_model, samples=1), tmp_path / "g")
    pos = motion_positions(bvh.read(tmp_path / "g" / "sample_1.bvh"))
    assert np.abs(pos - r.samples[0].positions).max() < 0.05  # cm, 6 printed decimals of degrees


def test_forcing_a_state_changes_only_the_forced_range_onwards(speech_clip, tiny_model):
    p = Pipeline(tiny_model)
    free = p.generate(req(speech_clip, tiny_model, samples=1, seed=1))
    forced = p.generate(req(speech_clip, tiny_model, samples=1, seed=1, force=[ForceState(1, 3, 1.0, 2.0)]))
    a = forced.samples[0].alpha  # (M, T, K)
    assert np.array_equal(a[1, 20:40], np.eye(5, dtype=np.float32)[[3] * 20])
    # frames before the range are untouched (smoothing reaches one frame back)
    assert np.array_equal(free.samples[0].pose[:19], forced.samples[0].pose[:19])
    assert not np.allclose(free.samples[0].pose[20:40], forced.samples[0].pose[20:40])


def test_parse_force_state_is_one_based_and_strict():
    assert parse_force_state("2:3:1.0-2.5") == ForceState(1, 2, 1.0, 2.5)
    for bad in ("0:1:0-1", "2:3", "a:b:c-d"):
        with pytest.raises(GenerationError):
            parse_force_state(bad)


def test_words_from_a_transcript_and_from_nothing(speech_clip, tiny_model, tmp_path):
    transcript = speech_clip[0].parent.parent / "Transcripts" / "Recording_001.json"
    r = Pipeline(tiny_model).generate(
        GenerationRequest(audio=speech_clip[0], transcript=transcript, checkpoint=tiny_model, samples=1)
    )
    assert r.words_source == "given" and len(r.words) == len(speech_clip[1].split())
    r = Pipeline(tiny_model).generate(GenerationRequest(audio=speech_clip[0], checkpoint=tiny_model, samples=1))
    assert r.words_source == "recognised"


def test_text_that_does_not_match_the_audio_is_estimated_not_fatal(speech_clip, tiny_model):
    r = Pipeline(tiny_model).generate(req(speech_clip, tiny_model, samples=1, text="completely different words about elephants"))
    assert r.words_source in ("estimated", "aligned")
    assert "does not match what is heard" in r.words_note  # the recogniser tells the user
    assert len(r.words) == 5


def test_the_text_check_runs_beside_generation_and_its_note_arrives(speech_clip, tiny_model, monkeypatch):
    r = Pipeline(tiny_model).generate(req(speech_clip, tiny_model, samples=1))
    assert r.words_source == "aligned" and "text_check" in r.timings_s and "does not match" not in r.words_note
    fake = {"wer": 0.9, "heard": "something else entirely", "expected": "the text", "window_s": [0.0, 2.0], "matches": False}
    monkeypatch.setattr("cgvu.pipeline.check_text", lambda y, sr, words, sampled: fake)
    r = Pipeline(tiny_model).generate(req(speech_clip, tiny_model, samples=1))
    assert "does not match what is heard" in r.words_note and "something else entirely" in r.words_note
    r = Pipeline(tiny_model).generate(req(speech_clip, tiny_model, samples=1, check_text=False))
    assert "text_check" not in r.timings_s and "does not match" not in r.words_note

    # a recogniser that cannot load does not stop the generation: the note says the check did not run
    def broken(y, sr, words, sampled):
        raise RuntimeError("ctranslate2 failed in the middle of a decode")  # any failure, not only loading

    monkeypatch.setattr("cgvu.pipeline.check_text", broken)
    r = Pipeline(tiny_model).generate(req(speech_clip, tiny_model, samples=1))
    assert "was not checked against the speech" in r.words_note and len(r.samples) == 1


@pytest.mark.parametrize("fps", [30, 60, 24])
def test_output_frame_rate_resamples_the_20_fps_result(speech_clip, tiny_model, tmp_path, fps):
    """The BVH at 30/60/24 fps lasts as long as the speech; its frames on the 20 fps grid are the
    20 fps result's frames; states stay at 20 fps."""
    base = generate_to_dir(req(speech_clip, tiny_model, samples=2, seed=3, check_text=False), tmp_path / "a")
    res = generate_to_dir(req(speech_clip, tiny_model, samples=2, seed=3, check_text=False, fps=fps), tmp_path / "b")
    n = base["n_frames"]
    assert res["bvh_fps"] == fps and res["bvh_frames"] == round(n * fps / 20) and res["n_frames"] == n
    for name in res["samples"]:
        m20, mf = bvh.read(tmp_path / "a" / name), bvh.read(tmp_path / "b" / name)
        assert mf.n_frames == res["bvh_frames"] and mf.fps == pytest.approx(fps, rel=1e-4)
        p20, pf = motion_positions(m20), motion_positions(mf)
        k20 = np.arange(0, n, {30: 2, 60: 1, 24: 5}[fps])  # 20 fps frames that fall on an output frame
        kf = k20 * fps // 20
        np.testing.assert_allclose(pf[kf], p20[k20], atol=1e-3)  # cm (6-decimal Euler channels)
        # in between, the path is continuous: no output frame jumps further than two 20 fps frames do
        jump20 = np.linalg.norm(np.diff(p20, axis=0), axis=-1).max()
        assert np.linalg.norm(np.diff(pf, axis=0), axis=-1).max() <= jump20 + 1e-6
    assert np.load(tmp_path / "b" / "states.npz")["alpha"].shape[2] == n


def test_output_frame_rate_out_of_range_is_refused(speech_clip, tiny_model, tmp_path):
    with pytest.raises(GenerationError, match="output frame rate"):
        generate_to_dir(req(speech_clip, tiny_model, fps=0), tmp_path / "out")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("case", ["silent", "short", "long", "samples", "temperature", "module", "state"])
def test_bad_input_gives_a_clear_error_and_writes_nothing(case, speech_clip, tiny_model, tmp_path, monkeypatch):
    wav, text = speech_clip
    kw = {}
    if case == "silent":
        audio.write_wav(tmp_path / "silent.wav", np.zeros(16000 * 3, np.float32))
        wav = tmp_path / "silent.wav"
    elif case == "short":
        y = audio.load(speech_clip[0])
        audio.write_wav(tmp_path / "short.wav", y[len(y) // 2 - 4000 : len(y) // 2 + 4000])
        wav = tmp_path / "short.wav"
    elif case == "long":
        monkeypatch.setattr("cgvu.pipeline.MAX_DURATION_S", 2.0)
    elif case == "samples":
        kw["samples"] = 9
    elif case == "temperature":
        kw["temperature"] = 0.0
    elif case == "module":
        kw["force"] = [ForceState(7, 0, 0, 1)]
    elif case == "state":
        kw["force"] = [ForceState(0, 5, 0, 1)]
    expected = {
        "silent": "silent",
        "short": "at least",
        "long": "limit",
        "samples": "1-8",
        "temperature": "temperature",
        "module": "module 8",
        "state": "state 6",
    }[case]
    with pytest.raises(ValueError, match=expected):
        generate_to_dir(GenerationRequest(audio=wav, text=text, checkpoint=tiny_model, **kw), tmp_path / "out")
    assert not (tmp_path / "out").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.partial")]


def test_failure_while_writing_leaves_no_half_written_folder(speech_clip, tiny_model, tmp_path, monkeypatch):
    import cgvu.pipeline

    real = cgvu.pipeline.bvh.write
    calls = {"n": 0}

    def flaky(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError("disk full")
        return real(*a, **k)

    monkeypatch.setattr(cgvu.pipeline.bvh, "write", flaky)
    with pytest.raises(OSError, match="disk full"):
        generate_to_dir(req(speech_clip, tiny_model, samples=2), tmp_path / "out")
    assert list(tmp_path.iterdir()) == []


def test_checkpoint_whose_skeleton_does_not_fit_is_refused(tiny_model, tmp_path, speech_clip):
    import torch

    payload = torch.load(tiny_model, weights_only=True)
    sk = json.loads(payload["skeleton"])
    for key in ("names", "parents", "offsets", "channels", "end_sites"):
        sk[key] = sk[key][:-1]
    payload["skeleton"] = json.dumps(sk)
    torch.save(payload, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="does not fit"):
        generate_to_dir(req(speech_clip, tmp_path / "other.pt"), tmp_path / "out")


def test_smoothing_is_a_normalised_three_tap_average():
    x = np.zeros((1, 5, 2))
    x[0, 2] = 4.0
    s = smooth(x, "every_frame")
    assert np.allclose(s[0, :, 0], [0, 1, 2, 1, 0])
    const = np.ones((7, 3))
    for mode in ("alternate", "every_frame", "none"):
        assert np.allclose(smooth(const, mode), const)  # weights sum to 1: a still pose stays put
    assert np.array_equal(smooth(x, "none"), x)
    with pytest.raises(ValueError, match="smoothing"):
        smooth(x, "gaussian")


def test_smoothing_weight_sets_the_kernel_and_the_paper_weight_is_the_default():
    x = np.zeros((1, 5, 2))
    x[0, 2] = 10.0
    assert np.allclose(smooth(x, "every_frame", 0.14)[0, :, 0], [0, 1.4, 7.2, 1.4, 0])
    rng = np.random.default_rng(0)
    y = rng.normal(size=(3, 11, 4))
    for mode in ("alternate", "every_frame"):
        assert np.array_equal(smooth(y, mode), smooth(y, mode, 0.25))
    assert np.array_equal(smooth(y, "every_frame", 0.0), y)
    with pytest.raises(ValueError, match="weight"):
        smooth(y, "every_frame", 0.4)  # (0.4, 0.2, 0.4): more of the neighbours than of the frame


def test_smoothing_passes_apply_the_kernel_again_a_five_tap_average_for_two():
    x = np.zeros((1, 9, 2))
    x[0, 4] = 16.0
    # (1/4, 1/2, 1/4) twice is (1, 4, 6, 4, 1) / 16
    assert np.allclose(smooth(x, "every_frame", 0.25, passes=2)[0, :, 0], [0, 0, 1, 4, 6, 4, 1, 0, 0])
    y = np.random.default_rng(1).normal(size=(2, 13, 3))
    for mode in ("alternate", "every_frame", "none"):
        assert np.array_equal(smooth(y, mode, 0.2, passes=3), smooth(smooth(smooth(y, mode, 0.2), mode, 0.2), mode, 0.2))
        assert np.array_equal(smooth(y, mode, 0.2, passes=1), smooth(y, mode, 0.2))
    with pytest.raises(ValueError, match="passes"):
        smooth(y, "every_frame", 0.2, passes=0)


def test_a_model_with_recording_mel_norm_reads_its_speech_that_way(tmp_path):
    from cgvu.features import speech_band_mean
    from tests.random_model import random_checkpoint

    ckpt = random_checkpoint(tmp_path / "m.pt", mel_norm="recording")
    p = Pipeline(ckpt)
    assert p.model.config.model.mel_norm == "recording"
    rng = np.random.default_rng(0)
    y = (0.1 * rng.normal(size=audio.SAMPLE_RATE * 2) * np.sin(np.linspace(0, 12, audio.SAMPLE_RATE * 2)) ** 2).astype(np.float32)
    n = timeline.n_frames(len(y), audio.SAMPLE_RATE)
    mel, _ = p.speech_features(y, [], n)
    raw = audio.log_mel(y, audio.SAMPLE_RATE)[:n]
    assert np.allclose(mel[:n], p.model.norm.speech_mel(raw, "recording"))
    assert not np.allclose(mel[:n], p.model.norm.mel(raw), atol=0.1)
    got = speech_band_mean(mel[:n] * p.model.norm.mel_std + p.model.norm.mel_mean)
    assert np.allclose(got, p.model.norm.mel_speech_mean, atol=1e-4)


def test_the_model_file_sets_the_default_sampling_temperature(speech_clip, tmp_path):
    from tests.random_model import random_checkpoint

    paper = random_checkpoint(tmp_path / "paper.pt")
    other = random_checkpoint(tmp_path / "other.pt", sample_temperature=0.75)
    p = Pipeline(other)
    assert p.model.config.sampling_temperature == 0.75 and Pipeline(paper).model.config.sampling_temperature == 0.5
    r = p.generate(req(speech_clip, other, samples=1))
    assert r.temperature == 0.75
    same = p.generate(req(speech_clip, other, samples=1, temperature=0.75))
    assert np.array_equal(r.samples[0].pose, same.samples[0].pose)
    assert Pipeline(paper).generate(req(speech_clip, paper, samples=1)).temperature == 0.5
    assert p.generate(req(speech_clip, other, samples=1, temperature=2.0)).temperature == 2.0  # asked for: wins


def test_a_model_file_with_noise_blend_fades_its_draws_in_reproducibly(speech_clip, tmp_path):
    """model.noise_blend in a model file reaches the sampling: the same seed gives the same bits,
    the first held draw (nothing to fade from) gives the poses of the file without the blend, and
    the frames after the first switch differ from them (smoothing off: frames stay apart)."""
    from tests.random_model import random_checkpoint

    kw = dict(noise_hold=6, smoothing="none", temperature_mode="categorical")
    plain = random_checkpoint(tmp_path / "plain.pt", **kw)
    blend = random_checkpoint(tmp_path / "blend.pt", noise_blend=4, **kw)
    a = Pipeline(blend).generate(req(speech_clip, blend, samples=2, seed=3))
    b = Pipeline(blend).generate(req(speech_clip, blend, samples=2, seed=3))
    c = Pipeline(plain).generate(req(speech_clip, plain, samples=2, seed=3))
    for sa, sb, sc in zip(a.samples, b.samples, c.samples):
        assert np.array_equal(sa.pose, sb.pose) and np.array_equal(sa.alpha, sb.alpha)
        assert np.array_equal(sa.pose[:6], sc.pose[:6])
        assert not np.allclose(sa.alpha[:, 6:10], sc.alpha[:, 6:10])
    # a blend longer than the hold is cut to it: with a fresh draw every frame, nothing fades
    fresh = {**kw, "noise_hold": 1}
    cut = random_checkpoint(tmp_path / "cut.pt", noise_blend=5, **fresh)
    none = random_checkpoint(tmp_path / "none.pt", **fresh)
    got = [Pipeline(m).generate(req(speech_clip, m, samples=1, seed=3)).samples[0].pose for m in (cut, none)]
    assert np.array_equal(*got)


def test_a_model_file_s_state_spread_reaches_the_sampling(speech_clip, tmp_path):
    """model.state_spread in a model file: 0 gives every sample of a speech the same motion (the
    mean states), 1 the file without the field, 2 samples further apart than 1."""
    from tests.random_model import random_checkpoint

    kw = dict(noise_hold=4, temperature_mode="categorical")
    apart = []
    for spread in (0.0, 1.0, 2.0):
        m = random_checkpoint(tmp_path / f"s{spread}.pt", state_spread=spread, **kw)
        poses = [s.pose for s in Pipeline(m).generate(req(speech_clip, m, samples=3, seed=3)).samples]
        apart.append(np.mean([np.abs(poses[i] - poses[j]).mean() for i, j in ((0, 1), (0, 2), (1, 2))]))
        if spread == 1.0:
            plain = random_checkpoint(tmp_path / "plain.pt", **kw)
            same = Pipeline(plain).generate(req(speech_clip, plain, samples=3, seed=3)).samples
            assert all(np.array_equal(p, s.pose) for p, s in zip(poses, same))
    assert apart[0] < 1e-6 < apart[1] < apart[2]


def test_eq11_smooths_frames_2_4_6_only():
    """The paper's eq. 11 at fixed spacing: frames t = 2, 4, 6, ... (1-based) are replaced by the
    average of their raw neighbours; frames 1, 3, 5, ... keep the network's output."""
    rng = np.random.default_rng(0)
    for T in (9, 10):  # odd: the last frame is kept; even: the last frame is smoothed with itself
        x = rng.normal(size=(2, T, 3))
        s = smooth(x, "alternate")
        assert np.array_equal(s[:, 0::2], x[:, 0::2])
        pad = np.concatenate([x, x[:, -1:]], axis=1)  # the frame after the last repeats it
        for t0 in range(1, T, 2):
            assert np.allclose(s[:, t0], 0.25 * pad[:, t0 - 1] + 0.5 * pad[:, t0] + 0.25 * pad[:, t0 + 1])
        assert np.array_equal(smooth(x), s)  # the paper's reading is the default


def test_cli_generate(speech_clip, tiny_model, tmp_path, capsys):
    from cgvu.cli import main

    wav, text = speech_clip
    code = main(
        [
            "generate",
            str(wav),
            "--text",
            text,
            "--checkpoint",
            str(tiny_model),
            "--samples",
            "2",
            "--seed",
            "5",
            "--force-state",
            "1:2:0.5-1.5",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    assert code == 0 and (tmp_path / "o" / "sample_2.bvh").is_file()
    assert main(["generate", str(tmp_path / "missing.wav"), "--checkpoint", str(tiny_model), "--out", str(tmp_path / "p")]) == 2
    assert "not found" in capsys.readouterr().err


@pytest.mark.parametrize("samples", [2.7, True, "3"])
def test_a_fractional_or_non_numeric_sample_count_is_refused(speech_clip, tiny_model, samples):
    with pytest.raises(GenerationError, match="number of samples must be a whole number 1-8"):
        Pipeline(tiny_model).generate(req(speech_clip, tiny_model, samples=samples))


def test_a_bad_forced_state_is_refused_before_the_words_are_found(speech_clip, tiny_model, monkeypatch):
    def no_words(*a, **k):
        raise AssertionError("the words were looked for before the forced state was checked")

    p = Pipeline(tiny_model)
    monkeypatch.setattr(p, "_words", no_words)
    for force, message in (([ForceState(7, 0, 0, 1)], "module 8"), ([ForceState(0, 0, 99.0, 100.0)], "after the speech ends")):
        with pytest.raises(GenerationError, match=message):
            p.generate(req(speech_clip, tiny_model, samples=1, force=force))


def test_the_model_cache_holds_only_the_most_recently_used(tiny_model, tmp_path):
    from cgvu import pipeline

    copies = []
    for k in range(pipeline.MAX_CACHED_MODELS + 2):
        copies.append(tmp_path / f"m{k}.pt")
        copies[-1].write_bytes(tiny_model.read_bytes())
    first = pipeline.load_model(copies[0])
    for c in copies[1:]:
        pipeline.load_model(c)
    cached = [k[0] for k in pipeline._MODELS]
    assert len(cached) <= pipeline.MAX_CACHED_MODELS and cached[-1] == str(copies[-1].resolve())
    assert str(copies[0].resolve()) not in cached  # the least recently used went first
    assert pipeline.load_model(copies[0]) is not first  # loaded again when asked for again
    assert [k[0] for k in pipeline._MODELS][-1] == str(copies[0].resolve())
