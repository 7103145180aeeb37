"""The app's settings (from CGVU_* environment variables), its error type and process set-up.

Folders (each from an environment variable, so tests and deployments point them elsewhere):
    CGVU_CHECKPOINT     the default model             (default: cgvu.paths.DEFAULT_CHECKPOINT)
    CGVU_MODELS_DIR     trained models: the Train tab writes runs here, the model picker lists
                        every ``*/model.pt`` (two levels deep) and ``*.pt`` here (default <repo>/runs)
    CGVU_DATA_ROOT      corpora the Train tab may read; nothing outside it is read (default <repo>/data)
    CGVU_APP_WORK_DIR   the app's own outputs, one fresh folder per request (default: a new temp folder)
Limits: CGVU_MAX_SPEECH_S (speech length, default 120 s), CGVU_MAX_UPLOAD_MB (any upload, 200),
CGVU_OUTPUT_MAX_AGE_S (request folders older than this are deleted, 3600 s).
"""

from __future__ import annotations

import atexit
import logging
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cgvu import paths
from cgvu.errors import UserError

log = logging.getLogger(__name__)


class AppError(UserError, ValueError):
    """A request the app refuses; the message says what to change."""


# ----------------------------------------------------------------------------------------------
# Settings
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AppSettings:
    """The app's settings: model and data folders, its work folder, and the limits on speech, uploads and concurrency."""

    checkpoint: Path  # the default model (may not exist yet: the picker then lists trained ones)
    models_dir: Path
    data_root: Path
    work_dir: Path
    max_speech_s: float = 120.0  # rendering 8 samples of 2 min takes minutes on 2 cores; the library allows 600 s
    max_upload_mb: int = 200  # gradio's max_file_size: speech, transcripts and corpus zips
    output_max_age_s: float = 3600.0
    zip_max_bytes: int = 4 << 30  # an uploaded corpus may unpack to at most 4 GiB ...
    zip_max_files: int = 20000  # ... in at most this many files
    generate_concurrency: int = 3  # generation requests run at once (rendering is serialised)

    @classmethod
    def from_env(cls, **overrides) -> "AppSettings":
        """Settings from the CGVU_* environment variables, then ``overrides``; makes the work folder (temporary by default)."""
        env = os.environ.get
        work = env("CGVU_APP_WORK_DIR")
        if not work and "work_dir" not in overrides:
            work = tempfile.mkdtemp(prefix="cgvu-app-")
            atexit.register(shutil.rmtree, work, True)  # a folder of our own: gone with the process
        values = dict(
            checkpoint=Path(env("CGVU_CHECKPOINT") or paths.DEFAULT_CHECKPOINT),
            models_dir=Path(env("CGVU_MODELS_DIR") or paths.REPO_ROOT / "runs"),
            data_root=Path(env("CGVU_DATA_ROOT") or paths.REPO_ROOT / "data"),
            work_dir=Path(work) if work else None,
            max_speech_s=float(env("CGVU_MAX_SPEECH_S") or cls.max_speech_s),
            max_upload_mb=int(env("CGVU_MAX_UPLOAD_MB") or cls.max_upload_mb),
            output_max_age_s=float(env("CGVU_OUTPUT_MAX_AGE_S") or cls.output_max_age_s),
        )
        values.update(
            {k: Path(v) if k in ("checkpoint", "models_dir", "data_root", "work_dir") else v for k, v in overrides.items()}
        )
        s = cls(**values)
        s.work_dir.mkdir(parents=True, exist_ok=True)
        return s


# ----------------------------------------------------------------------------------------------
# Process set-up
# ----------------------------------------------------------------------------------------------
M_ARENA_MAX = -8  # glibc <malloc.h>


def limit_malloc_arenas(n: int = 2) -> bool:
    """Cap glibc's malloc arenas (like MALLOC_ARENA_MAX=n). Gradio runs each request in a worker
    thread and glibc gives threads arenas of their own (up to 8 per core), each keeping its high-water
    mark, so resident memory keeps growing with requests; 2 arenas keep it bounded at no measurable
    cost in speed. False where it does not apply (no glibc)."""
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c")
    if not name:
        return False
    try:
        libc = ctypes.CDLL(name)
        return bool(libc.mallopt(M_ARENA_MAX, int(n)))
    except (OSError, AttributeError):  # not glibc (musl, macOS): nothing to cap
        return False


# ----------------------------------------------------------------------------------------------
# Warm-up
# ----------------------------------------------------------------------------------------------
# Modules a request imports on first use. Imported once in the main thread before the server and
# the warm-up thread start: two threads importing the same package at once can see it half
# initialised (measured: the app's first request failed with "module 'matplotlib' has no attribute
# 'get_data_path'" while the warm-up thread was importing it too; cgvu.eval.load found it).
REQUEST_MODULES = (
    "matplotlib.figure",
    "matplotlib.backends.backend_agg",
    "pyvista",
    "vtk",
    "imageio_ffmpeg",
    "cgvu.pipeline",
    "cgvu.outputs.plots",
    "cgvu.outputs.render",
    "cgvu.outputs.write",
    "cgvu.outputs.gltf",  # pygltflib and its JSON schema classes: 0.6 s on a first request otherwise
    "cgvu.speech.align",
    "cgvu.speech.asr",
    "cgvu.speech.tts",
    "cgvu.retarget",
    "cgvu.eval.diagnostics",
)


def import_request_modules() -> float:
    """Import :data:`REQUEST_MODULES` (call from the main thread before serving); returns seconds."""
    import importlib

    t = time.perf_counter()
    for name in REQUEST_MODULES:
        importlib.import_module(name)
    return time.perf_counter() - t


def warm_up(checkpoint: Path | None) -> float:
    """Load what the first request would otherwise wait for (model, word model, the aligner,
    the renderer). Returns the seconds it took."""
    from cgvu.outputs import render
    from cgvu.outputs.write import RENDER_LOCK
    from cgvu.speech import align, audio, text

    t = time.perf_counter()
    if checkpoint is not None and Path(checkpoint).is_file():
        from cgvu.pipeline import load_model

        m = load_model(checkpoint)
        with tempfile.TemporaryDirectory() as tmp:
            from cgvu.skeleton import forward_kinematics

            root, rot = m.codec.decode(m.start_pose[None].astype(np.float64))
            pos = forward_kinematics(m.skeleton, root, rot)
            with RENDER_LOCK:
                render.render_frame_png(pos[0], m.skeleton.parents, Path(tmp) / "warm.png")
    text.encode_words(["hello", "world"])
    from cgvu.speech import tts

    try:
        y = tts.synthesize("hello world", tts.Voice("en-us"))
    except tts.TTSError:  # no espeak-ng: the aligner warms up on the first request instead
        return time.perf_counter() - t
    audio.log_mel(y)
    align.word_timings(y, audio.SAMPLE_RATE, text="hello world")
    return time.perf_counter() - t
