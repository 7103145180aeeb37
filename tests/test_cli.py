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
