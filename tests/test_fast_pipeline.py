"""The whole pipeline on a tiny random model and sine-wave speech (the fast tier: no data folder, no
training): determinism bit for bit, a golden slice of poses and alpha, arrays and files giving the
same result, timed words given as a list, and the written outputs read back."""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from cgvu import bvh, timeline
from cgvu.outputs import write_outputs
from cgvu.pipeline import GenerationError, GenerationRequest, Pipeline
from cgvu.speech import audio
from cgvu.speech.words import Word
from tests.random_model import random_checkpoint, sine_speech

# sample 1's raw pose (frames 0, 10, 59; first 6 dims) and sample 2's alpha (modules 1 and 5,
# frame 30) for seed 3, two samples, 3 s of sine_speech(): recorded from this code; a change in the
# rollout, the noise streams, the features or the smoothing shows up here
GOLDEN_POSE = np.array(
    [
        [0.046764, -0.052288, 0.120866, 0.175571, 0.240129, 0.139433],
        [0.252577, 0.049226, 0.036805, 0.104016, 0.210707, 0.239798],
        [0.189618, 0.079309, 0.007996, -0.015401, 0.169786, 0.196658],
    ]
)
GOLDEN_ALPHA = np.array(
    [[3.315e-03, 1.4327e-02, 6.68945e-01, 1.85623e-01, 1.27791e-01], [1.6336e-02, 1.4e-05, 9.5e-05, 1.365e-03, 9.8219e-01]]
)


@pytest.fixture(scope="module")
def pipe(tmp_path_factory):
    return Pipeline(random_checkpoint(tmp_path_factory.mktemp("random") / "model.pt"))


@pytest.fixture(scope="module")
def speech():
    return sine_speech(3.0)


def request(y, **kw):
    kw.setdefault("transcript", [])
    return GenerationRequest(audio=y, sample_rate=audio.SAMPLE_RATE, samples=kw.pop("samples", 2), seed=kw.pop("seed", 3), **kw)


def test_shapes_and_golden_slice(pipe, speech):
    r = pipe.generate(request(speech))
    T = timeline.n_frames(len(speech), audio.SAMPLE_RATE)
    assert r.n_frames == T == 60 and r.fps == timeline.FPS and r.words_source == "given"
    mc = pipe.model.config.model
    for s in r.samples:
        assert s.pose.shape == (T, mc.pose_dim) and s.alpha.shape == (mc.n_modules, T, mc.n_states)
        assert s.positions.shape == (T, 4, 3) and s.motion.n_frames == T
        np.testing.assert_allclose(s.alpha.sum(-1), 1.0, atol=1e-5)
    np.testing.assert_allclose(r.samples[0].pose[[0, 10, 59], :6], GOLDEN_POSE, atol=1e-5)
    np.testing.assert_allclose(r.samples[1].alpha[[0, 4], 30], GOLDEN_ALPHA, atol=1e-5)
    assert r.audio_path is None and r.speech is not None


def test_same_seed_same_bits_other_seed_other_motion(pipe, speech):
    a, b = pipe.generate(request(speech)), pipe.generate(request(speech))
    c = pipe.generate(request(speech, seed=4))
    for sa, sb in zip(a.samples, b.samples):
        assert np.array_equal(sa.pose, sb.pose) and np.array_equal(sa.alpha, sb.alpha)
    assert not np.allclose(a.samples[0].pose, c.samples[0].pose)
    assert not np.allclose(a.samples[0].pose, a.samples[1].pose)  # samples differ from each other


def test_array_and_file_give_the_same_result(pipe, speech, tmp_path):
    wav = audio.write_wav(tmp_path / "speech.wav", speech)
    from_file = pipe.generate(GenerationRequest(audio=wav, transcript=[], samples=2, seed=3))
    y = audio.load(wav)  # the file's samples, as the pipeline reads them
    from_array = pipe.generate(request(y))
    for a, b in zip(from_file.samples, from_array.samples):
        assert np.array_equal(a.pose, b.pose) and np.array_equal(a.alpha, b.alpha)
    assert from_file.audio_path == wav and from_array.audio_path is None
    # the same speech at 48 kHz stereo, as an array: resampled and mixed like a file would be
    y48 = audio.resample(y, audio.SAMPLE_RATE, 48000)
    r48 = pipe.generate(GenerationRequest(audio=np.stack([y48, y48], 1), sample_rate=48000, transcript=[], samples=1))
    assert r48.n_frames == from_array.n_frames and r48.audio.channels == 2


def test_array_input_errors_are_readable(pipe, speech):
    with pytest.raises(GenerationError, match="sample_rate"):
        pipe.generate(GenerationRequest(audio=speech, transcript=[]))
    with pytest.raises(audio.AudioError, match="NaN"):
        pipe.generate(request(np.full(48000, np.nan, np.float32)))
    with pytest.raises(audio.AudioError, match="silent"):
        pipe.generate(request(np.zeros(48000, np.float32)))


def test_a_rewritten_model_file_replaces_its_cached_copy(tmp_path):
    """load_model caches per file and modification time; a file written again (a training run
    rewrites model.pt every epoch) is loaded anew and its older copy dropped, not kept forever."""
    from cgvu import pipeline

    path = random_checkpoint(tmp_path / "model.pt")
    first = pipeline.load_model(path)
    assert pipeline.load_model(path) is first
    random_checkpoint(path, seed=1)
    os.utime(path, ns=(path.stat().st_atime_ns, path.stat().st_mtime_ns + 10**9))
    second = pipeline.load_model(path)
    assert second is not first
    assert [k for k in pipeline._MODELS if k[0] == str(path.resolve())] == [(str(path.resolve()), path.stat().st_mtime_ns)]


def test_a_seed_outside_the_apps_range_is_refused_before_any_work(pipe, speech):
    """Seeds are whole numbers 0 .. 2**31 - 1 everywhere (the app's range): a huge one overflowed
    torch's generator only after the features were computed, a negative one was accepted."""
    for bad in (-1, 2**31, 2**70, 1.5, True):
        with pytest.raises(GenerationError, match="seed must be a whole number from 0 to 2147483647"):
            pipe.generate(request(speech, seed=bad, samples=1))
    assert pipe.generate(request(speech, seed=2**31 - 1, samples=1)).seed == 2**31 - 1


def test_timed_words_as_a_list(pipe, speech):
    words = [Word("hello", 0.2, 0.6), Word("there", 0.8, 1.4)]
    r = pipe.generate(request(speech, transcript=words, samples=1))
    assert r.words_source == "given" and [w.word for w in r.words] == ["hello", "there"]
    plain = pipe.generate(request(speech, samples=1))
    assert not np.array_equal(r.samples[0].pose, plain.samples[0].pose)  # the words reach the model
    with pytest.raises(ValueError, match="past the end"):
        pipe.generate(request(speech, transcript=[Word("late", 2.0, 9.0)]))


def test_a_phrase_feature_model_reads_which_phrase_each_word_is_in(speech, tmp_path):
    """model.phrase_features: the same words, grouped into one phrase or two by a longer pause
    between them, give other motion (the phrase vectors reach the model) from the first frame on."""
    pipe = Pipeline(random_checkpoint(tmp_path / "phrases.pt", phrase_features="true"))
    assert pipe.model.generator.fc_in.in_features == 20 * 27 + 20 * 64 + 10 * pipe.model.config.model.pose_dim
    one = [Word("hello", 0.2, 0.6), Word("there", 0.9, 1.4)]  # 0.3 s apart: one phrase
    two = [Word("hello", 0.2, 0.6), Word("there", 1.1, 1.4)]  # 0.5 s apart: two
    a = pipe.generate(request(speech, transcript=one, samples=1)).samples[0].pose
    b = pipe.generate(request(speech, transcript=two, samples=1)).samples[0].pose
    assert not np.array_equal(a[:2], b[:2])  # frame 0 looks 1 s ahead: "hello"'s phrase vector differs
    again = pipe.generate(request(speech, transcript=one, samples=1)).samples[0].pose
    assert np.array_equal(a, again)


def test_outputs_written_and_read_back(pipe, speech, tmp_path):
    r = pipe.generate(request(speech, fps=30))
    summary = write_outputs(r, tmp_path / "out")
    out = tmp_path / "out"
    assert summary["samples"] == ["sample_1.bvh", "sample_2.bvh"] and summary["bvh_fps"] == 30
    m = bvh.read(out / "sample_1.bvh")
    assert m.n_frames == round(60 * 30 / 20) == r.samples[0].motion.n_frames and abs(m.frame_time - 1 / 30) < 1e-6
    np.testing.assert_allclose(m.values, r.samples[0].motion.values, atol=1e-6)
    st = np.load(out / "states.npz")
    assert st["alpha"].shape == (2, 5, 60, 5) and int(st["fps"]) == 20
    assert json.loads((out / "result.json").read_text())["n_frames"] == 60


def test_outputs_replace_only_a_previous_result(pipe, speech, tmp_path, monkeypatch):
    """A result replaces a previous result in --out, and nothing else: a folder holding a file cgvu
    did not write, a result.json of another tool, or the current folder is refused, untouched."""
    r = pipe.generate(request(speech, samples=1))
    out = tmp_path / "out"
    write_outputs(r, out)
    (out / "sample_2.bvh").write_text("a previous result's second sample")
    write_outputs(r, out)  # a previous result: replaced whole
    assert sorted(p.name for p in out.iterdir()) == ["result.json", "sample_1.bvh", "states.npz"]
    (out / "thesis.tex").write_text("my work")
    with pytest.raises(FileExistsError, match="thesis.tex"):
        write_outputs(r, out)
    assert (out / "thesis.tex").read_text() == "my work"
    other = tmp_path / "other"
    other.mkdir()
    (other / "result.json").write_text('{"accuracy": 0.9}')
    with pytest.raises(FileExistsError, match="result.json is not cgvu's"):
        write_outputs(r, other)
    assert (other / "result.json").read_text() == '{"accuracy": 0.9}'
    monkeypatch.chdir(out)
    with pytest.raises(FileExistsError, match="current folder"):
        write_outputs(r, ".")
    with pytest.raises(FileExistsError, match="current folder"):
        write_outputs(r, "..")
    assert (out / "thesis.tex").is_file() and (tmp_path / "other").is_dir()


def test_the_output_writers_are_imported_from_cgvu_outputs_only():
    """write_outputs, render_outputs and generate_to_dir come from cgvu.outputs (the package and its
    write module give the same functions); cgvu.pipeline, which writes nothing, does not carry them
    (an alias there made the two modules import each other)."""
    from cgvu import outputs, pipeline
    from cgvu.outputs import write

    for name in ("write_outputs", "render_outputs", "generate_to_dir"):
        assert getattr(outputs, name) is getattr(write, name)
        with pytest.raises(AttributeError):
            getattr(pipeline, name)


def test_requests_at_once_give_what_each_gives_alone(pipe):
    """Generation in several threads at once (the app runs 3 requests together) gives the poses each
    request gives alone, bit for bit: every torch step of the pipeline runs on one thread, so one
    request's one_torch_thread never changes another's arithmetic half-way (it did for the word
    model: cgvu.eval.load found 2 of 4 app answers off by up to 4e-5)."""
    import threading

    text = "so when we talk about the future of this city we have to think about everyone who lives here"
    words = [Word(w, 0.1 + 0.2 * i, 0.28 + 0.2 * i) for i, w in enumerate(text.split())]
    y = sine_speech(4.0)
    alone = {s: np.stack([x.pose for x in pipe.generate(request(y, transcript=words, seed=s)).samples]) for s in range(6)}
    for _ in range(2):
        got, errors = {}, []

        def run(seed):
            try:
                got[seed] = np.stack([x.pose for x in pipe.generate(request(y, transcript=words, seed=seed)).samples])
            except Exception as e:  # noqa: BLE001 - reported below
                errors.append(e)

        threads = [threading.Thread(target=run, args=(s,)) for s in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors, errors
        assert [s for s in alone if not np.array_equal(alone[s], got[s])] == []


_GENERATE_HASH = """
import hashlib, sys
import numpy as np
from cgvu.pipeline import GenerationRequest, Pipeline
from cgvu.speech import audio
from cgvu.speech.words import Word
from tests.random_model import sine_speech
text = "the same seed gives the same gesture on every machine"
words = [Word(w, 0.3 + 0.5 * i, 0.7 + 0.5 * i) for i, w in enumerate(text.split())]
r = Pipeline(sys.argv[1]).generate(
    GenerationRequest(audio=sine_speech(60.0), sample_rate=audio.SAMPLE_RATE, transcript=words, samples=2, seed=5)
)
h = hashlib.sha256()
for s in r.samples:
    h.update(s.pose.tobytes()); h.update(s.alpha.tobytes()); h.update(np.asarray(s.motion.values).tobytes())
print(h.hexdigest())
"""


@pytest.mark.parametrize("reads_past", [True, False])
def test_the_same_seed_gives_the_same_bits_for_every_thread_count(tmp_path, reads_past):
    # found by the evaluation: a minute of speech gave other gestures under OMP_NUM_THREADS=1 and 2
    # (the log-mel's BLAS product split its sums over the threads). A model that does not read its
    # past samples every frame at once (bigger products), one that does frame by frame
    from tests.thread_counts import output_with_threads

    ckpt = random_checkpoint(tmp_path / "model.pt", hidden=64, reads_past=reads_past)
    hashes = {n: output_with_threads(_GENERATE_HASH, n, str(ckpt)) for n in (1, 2)}
    assert hashes[1] == hashes[2], hashes


def test_a_file_added_while_writing_is_kept_and_so_is_the_new_result(pipe, speech, tmp_path, monkeypatch):
    """--out is checked again when the result is finished: a file the user put there meanwhile stays
    (it was deleted with the previous result before), and the new result waits beside it."""
    from cgvu.outputs import write

    r = pipe.generate(request(speech, samples=1))
    out = tmp_path / "out"
    write_outputs(r, out)
    real = write.bvh.write

    def and_the_user_saves_a_file(motion, path, **kw):
        (out / "notes.txt").write_text("mine")
        return real(motion, path, **kw)

    monkeypatch.setattr(write.bvh, "write", and_the_user_saves_a_file)
    with pytest.raises(FileExistsError, match=r"notes.txt.*the new result is in .*out\.new-"):
        write_outputs(r, out)
    assert (out / "notes.txt").read_text() == "mine" and (out / "sample_1.bvh").is_file()
    (kept,) = tmp_path.glob("out.new-*")
    assert (kept / "sample_1.bvh").is_file() and (kept / "result.json").is_file()


def test_a_crash_while_replacing_a_result_keeps_the_previous_one(pipe, speech, tmp_path, monkeypatch):
    from cgvu.outputs import write

    r = pipe.generate(request(speech, samples=1))
    out = tmp_path / "out"
    write_outputs(r, out)
    before = (out / "sample_1.bvh").read_bytes()
    real, calls = write.os.replace, []

    def crash_on_moving_the_new_one_in(src, dst):
        calls.append((Path(src).name, Path(dst).name))
        if Path(src).name.startswith(".out.partial"):
            raise OSError("power cut")
        return real(src, dst)

    monkeypatch.setattr(write.os, "replace", crash_on_moving_the_new_one_in)
    with pytest.raises(OSError, match="power cut"):
        write_outputs(r, out)
    assert (out / "sample_1.bvh").read_bytes() == before  # the previous result, put back
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # nothing half-written left beside it
    assert any(dst.startswith(".out.old-") for _, dst in calls)  # the previous result was moved aside, not deleted


def test_a_generation_result_is_not_changed_by_its_writers(pipe, speech, tmp_path):
    import dataclasses

    r = pipe.generate(request(speech, samples=1))
    before = dict(r.timings_s)
    summary = write_outputs(r, tmp_path / "out")
    assert dict(r.timings_s) == before and "export" in summary["timings_s"] and "export" not in before
    with pytest.raises(TypeError):
        r.timings_s["export"] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.seed = 3
