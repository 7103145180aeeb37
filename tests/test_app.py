"""The app's handlers and helpers, without a browser: generation, steering, bad input, paths under the
data root, zip extraction, the training job (finish, stop, crash, one at a time), model cards."""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cgvu import timeline
from cgvu.config import PRESETS, preset

# Module-level app: never let it scan the repository's runs/ or data/ during tests.
os.environ.setdefault("CGVU_MODELS_DIR", tempfile.mkdtemp(prefix="cgvu-test-models-"))
os.environ.setdefault("CGVU_DATA_ROOT", tempfile.mkdtemp(prefix="cgvu-test-data-"))

import gradio as gr  # noqa: E402

import app as app_module  # noqa: E402
from cgvu import bvh, checkpoint, paths  # noqa: E402
from cgvu.app import inputs, jobs, registry, safety, workdir  # noqa: E402
from cgvu.app.settings import AppError, AppSettings, limit_malloc_arenas  # noqa: E402
from cgvu.speech import audio  # noqa: E402

EXAMPLE = paths.ASSETS / "examples" / "stop_here.wav"
EXAMPLE_TEXT = (paths.ASSETS / "examples" / "stop_here.txt").read_text().strip() if EXAMPLE.is_file() else ""
TINY_TRAIN = dict(
    epochs=2,
    batch_size=8,
    lr_g=5e-4,
    lr_d=1e-4,
    seed=0,
    activation="sine",
    use_states=True,
    residual=True,
    use_gan=True,
    hidden=32,
    steps_per_epoch=3,
    rollout=10,
    run_name="tiny",
)


def drain(gen) -> list:
    return list(gen)


@pytest.fixture(scope="module")
def env(tmp_path_factory, tiny_model, tiny_corpus):
    """Settings on temp folders: the tiny model as the default, the tiny corpus under the data root."""
    base = tmp_path_factory.mktemp("app")
    data = base / "data"
    shutil.copytree(tiny_corpus, data / "tiny", ignore=shutil.ignore_patterns(".cgvu_cache"))
    settings = AppSettings.from_env(checkpoint=tiny_model, models_dir=base / "models", data_root=data, work_dir=base / "work")
    return app_module.CgvuApp(settings)


@pytest.fixture
def gen_args(speech_clip):
    wav, text = speech_clip
    return dict(audio=str(wav), text=text, transcript=None, model=registry.DEFAULT_LABEL, seed=3, samples=2, temperature=0.5)


def outputs(yielded) -> dict:
    names = ["bvh", "zip", "summary", "words", "note", "timings", "sbs", "wrists"]
    d = dict(zip(names, yielded[:8]))
    d["videos"], d["heatmaps"], d["rows"] = yielded[8:16], yielded[16:24], yielded[24:32]
    d["glb"], d["viewers"] = yielded[32], yielded[33:41]
    return d


# ---------------------------------------------------------------------------------------------- generation
def test_generate_yields_bvh_first_then_every_render(env, gen_args, speech_clip):
    ys = drain(env.generate(**gen_args, render=True))
    first, last = outputs(ys[0]), outputs(ys[-1])
    assert len(ys) == 3  # BVH and words; the videos (one rendering pass); the heatmaps, wrists and zip
    assert first["zip"] is None and list(first["videos"]) == [None] * 8 and list(first["heatmaps"]) == [None] * 8
    middle = outputs(ys[1])  # the videos come first: they are what the user waits for
    assert all(middle["videos"][:2]) and list(middle["videos"][2:]) == [None] * 6 and Path(middle["sbs"]["value"]).is_file()
    assert list(middle["heatmaps"]) == [None] * 8 and middle["zip"] is None
    assert middle["summary"] == first["summary"]  # result.json is final only with the last yield
    assert [r["visible"] for r in first["rows"]] == [True, True] + [False] * 6
    # the 3D viewers come with the first answer, each playing its sample's GLB; the others stay hidden
    assert [Path(p).name for p in first["glb"]] == ["sample_1.glb", "sample_2.glb"]
    assert [v["value"] for v in first["viewers"][:2]] == first["glb"] and all(v["visible"] is True for v in first["viewers"][:2])
    assert all(v["value"] is None and v["visible"] == "hidden" for v in first["viewers"][2:])
    assert all(Path(p).is_file() and Path(p).is_relative_to(env.settings.work_dir) for p in first["glb"])
    assert "glb" in first["summary"]["timings_s"] and first["summary"]["glb"] == ["sample_1.glb", "sample_2.glb"]
    n = timeline.n_frames(len(audio.load(speech_clip[0])), audio.SAMPLE_RATE)
    assert [Path(p).name for p in last["bvh"]] == ["sample_1.bvh", "sample_2.bvh"]
    for p in last["bvh"]:
        assert bvh.read(p).n_frames == n
    for k in range(2):
        assert Path(last["videos"][k]).stat().st_size > 1000
        assert Path(last["heatmaps"][k]).stat().st_size > 1000
    assert Path(last["sbs"]["value"]).is_file() and Path(last["wrists"]["value"]).is_file()
    s = last["summary"]
    assert s["words_source"] == "aligned" and s["seed"] == 3 and s["n_samples"] == 2
    assert [w[0] for w in last["words"]] == speech_clip[1].split()
    assert {"first_result", "first_video", "render", "total"} <= set(s["timings_s"])
    stages = [row[0] for row in last["timings"]]
    assert "word timings" in stages and "rendering" in stages
    with zipfile.ZipFile(last["zip"]) as z:
        names = set(z.namelist())
    assert {
        "sample_1.bvh",
        "sample_2.bvh",
        "sample_1.glb",
        "sample_2.glb",
        "sample_1.mp4",
        "side_by_side.mp4",
        "wrists.png",
        "states.npz",
        "result.json",
        "states_sample_1.png",
    } <= names
    folder = Path(last["bvh"][0]).parent
    assert folder.is_relative_to(env.settings.work_dir)  # only the app's own files are returned
    assert json.loads((folder / "result.json").read_text())["renders"]["videos"] == ["sample_1.mp4", "sample_2.mp4"]


def test_generate_without_render_is_deterministic_per_seed(env, gen_args):
    a = outputs(drain(env.generate(**gen_args, render=False))[-1])
    b = outputs(drain(env.generate(**gen_args, render=False))[-1])
    c = outputs(drain(env.generate(**{**gen_args, "seed": 4}, render=False))[-1])
    assert Path(a["bvh"][0]).parent != Path(b["bvh"][0]).parent  # a fresh folder per request
    assert Path(a["bvh"][0]).read_bytes() == Path(b["bvh"][0]).read_bytes()
    assert Path(a["bvh"][0]).read_bytes() != Path(c["bvh"][0]).read_bytes()
    assert a["rows"][0]["visible"] is False and a["wrists"]["visible"] is False


def test_words_from_a_transcript_and_from_nothing(env, gen_args, tiny_corpus):
    tr = tiny_corpus / "Transcripts" / "Recording_001.json"
    given = outputs(drain(env.generate(**{**gen_args, "text": "", "transcript": str(tr)}, render=False))[-1])
    assert given["summary"]["words_source"] == "given" and "Recording_001.json" in given["note"]
    heard = outputs(drain(env.generate(**{**gen_args, "text": None}, render=False))[-1])
    assert heard["summary"]["words_source"] == "recognised"


def test_text_that_does_not_match_the_speech_is_estimated_with_a_note(env, gen_args):
    out = outputs(drain(env.generate(**{**gen_args, "text": "the weather will be sunny tomorrow afternoon"}, render=False))[-1])
    assert out["summary"]["words_source"] == "estimated" and "alignment failed" in out["note"]
    assert [w[0] for w in out["words"]][:2] == ["the", "weather"]


def test_a_textgrid_transcript_gives_given_words(env, gen_args, tiny_corpus, tmp_path):
    from cgvu.speech import words

    ws = words.read_genea_json(tiny_corpus / "Transcripts" / "Recording_001.json")
    tg = words.write_textgrid(tmp_path / "words.TextGrid", ws, duration_s=5.5)
    out = outputs(drain(env.generate(**{**gen_args, "text": "", "transcript": str(tg)}, render=False))[-1])
    assert out["summary"]["words_source"] == "given" and [w[0] for w in out["words"]] == [w.word for w in ws]


def test_without_any_model_generation_says_so(tmp_path, gen_args, monkeypatch):
    monkeypatch.setattr(paths, "PAPER_CHECKPOINT", tmp_path / "no_paper.pt")
    none = app_module.CgvuApp(
        AppSettings.from_env(
            checkpoint=tmp_path / "missing.pt", models_dir=tmp_path / "m", data_root=tmp_path / "d", work_dir=tmp_path / "w"
        )
    )
    assert none.model_labels() == []
    with pytest.raises(gr.Error, match="no model is available"):
        drain(none.generate(**{**gen_args, "model": None}, render=False))
    assert none.card(None)[0].startswith("*no model is available")


def test_warm_up_loads_what_the_first_request_needs(env):
    # in a fresh process (this one has loaded everything already): after warm_up the model, the word
    # model, the aligner and the renderer are loaded, and a request finds them cached
    import subprocess
    import sys

    code = f"""
import sys
from pathlib import Path
from cgvu.app.settings import warm_up
ckpt = Path({str(env.settings.checkpoint)!r})
seconds = warm_up(ckpt)
from cgvu import pipeline
from cgvu.speech import align, text
print(seconds, ckpt.resolve().as_posix() in [k[0] for k in pipeline._MODELS], text._load.cache_info().currsize,
      align._aligner.cache_info().currsize, "vtkmodules" in sys.modules)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    seconds, model, words, aligner, renderer = out.stdout.split()
    assert float(seconds) > 0 and model == "True" and int(words) == 1 and int(aligner) == 1 and renderer == "True"


def test_malloc_arenas_can_be_capped():
    import platform

    assert limit_malloc_arenas(2) is (platform.libc_ver()[0] == "glibc")


def test_new_seed_is_a_valid_seed(env):
    seeds = {env.new_seed() for _ in range(5)}
    assert len(seeds) > 1 and all(0 <= s < 2**31 for s in seeds)


@pytest.fixture
def bad_files(tmp_path):
    silent = tmp_path / "silent.wav"
    audio.write_wav(silent, np.zeros(3 * audio.SAMPLE_RATE, np.float32))
    junk = tmp_path / "junk.wav"
    junk.write_text("this is not audio")
    short = tmp_path / "short.wav"
    audio.write_wav(short, 0.3 * np.sin(np.arange(4000) / 5.0).astype(np.float32))
    bad_json = tmp_path / "bad.json"
    bad_json.write_text("{not json")
    txt = tmp_path / "words.txt"
    txt.write_text("hello")
    return {"silent": silent, "junk": junk, "short": short, "bad_json": bad_json, "txt": txt}


@pytest.mark.parametrize(
    "change, message",
    [
        ({"audio": None}, "no speech given"),
        ({"audio": "silent"}, "silent"),
        ({"audio": "junk"}, "cannot decode"),
        ({"audio": "short"}, "at least"),
        ({"text": "je suis très content de vous voir aujourd'hui"}, "French"),
        ({"text": "Ich habe heute keine Zeit für dich, mein Freund"}, "German"),
        ({"text": "我今天很高兴见到你"}, "not in English"),
        ({"text": "Привет, как у тебя дела"}, "not in English"),
        ({"transcript": "bad_json"}, "not both"),
        ({"text": "", "transcript": "bad_json"}, "bad.json"),
        ({"text": "", "transcript": "txt"}, "TextGrid"),
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"seed": None}, "seed"),
        ({"samples": 0}, "1-8"),
        ({"samples": 9}, "1-8"),
        ({"temperature": 50}, "temperature"),
        ({"model": "no such model"}, "unknown model"),
    ],
)
def test_bad_input_is_a_readable_error(env, gen_args, bad_files, change, message):
    args = {**gen_args, **{k: str(bad_files[v]) if v in bad_files else v for k, v in change.items()}}
    with pytest.raises(gr.Error, match=message):
        drain(env.generate(**args, render=False))


def test_too_long_speech_is_refused_and_the_app_stays_usable(env, gen_args):
    strict = app_module.CgvuApp(AppSettings.from_env(**{**env.settings.__dict__, "max_speech_s": 3.0}))
    with pytest.raises(gr.Error, match="at most 3 s"):
        drain(strict.generate(**gen_args, render=False))
    assert outputs(drain(env.generate(**gen_args, render=False))[-1])["bvh"]


def test_the_speech_limit_holds_when_the_header_tells_no_duration(env, gen_args, monkeypatch):
    """Speech whose duration the header does not tell (m4a: libsndfile cannot read it) is held to
    the app's limit once decoded, not only to the library's 600 s."""
    strict = app_module.CgvuApp(AppSettings.from_env(**{**env.settings.__dict__, "max_speech_s": 3.0}))
    monkeypatch.setattr(inputs, "speech_duration_s", lambda path: None)
    with pytest.raises(gr.Error, match="the limit is 3 s"):
        drain(strict.generate(**gen_args, render=False))


def test_generation_requests_in_parallel_threads_do_not_mix(env, speech_clip):
    results = {}

    def one(seed):
        results[seed] = outputs(
            drain(env.generate(str(speech_clip[0]), speech_clip[1], None, registry.DEFAULT_LABEL, seed, 1, 0.5, render=False))[-1]
        )

    threads = [threading.Thread(target=one, args=(s,)) for s in (11, 12, 13)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    folders = {Path(r["bvh"][0]).parent for r in results.values()}
    assert len(folders) == 3
    assert {r["summary"]["seed"] for r in results.values()} == {11, 12, 13}
    assert len({Path(r["bvh"][0]).read_bytes() for r in results.values()}) == 3


# ---------------------------------------------------------------------------------------------- steering
def test_steering_changes_the_forced_sample_from_the_forced_time(env, gen_args):
    video, h0, h1, forced_bvh, note = env.steer(
        gen_args["audio"], gen_args["text"], None, registry.DEFAULT_LABEL, 3, 0.5, "2", "3", 1.0, 3.0
    )
    assert Path(video).stat().st_size > 1000 and Path(h0).is_file() and Path(h1).is_file() and h0 != h1
    forced = bvh.read(forced_bvh)
    plain = bvh.read(Path(forced_bvh).parent.parent / "unforced" / "sample_1.bvh")
    assert np.array_equal(forced.values[:19], plain.values[:19])  # forced from frame 20 (1.0 s); smoothing reaches 19
    assert not np.allclose(forced.values, plain.values)
    assert "differs from" in note
    m = re.search(r"Inside the forced range the upper body is ([0-9.]+) cm from the unforced sample", note)
    assert m and float(m.group(1)) > 0  # the distance of two natural takes, where the forcing is
    # the unforced sample is what a plain generation of one sample with the same seed gives
    g = outputs(drain(env.generate(**{**gen_args, "samples": 1}, render=False))[-1])
    assert Path(g["bvh"][0]).read_bytes() == (Path(forced_bvh).parent.parent / "unforced" / "sample_1.bvh").read_bytes()


@pytest.mark.parametrize(
    "module, state, a, b, message",
    [
        (None, "1", 0.5, 1.0, "pick the module"),
        ("9", "1", 0.5, 1.0, "module 9 does not exist"),
        ("1", "9", 0.5, 1.0, "state 9 does not exist"),
        ("1", "1", 2.0, 1.0, "empty"),
        ("1", "1", 60.0, 61.0, "after the speech ends"),
        ("1", "1", None, 1.0, "start and an end"),
        ("x", "1", 0.5, 1.0, "whole numbers"),
        ("0", "1", 0.5, 1.0, "counted from 1"),
    ],
)
def test_bad_steering_is_a_readable_error(env, gen_args, module, state, a, b, message):
    with pytest.raises(gr.Error, match=message):
        env.steer(gen_args["audio"], gen_args["text"], None, registry.DEFAULT_LABEL, 0, 0.5, module, state, a, b)


def test_the_temperature_starts_at_the_first_models_own(env, tmp_path):
    from tests.random_model import random_checkpoint

    for t, want in ((0.75, 0.75), (1.4, 1.4), (5.0, app_module.TEMPERATURE_SLIDER[1])):  # 5: clamped to the slider
        ckpt = random_checkpoint(tmp_path / f"m{t}.pt", sample_temperature=t)
        settings = AppSettings.from_env(
            checkpoint=ckpt, models_dir=tmp_path / "models", data_root=tmp_path, work_dir=tmp_path / "w"
        )
        demo = app_module.build_app(settings)
        slider = next(b for b in demo.blocks.values() if getattr(b, "elem_id", None) == "temperature")
        assert slider.value == want, t
        assert demo.cgvu.model_info(registry.DEFAULT_LABEL)[3]["value"] == want


def test_model_info_gives_the_steering_choices(env):
    mods, states, note, temp = env.model_info(registry.DEFAULT_LABEL)
    assert mods["choices"][0] in ("1", ("1", "1")) and len(mods["choices"]) == 5 and len(states["choices"]) == 5
    assert temp["value"] == 0.5 and "Gumbel" in temp["info"]  # the env's tiny model samples as the paper
    cfg = preset("default").model
    assert "varied" in inputs.temperature_info(cfg, 0.5) and "no states" in inputs.temperature_info(preset("fc_sine").model, 0.5)


# ---------------------------------------------------------------------------------------------- helpers
@pytest.mark.parametrize(
    "text",
    [
        "I raise my hand high to show you how tall it was",
        "The café on Zorblax street opened in 1999",
        "no no no that is not what I said at all",
        "hello",
        "!!!",
        "",
    ],
)
def test_english_text_passes(text):
    inputs.check_english(text)


@pytest.mark.parametrize(
    "text",
    [
        "El perro come la comida en la casa grande",
        "Questo è il mio amico che abita a Roma",
        "Eu gosto muito de café com leite",
        "Het is vandaag mooi weer in Amsterdam",
        "こんにちは、元気ですか",
        "مرحبا كيف حالك",
    ],
)
def test_other_languages_are_refused(text):
    with pytest.raises(AppError):
        inputs.check_english(text)


def test_request_folders_are_fresh_and_old_ones_are_cleaned_up(tmp_path):
    s = AppSettings.from_env(
        checkpoint=tmp_path / "none.pt",
        models_dir=tmp_path / "m",
        data_root=tmp_path / "d",
        work_dir=tmp_path / "w",
        output_max_age_s=60,
    )
    with workdir.request_dir(s) as a, workdir.request_dir(s) as b:
        assert a != b and a.parent == b.parent == tmp_path / "w" / "outputs"
    old = time.time() - 120
    os.utime(a, (old, old))
    with workdir.request_dir(s) as c:
        assert not a.exists() and b.exists() and c.exists()
    # a request still running keeps its folder however old it is; released, it ages from then on
    running = workdir.claim_request_dir(s)
    os.utime(running, (old, old))
    workdir.claim_request_dir(s)
    assert running.exists()
    workdir.release_request_dir(running)
    assert time.time() - running.stat().st_mtime < 5
    os.utime(running, (old, old))
    workdir.claim_request_dir(s)
    assert not running.exists()


def test_model_registry(tmp_path, tiny_model, monkeypatch):
    paper = tmp_path / "assets" / "paper_model.pt"
    paper.parent.mkdir()
    shutil.copyfile(tiny_model, paper)
    card = paper.parent / "PAPER_MODEL_CARD.md"
    card.write_text("# paper card")
    monkeypatch.setattr(paths, "PAPER_CHECKPOINT", paper)
    monkeypatch.setattr(paths, "MODEL_CARDS", {paper: card})
    models = tmp_path / "models"
    for rel in ("run-a/model.pt", "group/run-b/model.pt", ".run-c.partial/model.pt", "loose.pt", "run-a/checkpoint.pt"):
        (models / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(tiny_model, models / rel)
    s = AppSettings.from_env(checkpoint=tiny_model, models_dir=models, data_root=tmp_path, work_dir=tmp_path / "w")
    labels = [e.label for e in registry.list_models(s)]
    assert labels[:2] == [registry.DEFAULT_LABEL, registry.PAPER_LABEL]
    assert sorted(labels[2:]) == ["group/run-b", "loose.pt", "run-a"]
    assert registry.model_path(s, "run-a") == models / "run-a" / "model.pt"
    assert registry.model_path(s, registry.PAPER_LABEL) == paper
    assert registry.model_card_path(paper) == card  # each shipped model has its own card
    assert registry.model_card_path(models / "run-a" / "model.pt") is None
    card.unlink()
    assert registry.model_card_path(paper) is None  # never another model's card
    for bad in ("/etc/passwd", "../x", ".run-c.partial", str(tiny_model)):
        with pytest.raises(AppError, match="unknown model"):
            registry.model_path(s, bad)
    monkeypatch.setattr(paths, "PAPER_CHECKPOINT", tmp_path / "no_paper.pt")
    none = AppSettings.from_env(
        checkpoint=tmp_path / "missing.pt", models_dir=tmp_path / "empty", data_root=tmp_path, work_dir=tmp_path / "w"
    )
    with pytest.raises(AppError, match="no model is available"):
        registry.model_path(none, None)


def test_paths_under_the_data_root_never_escape(tmp_path):
    root, outside = tmp_path / "root", tmp_path / "outside"
    (root / "corpus" / "Audio").mkdir(parents=True)
    (root / "corpus" / "Motion").mkdir()
    (outside / "Audio").mkdir(parents=True)
    (outside / "Motion").mkdir()
    (outside / "secret.wav").write_text("x")
    (root / "link_out").symlink_to(outside)
    (root / "inner").mkdir()
    (root / "inner" / "link_in").symlink_to(root / "corpus")
    assert safety.resolve_in_root(root, "corpus") == (root / "corpus").resolve()
    assert safety.resolve_in_root(root, "inner") == (root / "inner").resolve()  # a link inside the root is fine
    for bad in ("..", "../outside", str(outside), "link_out", "corpus/../../outside", "/etc"):
        with pytest.raises(AppError, match="outside the data root"):
            safety.resolve_in_root(root, bad)
    with pytest.raises(AppError, match="no corpus folder"):
        safety.resolve_in_root(root, "missing", "corpus folder")
    (root / "corpus" / "Audio" / "a.wav").symlink_to(outside / "secret.wav")
    with pytest.raises(AppError, match="link to outside"):
        safety.resolve_in_root(root, "corpus")
    assert safety.list_corpora(root) == ["corpus", "inner/link_in"]  # link_out is not offered


def _zip(path: Path, members: list[tuple], symlink: str | None = None) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members:
            z.writestr(name, data)
        if symlink:
            info = zipfile.ZipInfo(symlink)
            info.external_attr = 0o120777 << 16
            z.writestr(info, "/etc/passwd")
    return path


@pytest.mark.parametrize(
    "members, symlink, message",
    [
        ([("../evil.txt", "x")], None, "out of its folder"),
        ([("c/../../evil.txt", "x")], None, "out of its folder"),
        ([("/abs/evil.txt", "x")], None, "absolute"),
        ([("C:/evil.txt", "x")], None, "absolute"),
        ([("c\\evil.txt", "x")], None, "absolute"),
        ([("c/Audio/a.wav", "x")], "c/Motion/link.bvh", "symbolic link"),
        ([(f"c/f{i}.txt", "x") for i in range(11)], None, "11 files"),
        ([("c/big.bin", b"\0" * 5000)], None, "unpacks to more"),
    ],
)
def test_unsafe_zips_are_refused_and_leave_nothing(tmp_path, members, symlink, message):
    z = _zip(tmp_path / "c.zip", members, symlink)
    dest = tmp_path / "out" / "c"
    dest.parent.mkdir()
    with pytest.raises(AppError, match=message):
        safety.extract_zip(z, dest, max_bytes=4000, max_files=10)
    assert list(dest.parent.iterdir()) == [] and not (tmp_path / "evil.txt").exists()


def test_a_lying_zip_header_does_not_help(tmp_path, monkeypatch):
    z = _zip(tmp_path / "c.zip", [("c/big.bin", b"\0" * 50_000)])
    real_infolist = zipfile.ZipFile.infolist

    def lying(self):
        infos = real_infolist(self)
        for i in infos:
            i.file_size = 10  # the central directory claims 10 bytes
        return infos

    monkeypatch.setattr(zipfile.ZipFile, "infolist", lying)
    with pytest.raises(AppError):
        safety.extract_zip(z, tmp_path / "out", max_bytes=4000, max_files=10)
    assert not (tmp_path / "out").exists()


def test_a_corpus_zip_extracts_to_its_corpus(tmp_path, tiny_corpus):
    src = tmp_path / "zipme"
    shutil.copytree(tiny_corpus, src / "mycorpus", ignore=shutil.ignore_patterns(".cgvu_cache"))
    z = shutil.make_archive(str(tmp_path / "corpus"), "zip", src)
    dest = safety.extract_zip(Path(z), tmp_path / "x", 1 << 30, 1000)
    corpus = safety.corpus_in(dest)
    assert corpus == dest / "mycorpus" and "8 recordings" in safety.check_corpus(corpus)
    with pytest.raises(AppError, match="GENEA-layout"):
        safety.corpus_in(tmp_path / "zipme" / "mycorpus" / "Audio")


def test_training_settings_become_a_config():
    cfg = jobs.training_config(3, 32, 1e-4, 2e-5, 5, "relu", False, False, False, 64, 7, 12)
    assert (cfg.train.epochs, cfg.train.batch_size, cfg.train.lr_g, cfg.train.lr_d, cfg.train.seed) == (3, 32, 1e-4, 2e-5, 5)
    assert (cfg.model.activation, cfg.model.use_states, cfg.model.residual, cfg.train.use_gan) == ("relu", False, False, False)
    assert (cfg.model.hidden, cfg.train.steps_per_epoch, cfg.train.rollout) == (64, 7, 12)
    paper = jobs.training_config(3, 32, 1e-4, 2e-5, 5, "sine", True, True, True, configuration="paper")
    default = jobs.training_config(3, 32, 1e-4, 2e-5, 5, "sine", True, True, True)
    assert paper.train.entropy == "per_alpha" and paper.model.noise_hold == 1  # the paper as printed
    assert default.model == preset("default").model  # the Train tab's default is the shipped recipe
    cfg = jobs.training_config(3, 32, 1e-4, 2e-5, 5, "relu", False, True, False, configuration="fc_relu")
    assert cfg.model.activation == "relu"
    for bad, msg in [
        (dict(epochs=0), "epochs"),
        (dict(batch_size=2.5), "batch size"),
        (dict(lr_g=0), "learning rate"),
        (dict(activation="tanh"), "activation"),
        (dict(rollout=4), "at least 10"),
        (dict(configuration="mine"), "configuration"),
    ]:
        args = dict(
            epochs=1,
            batch_size=8,
            lr_g=1e-4,
            lr_d=1e-5,
            seed=0,
            activation="sine",
            use_states=True,
            residual=True,
            use_gan=True,
            rollout=20,
        )
        with pytest.raises(AppError, match=msg):
            jobs.training_config(**{**args, **bad})


def test_picking_a_configuration_fills_in_its_settings(env):
    """The Train tab shows a configuration's own settings when it is picked, so that Start trains
    that configuration (the tab's fixed paper values had applied on top of any pick: fc_relu trained
    with sine, states and the GAN; default at the paper's learning rate), and the page starts
    with the default's."""
    for name in PRESETS:
        controls = jobs.preset_controls(name)
        assert jobs.training_config(configuration=name, **controls) == preset(name), name
    relu = jobs.preset_controls("fc_relu")
    assert (relu["activation"], relu["use_states"], relu["use_gan"]) == ("relu", False, False)
    demo = app_module.build_app(env.settings)
    conf = next(b for b in demo.blocks.values() if getattr(b, "elem_id", None) == "configuration")
    (dep,) = [d for d in demo.fns.values() if [t[0] for t in d.targets] == [conf._id] and d.targets[0][1] == "change"]
    ids = [o._id for o in dep.outputs]
    by_elem = {getattr(b, "elem_id", None): b for b in demo.blocks.values()}
    assert ids[:2] == [by_elem["epochs"]._id, by_elem["batch-size"]._id] and ids[-1] == by_elem["rollout"]._id
    assert dep.fn("fc_relu") == list(relu.values())
    assert [by_elem[k].value for k in ("epochs", "lr-g", "rollout")] == [preset("default").train.epochs, 1e-3, 20]


# ---------------------------------------------------------------------------------------------- training
def _start(app, **kw):
    args = {**TINY_TRAIN, "source": app_module.SOURCES[0], "corpus_folder": "tiny", "zip_file": None, "seg_folder": None, **kw}
    return app.start_training(**args)


def _wait(app, timeout=300):
    st = app.trainer.wait(timeout)
    assert not st.running, f"training did not end in {timeout} s: {st}"
    return st


def test_training_runs_in_the_background_one_at_a_time_and_the_model_appears(env, gen_args):
    before = env.model_labels()
    status = _start(env)
    assert "tiny-" in status
    with pytest.raises(gr.Error, match="already running"):
        _start(env)
    polled = env.poll(-1, before, registry.DEFAULT_LABEL)
    assert "tiny-" in polled[0]
    st = _wait(env)
    assert st.phase == "finished" and st.epoch == 2 and len(st.rows) == 2 and st.steps_per_epoch == 3
    status, plot, table, picker, start_btn, stop_btn, version, labels = env.poll(polled[6], before, registry.DEFAULT_LABEL)
    assert "finished 2 epochs" in status and Path(plot).is_file() and len(table) == 2
    new = [lab for lab in labels if lab not in before]
    assert len(new) == 1 and new[0].startswith("tiny-") and new[0] in picker["choices"]
    assert start_btn["interactive"] is True and stop_btn["interactive"] is False
    m = checkpoint.load(registry.model_path(env.settings, new[0]))
    assert m.info["epochs_trained"] == 2 and m.config.model.hidden == 32
    out = outputs(drain(env.generate(**{**gen_args, "model": new[0]}, render=False))[-1])
    assert out["summary"]["checkpoint"].endswith("model.pt") and new[0] in out["summary"]["checkpoint"]


def test_a_repeat_poll_sends_nothing(env):
    st = env.trainer.snapshot()
    labels = env.model_labels()
    assert all(x == gr.skip() for x in env.poll(st.version, labels, registry.DEFAULT_LABEL))


def test_stop_keeps_the_last_finished_epoch(env):
    _start(env, epochs=200, run_name="stopme")
    deadline = time.time() + 300
    while not env.trainer.snapshot().rows and time.time() < deadline:
        time.sleep(0.2)
    assert "stopme" in env.stop_training()
    st = _wait(env)
    assert st.phase == "stopped" and 1 <= st.epoch < 200 and "is kept" in st.message
    m = checkpoint.load(st.model)
    assert m.info["epochs_trained"] == st.epoch
    assert env.stop_training() == "No training job is running."


def test_a_crash_is_reported_and_leaves_a_loadable_model(env, monkeypatch):
    from cgvu.train import Trainer

    real_step, calls = Trainer.step, []

    def flaky(self, *a, **kw):
        calls.append(1)
        if len(calls) > 4:  # epoch 1 (3 steps) finishes, epoch 2 crashes
            raise RuntimeError("simulated crash")
        return real_step(self, *a, **kw)

    monkeypatch.setattr(Trainer, "step", flaky)
    _start(env, run_name="crash")
    st = _wait(env)
    assert st.phase == "failed" and "simulated crash" in st.message and "epoch 1 is kept" in st.message
    assert checkpoint.load(st.model).info["epochs_trained"] == 1


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(corpus_folder="../"), "outside the data root"),
        (dict(corpus_folder="nope"), "no corpus folder"),
        (dict(corpus_folder=""), "choose a corpus folder"),
        (dict(source=app_module.SOURCES[1]), "upload a zip"),
        (dict(source=app_module.SOURCES[2], seg_folder="tiny"), "not a SeG release"),
        (dict(epochs=0), "epochs"),
    ],
)
def test_bad_training_requests_are_readable_errors(env, kw, message):
    with pytest.raises(gr.Error, match=message):
        _start(env, **kw)
    assert not env.trainer.snapshot().running


def test_training_from_an_uploaded_zip(env, tmp_path):
    src = tmp_path / "src"
    shutil.copytree(env.settings.data_root / "tiny", src / "tiny", ignore=shutil.ignore_patterns(".cgvu_cache"))
    z = shutil.make_archive(str(tmp_path / "upload"), "zip", src)
    _start(env, source=app_module.SOURCES[1], zip_file=z, epochs=1, run_name="fromzip")
    st = _wait(env)
    assert st.phase == "finished", st.message
    assert len(list((env.settings.data_root / "uploads").glob("upload-*/tiny/Audio/*.wav"))) == 8
    # the same zip again trains from its first extraction: one copy, its feature cache kept
    _start(env, source=app_module.SOURCES[1], zip_file=z, epochs=1, run_name="fromzip2")
    st = _wait(env)
    assert st.phase == "finished", st.message
    assert len(list((env.settings.data_root / "uploads").glob("upload-*"))) == 1
    bad = _zip(tmp_path / "bad.zip", [("x/readme.txt", "no corpus")])
    with pytest.raises(gr.Error, match="GENEA-layout"):
        _start(env, source=app_module.SOURCES[1], zip_file=str(bad))
    assert not list((env.settings.data_root / "uploads").glob("bad-*"))  # a refused upload is removed


def test_training_from_a_seg_folder_builds_the_corpus_first(env, seg_dir):
    seg = env.settings.data_root / "seg_small"
    (seg / "bvh").mkdir(parents=True)
    shutil.copyfile(seg_dir / "SeG_list.xlsx", seg / "SeG_list.xlsx")
    for name in ("ARMS_AKIMBO-1.bvh", "ARMS_AKIMBO-2.bvh", "ARMS_AKIMBO-3.bvh"):
        shutil.copyfile(seg_dir / "bvh" / name, seg / "bvh" / name)
    assert "seg_small" in safety.list_seg_folders(env.settings.data_root)
    _start(env, source=app_module.SOURCES[2], seg_folder="seg_small", epochs=1, run_name="fromseg")
    st = _wait(env, timeout=600)
    assert st.phase == "finished", st.message
    built = env.settings.data_root / "seg_small_corpus"
    assert (built / "build_report.json").is_file() and safety.is_corpus_folder(built)


# ---------------------------------------------------------------------------------------------- model card
def test_model_card_from_the_checkpoint_and_a_card_file(env, tmp_path, tiny_model):
    md, curve, figures = env.card(registry.DEFAULT_LABEL)
    assert "Training data" in md and "model.hidden" in md and "License" in md and "Decisions where" in md
    assert "batch-mean" in md  # the decisions of cgvu.train, for a model without a card file
    decisions = md.split("Decisions where", 1)[1]
    assert decisions.split("\n\n", 1)[1].startswith("* H(alpha)") and "resumable loop" not in decisions
    assert Path(curve).is_file() and figures == {"__type__": "update", "value": [], "visible": False}
    run = env.settings.models_dir / "carded"
    run.mkdir(parents=True)
    shutil.copyfile(tiny_model, run / "model.pt")
    shutil.copyfile(curve, run / "fig.png")
    (run / "MODEL_CARD.md").write_text("# My card\n\nDecided things.\n\n![the curve](fig.png)\n![gone](../../etc/x.png)\n")
    md, curve, figures = env.card("carded")
    assert "Decided things." in md and "(figure: the curve, shown below)" in md
    figs = figures["value"]
    assert figures["visible"] and len(figs) == 1 and figs[0][1] == "the curve"
    assert Path(figs[0][0]).is_relative_to(env.settings.work_dir)
    assert env.card("nope")[0].startswith("*unknown model")


# ---------------------------------------------------------------------------------------------- the app object
def test_app_is_built_at_import_with_safe_launch_options(env):
    assert os.environ["GRADIO_ANALYTICS_ENABLED"] == "False"
    demo = app_module.build_app(env.settings)
    opts = app_module.launch_options(env.settings)
    assert opts["server_name"] == "127.0.0.1" and opts["share"] is False and opts["allowed_paths"] == []
    assert opts["max_file_size"] == "200mb"
    assert str(env.settings.data_root.resolve()) in opts["blocked_paths"]
    speech = next(b for b in demo.blocks.values() if getattr(b, "elem_id", None) == "speech")
    assert speech.sources == ["upload", "microphone"] and speech.type == "filepath"
    api = {d.api_name for d in demo.fns.values() if d.api_visibility == "public"}
    assert {"generate", "steer", "new_seed", "start_training", "stop_training"} <= api
    group = [d for d in demo.fns.values() if d.concurrency_id == "generate"]
    assert sorted(d.api_name for d in group) == ["generate", "steer"]
    assert all(d.concurrency_limit == env.settings.generate_concurrency == 3 for d in group)  # the group takes its lowest
    assert demo.analytics_enabled is False and isinstance(app_module.demo, gr.Blocks)


def test_launch_host_and_port_are_local_unless_the_environment_sets_them(monkeypatch, tmp_path):
    """Unset, the app serves on 127.0.0.1 only (gradio picks the first free port from 7860); a
    Hugging Face Space sets GRADIO_SERVER_NAME=0.0.0.0 and GRADIO_SERVER_PORT=7860, and the app
    serves there (the rest of the options stay as they are)."""
    settings = AppSettings.from_env(models_dir=tmp_path / "m", data_root=tmp_path / "d", work_dir=tmp_path / "w")
    monkeypatch.delenv("GRADIO_SERVER_NAME", raising=False)
    monkeypatch.delenv("GRADIO_SERVER_PORT", raising=False)
    local = app_module.launch_options(settings)
    assert (local["server_name"], local["server_port"]) == ("127.0.0.1", None)
    monkeypatch.setenv("GRADIO_SERVER_NAME", "0.0.0.0")
    monkeypatch.setenv("GRADIO_SERVER_PORT", "7860")
    space = app_module.launch_options(settings)
    assert (space["server_name"], space["server_port"]) == ("0.0.0.0", 7860)
    assert {k: v for k, v in space.items() if k not in ("server_name", "server_port")} == {
        k: v for k, v in local.items() if k not in ("server_name", "server_port")
    }
    assert space["share"] is False and space["allowed_paths"] == []


def test_request_modules_import_before_serving(monkeypatch):
    """app.py's main block imports every module a request needs and warms up, on the main thread,
    before the server starts (two threads importing matplotlib at once made the first request
    fail): run it with the server's start recorded instead of made."""
    import runpy
    import sys

    from cgvu.app import settings

    calls = []
    real_import = settings.import_request_modules

    def imports():
        calls.append("imports")
        return real_import()

    monkeypatch.setattr(settings, "import_request_modules", imports)
    monkeypatch.setattr(settings, "warm_up", lambda checkpoint: calls.append("warm_up") or 0.0)
    monkeypatch.setattr(settings, "limit_malloc_arenas", lambda n: None)
    monkeypatch.setattr(gr.Blocks, "launch", lambda self, **kw: calls.append(("launch", threading.current_thread())))
    runpy.run_path(str(Path(app_module.__file__)), run_name="__main__")
    assert calls == ["imports", "warm_up", ("launch", threading.main_thread())]
    assert all(name in sys.modules for name in settings.REQUEST_MODULES)
    assert "cgvu.outputs.plots" in settings.REQUEST_MODULES and "matplotlib.figure" in settings.REQUEST_MODULES
