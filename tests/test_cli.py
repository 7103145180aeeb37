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
