"""Forced alignment in a child process, beside a cold command's start-up.

A fresh ``python -m cgvu generate speech.wav --text ...`` spends its first seconds importing torch
and loading the model, on one core, before it reads the speech and aligns the text (pocketsphinx,
about 1.5 s for a minute of speech) on the same core. The import holds the GIL, so a thread cannot
align meanwhile (measured: no gain), but another process can. ``start`` launches a child
interpreter that reads the speech exactly as the pipeline does (``audio.load_speech`` at 16 kHz)
and aligns the text (``align.word_timings(..., check=False)``, the pipeline's own call); the
pipeline then takes its result in place of aligning itself (``Pipeline.generate(prealigned=...)``).

The result is used only for the very samples the pipeline read: the child returns a digest of its
samples, and ``ChildAlignment.result(y, text)`` gives None unless ``y`` has the same digest and
``text`` is the text it aligned. It also gives None when the child failed, crashed or is not done
within ``timeout_s``; the pipeline then aligns as it always does, so the words never depend on
whether the child ran. A long-lived process (the app) has nothing to overlap and does not use
this.
"""

from __future__ import annotations

import hashlib
import logging
import os
import pickle
import subprocess
import sys
import tempfile
import time

import numpy as np

log = logging.getLogger(__name__)

CHILD_TIMEOUT_S = 600.0  # what the pipeline waits at most before aligning itself
MAX_TEXT_BYTES = 100_000  # longer texts are aligned in the process itself


def aligns_text(text: str | None, transcript) -> bool:
    """Whether a request's words come from aligning its text: text given, no timed transcript (the
    pipeline's test, and the CLI's for starting a child)."""
    return transcript is None and bool((text or "").strip())


def samples_digest(y: np.ndarray) -> str:
    """What identifies the speech the alignment was made for: dtype, length and every sample's bits."""
    y = np.ascontiguousarray(y)
    return f"{y.dtype}:{y.shape}:{hashlib.sha1(y.view(np.uint8)).hexdigest()}"


class ChildAlignment:
    """A running child alignment (``start``); ``result(y, text)`` waits for it."""

    def __init__(self, proc: subprocess.Popen, text: str, err):
        self._proc = proc
        self._err = err  # the child's stderr, a file (a pipe could fill and stall it)
        self.text = text  # what the child aligns
        self._answer = None
        self.seconds: float | None = None  # the child's own time (reading + aligning), once known

    def result(self, y: np.ndarray, text: str, timeout_s: float = CHILD_TIMEOUT_S):
        """The child's WordTiming if it aligned exactly ``text`` to exactly ``y``; None otherwise
        (the caller aligns)."""
        if text != self.text:
            log.info("the child aligned another text; aligning here")
            return None
        if self._answer is None:
            try:
                out, _ = self._proc.communicate(timeout=timeout_s)
                self._answer = pickle.loads(out) if self._proc.returncode == 0 and out else ("failed", self._stderr_tail())
            except Exception as e:  # noqa: BLE001 - a timeout, a crash or a broken answer: align here
                self.close()
                self._answer = ("failed", repr(e))
        kind, *rest = self._answer
        if kind != "ok":
            log.info("the alignment in a child process failed (%s); aligning here", rest[0] if rest else "?")
            return None
        digest, wt, self.seconds = rest
        if digest != samples_digest(y):
            log.info("the child aligned other samples than the pipeline read; aligning here")
            return None
        return wt

    def _stderr_tail(self) -> str:
        self._err.seek(0)
        return self._err.read().decode(errors="replace")[-500:] or f"exit status {self._proc.returncode}"

    def close(self) -> None:
        """Kill the child if it still runs and close its stderr file; the result is then not used."""
        if self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait()
        self._err.close()


def start(path: str | os.PathLike, text: str) -> ChildAlignment | None:
    """Start aligning ``text`` to the speech file ``path`` in a child interpreter; None if it
    cannot start (the caller then aligns as usual)."""
    if len(text.encode()) > MAX_TEXT_BYTES:  # a command-line argument's limit on Linux
        return None
    err = tempfile.TemporaryFile()
    try:
        proc = subprocess.Popen(
            [sys.executable, "-c", "from cgvu.speech.prealign import _child; _child()", os.fspath(path), text],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=err,
        )
    except (OSError, ValueError) as e:
        err.close()
        log.info("cannot start the alignment in a child process (%s)", e)
        return None
    return ChildAlignment(proc, text, err)


def _child() -> None:
    """The child's side: path and text as arguments -> ("ok", digest, WordTiming, seconds) or
    ("failed", reason) pickled on stdout. Library output goes to stderr, never into the answer."""
    answer_fd = os.dup(1)
    os.dup2(2, 1)
    t = time.perf_counter()
    try:
        path, text = sys.argv[1], sys.argv[2]
        from cgvu.speech import audio
        from cgvu.speech.align import word_timings

        y, _ = audio.load_speech(path, audio.SAMPLE_RATE)
        wt = word_timings(y, audio.SAMPLE_RATE, text=text, check=False)
        answer = ("ok", samples_digest(y), wt, time.perf_counter() - t)
    except Exception as e:  # noqa: BLE001 - reported to the parent, which aligns itself
        answer = ("failed", f"{type(e).__name__}: {e}")
    with os.fdopen(answer_fd, "wb") as f:
        f.write(pickle.dumps(answer))
