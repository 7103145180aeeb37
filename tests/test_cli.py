"""The command line: every command has --help, and user errors exit 2 with one readable line."""

import subprocess
import sys

import pytest

from cgvu.cli import build_parser, main

COMMANDS = ["build-corpus", "preprocess", "train", "generate", "evaluate", "bench"]


def test_every_command_is_listed_and_has_help(capsys):
    for cmd in COMMANDS:
        with pytest.raises(SystemExit) as e:
            build_parser().parse_args([cmd, "--help"])
        assert e.value.code == 0
        assert "usage: python -m cgvu " + cmd in capsys.readouterr().out


def test_repeated_set_options_add_up():
    """``--set a=1 --set b=2`` keeps both (a second --set replaced the first: a run meant for seed
    2 with a room fraction trained seed 0)."""
    a = build_parser().parse_args(["train", "c", "--out", "o", "--set", "train.seed=2", "--set", "train.audio_room=0.1", "x=1"])
    assert a.set == ["train.seed=2", "train.audio_room=0.1", "x=1"]
    assert build_parser().parse_args(["train", "c", "--out", "o"]).set == []


def test_python_dash_m_cgvu_runs_as_a_module():
    proc = subprocess.run([sys.executable, "-m", "cgvu", "--help"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and all(c in proc.stdout for c in COMMANDS)


def test_user_errors_are_one_line_with_exit_code_2(tmp_path, capsys):
    assert main(["preprocess", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: corpus folder not found") and "Traceback" not in err
    (tmp_path / "c" / "Audio").mkdir(parents=True)
    (tmp_path / "c" / "Motion").mkdir()
    (tmp_path / "c" / "Audio" / "a.wav").write_bytes(b"RIFF")
    assert main(["preprocess", str(tmp_path / "c")]) == 2
    assert "no partner motion file" in capsys.readouterr().err


def test_generate_reads_the_text_from_a_txt_file(tmp_path, capsys):
    """--text takes the words, or a .txt file holding them: both give the same words (a path
    taken as the spoken text would be aligned as the words "tmp ... txt"); a missing file is a
    one-line error."""
    import json

    from cgvu.speech import audio
    from tests.random_model import random_checkpoint, sine_speech

    ckpt = random_checkpoint(tmp_path / "model.pt")
    wav = audio.write_wav(tmp_path / "speech.wav", sine_speech(3.0), audio.SAMPLE_RATE)
    (tmp_path / "words.txt").write_text("Hello there,\n  my friend.\n", encoding="utf-8")
    common = [str(wav), "--checkpoint", str(ckpt), "--samples", "1", "--no-text-check"]
    assert main(["generate", *common, "--text", "Hello there, my friend.", "--out", str(tmp_path / "a")]) == 0
    assert main(["generate", *common, "--text", str(tmp_path / "words.txt"), "--out", str(tmp_path / "b")]) == 0
    words = [[w["word"] for w in json.loads((tmp_path / d / "result.json").read_text())["words"]] for d in "ab"]
    assert words[0] == words[1] == ["Hello", "there", "my", "friend"]
    capsys.readouterr()
    assert main(["generate", *common, "--text", str(tmp_path / "nope.txt"), "--out", str(tmp_path / "c")]) == 2
    assert "nope.txt: no such file" in capsys.readouterr().err


def test_file_system_and_setting_errors_are_one_line(tmp_path, capsys):
    """A feature cache that cannot be written, a --resume without a run (reported before the corpus
    is read), a configuration file with a misspelt section or bad JSON, a --out that is not a cgvu
    result: each one line naming what to change, exit code 2."""
    from tests.test_genea_corpus import make_corpus

    make_corpus(tmp_path / "c", {"Recording_001": 1.0})
    (tmp_path / "file").write_text("x")
    assert main(["preprocess", str(tmp_path / "c"), "--cache-dir", str(tmp_path / "file" / "cache")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: cannot write the feature cache") and "--cache-dir" in err and "Traceback" not in err
    assert main(["train", str(tmp_path / "nope"), "--out", str(tmp_path / "run"), "--resume"]) == 2
    assert "--resume: no checkpoint.pt" in capsys.readouterr().err
    (tmp_path / "typo.json").write_text('{"modle": {"hidden": 7}}')
    assert main(["train", str(tmp_path / "c"), "--out", str(tmp_path / "r1"), "--config", str(tmp_path / "typo.json")]) == 2
    err = capsys.readouterr().err
    assert "typo.json" in err and "'modle'" in err
    (tmp_path / "bad.json").write_text('{"model": ')
    assert main(["train", str(tmp_path / "c"), "--out", str(tmp_path / "r2"), "--config", str(tmp_path / "bad.json")]) == 2
    assert "bad.json" in capsys.readouterr().err
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    wav = tmp_path / "speech.wav"
    from cgvu.speech import audio
    from tests.random_model import sine_speech

    audio.write_wav(wav, sine_speech(1.0), audio.SAMPLE_RATE)
    assert main(["generate", str(wav), "--checkpoint", str(tmp_path / "none.pt"), "--out", str(tmp_path / "mine")]) == 2
    assert "cgvu did not write: notes.txt" in capsys.readouterr().err  # before the missing model is noticed
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep me"


def test_a_bug_is_said_as_one_and_a_user_error_is_not(tmp_path, capsys, monkeypatch):
    """Only cgvu.errors.UserError (and the file system's errors) become one-line messages; any other
    exception is a bug: exit code 70, said so, its traceback under -v."""
    from cgvu import cli
    from cgvu.errors import InputError

    def failing(error):
        def run(a):
            raise error

        return run

    real = cli.build_parser

    def parser_with(error):
        p = real()
        for action in p._subparsers._group_actions:
            action.choices["preprocess"].set_defaults(func=failing(error))
        return p

    monkeypatch.setattr(cli, "build_parser", lambda: parser_with(KeyError("model")))
    assert main(["preprocess", str(tmp_path)]) == 70
    err = capsys.readouterr().err
    assert "internal error (a bug in cgvu" in err and "KeyError" in err and "Traceback" not in err and "-v" in err
    assert main(["-v", "preprocess", str(tmp_path)]) == 70
    assert "Traceback" in capsys.readouterr().err
    monkeypatch.setattr(cli, "build_parser", lambda: parser_with(ValueError("an unchecked value")))
    assert main(["preprocess", str(tmp_path)]) == 70  # a ValueError is not by itself the user's
    capsys.readouterr()
    monkeypatch.setattr(cli, "build_parser", lambda: parser_with(InputError("--x must be 1-3, got 9")))
    assert main(["preprocess", str(tmp_path)]) == 2
    assert capsys.readouterr().err == "error: --x must be 1-3, got 9\n"


def test_build_corpus_hands_the_voice_plan_to_the_builder(tmp_path, monkeypatch, capsys):
    """``--voices-by label`` reaches build_seg_corpus (default "take"); another value is refused."""
    import cgvu.corpus.seg as seg

    seen = []
    monkeypatch.setattr(seg, "build_seg_corpus", lambda src, out, **kw: seen.append(kw["voices_by"]) or {"clips": 1})
    for extra, want in (([], "take"), (["--voices-by", "label"], "label")):
        assert main(["build-corpus", "seg", str(tmp_path), str(tmp_path / "out"), *extra]) == 0
        assert seen[-1] == want
    with pytest.raises(SystemExit):
        build_parser().parse_args(["build-corpus", "seg", "a", "b", "--voices-by", "voice"])


def test_build_corpus_hands_takes_per_speech_to_the_builder(tmp_path, monkeypatch, capsys):
    """``--takes-per-speech 2`` reaches build_seg_corpus (default 1); a value below 1 is refused
    with the builder's message (exit 2)."""
    import cgvu.corpus.seg as seg

    seen = []
    real = seg.build_seg_corpus
    monkeypatch.setattr(seg, "build_seg_corpus", lambda src, out, **kw: seen.append(kw["takes_per_speech"]) or {"clips": 1})
    for extra, want in (([], 1), (["--takes-per-speech", "2"], 2)):
        assert main(["build-corpus", "seg", str(tmp_path), str(tmp_path / "out"), *extra]) == 0
        assert seen[-1] == want
    monkeypatch.setattr(seg, "build_seg_corpus", real)
    assert main(["build-corpus", "seg", str(tmp_path), str(tmp_path / "out"), "--takes-per-speech", "0"]) == 2
    assert "takes_per_speech must be a whole number >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
