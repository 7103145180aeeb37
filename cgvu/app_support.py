"""Everything the Gradio app (``app.py``) needs that is not Gradio: settings, the model registry,
safe paths under the data root, safe zip extraction, per-request output folders, rendering for
the app, the English check, the background training job and model cards.

Nothing here imports gradio, so each piece is tested on its own (tests/test_app.py). User errors
raise :class:`AppError` (a ValueError, like every input error of the package); the app turns
each into a ``gr.Error``.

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
import json
import logging
import os
import re
import shutil
import stat
import tempfile
import threading
import time
import unicodedata
import zipfile
from dataclasses import dataclass, field, replace
from pathlib import Path, PurePosixPath

import numpy as np

from cgvu import paths
from cgvu.config import PRESETS, Config, preset
from cgvu.speech.words import tokenize

log = logging.getLogger(__name__)

DEFAULT_LABEL = "default model"
PAPER_LABEL = "paper model"  # the shipped model of the paper's configuration (cgvu.paths.PAPER_CHECKPOINT)
ZIP_NAME = "cgvu_result.zip"
MAX_SEARCH_DEPTH = 3  # folders below the data root searched for corpora (each level lists one folder)


class AppError(ValueError):
    """A request the app refuses; the message says what to change."""


# ----------------------------------------------------------------------------------------------
# Settings
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AppSettings:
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
        values.update({k: Path(v) if k in ("checkpoint", "models_dir", "data_root", "work_dir") else v
                       for k, v in overrides.items()})
        s = cls(**values)
        s.work_dir.mkdir(parents=True, exist_ok=True)
        return s


# ----------------------------------------------------------------------------------------------
# Models
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ModelEntry:
    label: str  # what the picker shows and sends back
    path: Path
    is_default: bool = False


def list_models(settings: AppSettings) -> list[ModelEntry]:
    """The default model (when its file exists), then every model in the models folder, newest
    first: ``*.pt`` directly in it (except training checkpoints) and ``*/model.pt``, ``*/*/model.pt``.
    Hidden folders (half-written runs) are skipped."""
    out = []
    if settings.checkpoint.is_file():
        out.append(ModelEntry(DEFAULT_LABEL, settings.checkpoint, True))
    paper = paths.PAPER_CHECKPOINT
    if paper.is_file() and not (settings.checkpoint.is_file() and paper.resolve() == settings.checkpoint.resolve()):
        out.append(ModelEntry(PAPER_LABEL, paper))
    root = settings.models_dir
    if root.is_dir():
        found = [p for p in root.glob("*.pt") if p.name != "checkpoint.pt"]
        found += list(root.glob("*/model.pt")) + list(root.glob("*/*/model.pt"))
        seen = {e.path.resolve() for e in out}
        rows = []
        for p in found:
            rel = p.relative_to(root)
            if any(part.startswith(".") for part in rel.parts) or not p.is_file():
                continue
            if p.resolve() in seen:
                continue
            seen.add(p.resolve())
            label = rel.parent.as_posix() if p.name == "model.pt" else rel.as_posix()
            rows.append((p.stat().st_mtime, ModelEntry(label, p)))
        out += [e for _, e in sorted(rows, key=lambda r: (-r[0], r[1].label))]
    return out


def model_path(settings: AppSettings, label: str | None) -> Path:
    """The file of the model the picker named; AppError for anything not in the registry (the
    app never opens a path a user typed)."""
    models = list_models(settings)
    if not models:
        raise AppError("no model is available: the shipped default model is missing and no model has been "
                       "trained yet (train one in the Train tab)")
    if not label:
        return models[0].path
    for e in models:
        if e.label == label:
            return e.path
    raise AppError(f"unknown model {label!r}; pick one from the list (press refresh if it was just trained)")


def model_card_path(checkpoint: Path) -> Path | None:
    """A shipped model's own card (cgvu.paths.MODEL_CARDS), else MODEL_CARD.md beside the checkpoint."""
    resolved = checkpoint.resolve()
    for shipped, card in paths.MODEL_CARDS.items():
        if shipped.resolve() == resolved:
            return card if card.is_file() else None
    p = checkpoint.parent / "MODEL_CARD.md"
    return p if p.is_file() else None


# ----------------------------------------------------------------------------------------------
# Output folders
# ----------------------------------------------------------------------------------------------
def outputs_root(settings: AppSettings) -> Path:
    p = settings.work_dir / "outputs"
    p.mkdir(parents=True, exist_ok=True)
    return p


def cleanup_outputs(root: Path, max_age_s: float, now: float | None = None) -> list[Path]:
    """Delete request folders in ``root`` last changed more than ``max_age_s`` ago."""
    now = time.time() if now is None else now
    removed = []
    if not root.is_dir():
        return removed
    for p in root.iterdir():
        try:
            if p.is_dir() and not p.is_symlink() and now - p.stat().st_mtime > max_age_s:
                shutil.rmtree(p, ignore_errors=True)
                removed.append(p)
        except FileNotFoundError:  # another request removed it meanwhile
            continue
    return removed


def new_request_dir(settings: AppSettings, kind: str = "gen") -> Path:
    """A fresh, private folder for one request (old ones are cleaned up first)."""
    root = outputs_root(settings)
    cleanup_outputs(root, settings.output_max_age_s)
    return Path(tempfile.mkdtemp(prefix=f"{time.strftime('%Y%m%d-%H%M%S')}-{kind}-", dir=root))


# ----------------------------------------------------------------------------------------------
# Checking a generation request
# ----------------------------------------------------------------------------------------------
# A small stop-word check, not a language identifier: English text nearly always holds some of its
# most frequent words, and text in a common European language nearly always holds several of its
# own (words spelled the same in English are left out of those lists). Text in a non-Latin script
# is refused by script alone. Other Latin-script languages pass and are aligned or estimated.
_ENGLISH = frozenset("""a about after all also an and any are as at back be because been but by can
could day do does don't even first for from get give go good had has have he her here him his how i
i'm if in into is it it's its just know like look make me more my new no not now of on one only or
other our out over said say see she so some take than that the their them then there these they
think this time to two up us use very want was way we well were what when which who will with
would year you your""".split())
_FOREIGN = {
    "French": "le la les des du une est et je tu il nous vous ils elle sont avec pour pas mais sur dans "
              "qui que très bien suis être avoir fait cette ces mon ma mes votre aujourd'hui bonjour merci oui",
    "German": "der die das und ist ich du er sie wir ihr nicht ein eine einer mit für auf dem den des "
              "von zu ist sind habe haben heute keine kein mein dein dich mich auch noch nur schon wie",
    "Spanish": "el los las del y es un una con por para pero muy como está estoy soy tengo hola gracias "
               "sí yo él ella nosotros que qué en la casa",
    "Italian": "il lo gli della di che è sono ho hai con per non una questo questa mio mia ciao grazie "
               "molto anche come sempre",
    "Portuguese": "o os as da do das dos e é um uma com não para muito eu ele ela você obrigado sim "
                  "está estou são",
    "Dutch": "de het een en niet ik je jij hij zij wij met voor op van dat dit ook maar vandaag "
             "goed heel mooi weer heb hebben zijn geen naar waar wat",
}
_FOREIGN_WORDS = {lang: frozenset(w for w in ws.split() if w not in _ENGLISH) for lang, ws in _FOREIGN.items()}


def check_english(text: str) -> None:
    """AppError when ``text`` is clearly not English (the aligner and the word model are English)."""
    letters = [c for c in text if c.isalpha()]
    if not letters:
        return
    latin = sum(unicodedata.name(c, "").startswith("LATIN") for c in letters)
    if latin < 0.8 * len(letters):
        scripts = sorted({unicodedata.name(c, "?").split(" ")[0].title() for c in letters
                          if not unicodedata.name(c, "").startswith("LATIN")})
        raise AppError(f"the text is not in English (it is written in {', '.join(scripts[:3])} script); "
                       "the aligner and the word model know English only: give the English words spoken, "
                       "or leave the text empty")
    toks = [t.lower().replace("’", "'") for t in tokenize(text)]
    english = sum(t in _ENGLISH for t in toks)
    lang, hits = max(((lang, sum(t in ws for t in toks)) for lang, ws in _FOREIGN_WORDS.items()),
                     key=lambda x: x[1])
    if hits >= 2 and hits > english:
        raise AppError(f"the text looks like {lang}, not English; the aligner and the word model know English "
                       "only: give the English words spoken, or leave the text empty")


def speech_duration_s(path: Path) -> float | None:
    """Duration from the file header when libsndfile reads it (cheap), else None."""
    import soundfile as sf

    try:
        return float(sf.info(str(path)).duration)
    except (RuntimeError, sf.SoundFileError):
        return None


def check_speech_file(path, max_s: float) -> Path:
    if path is None or str(path).strip() == "":
        raise AppError("no speech given: upload a speech file or record one with the microphone")
    p = Path(path)
    if not p.is_file():
        raise AppError("the speech file did not arrive; upload it again")
    if p.stat().st_size == 0:
        raise AppError("the speech file is empty")
    dur = speech_duration_s(p)
    if dur is not None and dur > max_s:
        raise AppError(f"the speech lasts {dur:.0f} s; this app takes at most {max_s:.0f} s (cut it shorter)")
    return p


def parse_seed(seed) -> int:
    try:
        v = float(seed)
    except (TypeError, ValueError):
        raise AppError(f"the seed must be a whole number, got {seed!r}") from None
    if not v.is_integer() or not 0 <= v < 2**31:
        raise AppError(f"the seed must be a whole number from 0 to {2**31 - 1}, got {seed!r}")
    return int(v)


def parse_samples(samples) -> int:
    from cgvu.pipeline import MAX_SAMPLES

    try:
        v = float(samples)
    except (TypeError, ValueError):
        raise AppError(f"the number of samples must be 1-{MAX_SAMPLES}, got {samples!r}") from None
    if not v.is_integer() or not 1 <= v <= MAX_SAMPLES:
        raise AppError(f"the number of samples must be 1-{MAX_SAMPLES}, got {samples!r}")
    return int(v)


def temperature_info(mc, trained: float) -> str:
    """What the temperature slider does for a model (its ``temperature_mode``; cgvu.model.selection_args)."""
    if not mc.use_states:
        return "this model has no states: the temperature changes nothing"
    if mc.temperature_mode == "categorical":
        return (f"how varied the samples are: higher draws the states more uniformly; {trained:g} samples as "
                "the model was trained (the paper's sampling)")
    return f"Gumbel-softmax temperature of the state selection (lower: sharper); trained down to {trained:g}"


def make_request(settings: AppSettings, audio, text, transcript, model_label, seed, samples, temperature,
                 force=(), bvh_fps=20, target_skeleton=None, joint_map=None):
    """Check every input and build the GenerationRequest (AppError for anything wrong)."""
    from cgvu.pipeline import GenerationRequest

    wav = check_speech_file(audio, settings.max_speech_s)
    text = (text or "").strip() or None
    transcript = Path(transcript) if transcript else None
    if text and transcript:
        raise AppError("give either the words as text or a transcript file, not both (clear one of them)")
    if text:
        check_english(text)
    if transcript is not None and transcript.suffix.lower() not in (".json", ".textgrid"):
        raise AppError(f"the transcript must be a GENEA JSON (.json) or a Praat TextGrid (.TextGrid) file, "
                       f"got {transcript.name!r}")
    try:
        temp = None if temperature is None else float(temperature)
    except (TypeError, ValueError):
        raise AppError(f"the temperature must be a number, got {temperature!r}") from None
    try:
        fps = float(bvh_fps if bvh_fps not in (None, "") else 20)
    except (TypeError, ValueError):
        raise AppError(f"the BVH frame rate must be a number of frames per second, got {bvh_fps!r}") from None
    if not 1 <= fps <= 240:
        raise AppError(f"the BVH frame rate must be 1-240 fps, got {fps:g}")
    rig = Path(target_skeleton) if target_skeleton else None
    if rig is not None and rig.suffix.lower() != ".bvh":
        raise AppError(f"the rig must be a BVH file (.bvh), got {rig.name!r}")
    jmap = Path(joint_map) if joint_map else None
    if jmap is not None and rig is None:
        raise AppError("a joint map goes with a rig: upload the rig's BVH file too")
    if jmap is not None and jmap.suffix.lower() != ".json":
        raise AppError(f"the joint map must be a JSON file (.json), got {jmap.name!r}")
    return GenerationRequest(audio=wav, text=text, transcript=transcript,
                             checkpoint=model_path(settings, model_label), samples=parse_samples(samples),
                             seed=parse_seed(seed), temperature=temp, force=list(force), fps=fps,
                             target_skeleton=rig, joint_map=jmap)


# ----------------------------------------------------------------------------------------------
# Writing and rendering one generation
# ----------------------------------------------------------------------------------------------
RENDER_LOCK = threading.Lock()  # one offscreen VTK render at a time in this process


def write_core(result, folder: Path) -> dict:
    """BVH per sample, states.npz and result.json (no renders) into ``folder`` (fresh)."""
    from cgvu.pipeline import write_outputs

    return write_outputs(result, folder, render=False)


def render_heatmap(result, k: int, folder: Path, title: str | None = None) -> Path:
    """State heatmap of sample ``k`` (1-based), as the pipeline draws it."""
    from cgvu.outputs import plots

    return plots.state_heatmaps(result.samples[k - 1].alpha, result.words, result.fps,
                                folder / f"states_sample_{k}.png", title=title or f"state selection, sample {k}")


def render_sample_videos(result, folder: Path) -> list[Path]:
    """Every sample's MP4 (sample_k.mp4) and, for several samples, side_by_side.mp4, in one
    rendering pass as the pipeline renders them. Returns the sample videos, then the side-by-side."""
    from cgvu.outputs import render

    S = len(result.samples)
    with RENDER_LOCK:
        return render.render_samples([s.positions for s in result.samples], result.model.skeleton.parents,
                                     [folder / f"sample_{k}.mp4" for k in range(1, S + 1)],
                                     side_by_side_path=folder / "side_by_side.mp4" if S > 1 else None,
                                     fps=result.fps, audio_path=result.audio_path)


def render_side_by_side(result, folder: Path, labels=None, name: str = "side_by_side.mp4", samples=None) -> Path:
    from cgvu.outputs import render

    samples = result.samples if samples is None else samples
    with RENDER_LOCK:
        return render.render_side_by_side([s.positions for s in samples], result.model.skeleton.parents,
                                          folder / name, fps=result.fps, audio_path=result.audio_path,
                                          labels=labels)


def render_wrists(result, folder: Path) -> Path:
    from cgvu.outputs import plots

    return plots.wrist_trajectories(np.stack([s.positions for s in result.samples]), result.model.skeleton.names,
                                    folder / "wrists.png", title="wrist trajectories")


def finish_outputs(result, folder: Path, summary: dict, renders: dict, render_s: float) -> Path:
    """Rewrite result.json with the renders and final timings, and zip the whole folder."""
    from cgvu.io import atomic_write_text

    result.timings_s["render"] = render_s
    summary = {**summary, "timings_s": {k: round(v, 4) for k, v in result.timings_s.items()}}
    if renders:
        summary["renders"] = renders
    atomic_write_text(folder / "result.json", json.dumps(summary, indent=2))
    zip_path = folder.parent / ZIP_NAME
    with zipfile.ZipFile(zip_path, "w", zipfile.ZIP_DEFLATED) as z:
        for p in sorted(folder.iterdir()):
            if p.is_file() and not p.name.startswith("."):
                z.write(p, p.name)
    return zip_path


def words_rows(result) -> list[list]:
    return [[w.word, round(w.start_s, 3), round(w.end_s, 3)] for w in result.words]


def timing_rows(timings: dict) -> list[list]:
    names = {"load": "load model", "alignment": "word timings", "features": "speech features",
             "generation": "sampling", "export": "BVH export", "render": "rendering",
             "first_result": "click to first result", "first_video": "click to first video", "total": "total"}
    return [[names.get(k, k), round(float(v), 3)] for k, v in timings.items()]


# ----------------------------------------------------------------------------------------------
# Data root: corpora and SeG folders, never outside the root
# ----------------------------------------------------------------------------------------------
def is_corpus_folder(p: Path) -> bool:
    return (p / "Audio").is_dir() and (p / "Motion").is_dir()


def is_seg_folder(p: Path) -> bool:
    return (p / "bvh").is_dir() and (p / "SeG_list.xlsx").is_file()


def _candidates(root: Path, test) -> list[str]:
    root = root.resolve()
    if not root.is_dir():
        return []
    out, level = [], [root]
    for _ in range(MAX_SEARCH_DEPTH):
        nxt = []
        for d in level:
            try:
                subs = sorted(p for p in d.iterdir() if p.is_dir() and not p.name.startswith("."))
            except OSError:
                continue
            for p in subs:
                if not p.resolve().is_relative_to(root):
                    continue  # a symlink out of the root
                if test(p):
                    out.append(p.relative_to(root).as_posix())
                elif p.name not in ("Audio", "Motion", "Transcripts", "bvh"):
                    nxt.append(p)
        level = nxt
    return out


def list_corpora(root: Path) -> list[str]:
    """GENEA-layout folders (with Audio/ and Motion/) under ``root``, relative, depth <= 3."""
    return _candidates(root, is_corpus_folder)


def list_seg_folders(root: Path) -> list[str]:
    """SeG releases (bvh/ and SeG_list.xlsx) under ``root``, relative, depth <= 3."""
    return _candidates(root, is_seg_folder)


def resolve_in_root(root: Path, rel, what: str = "folder") -> Path:
    """``root``/``rel`` resolved (symlinks followed); AppError when it is missing or lies outside
    the root, and when anything inside it is a symlink leading out of the root."""
    if rel is None or not str(rel).strip():
        raise AppError(f"choose a {what} under the data root")
    root_r = root.resolve()
    if not root_r.is_dir():
        raise AppError(f"the data root {root} does not exist")
    p = (root_r / str(rel).strip()).resolve()
    if not p.is_relative_to(root_r):
        raise AppError(f"{rel!r} lies outside the data root; only folders under it can be used")
    if not p.is_dir():
        raise AppError(f"no {what} {rel!r} under the data root")
    for dirpath, dirnames, filenames in os.walk(p, followlinks=False):
        for name in dirnames + filenames:
            q = Path(dirpath, name)
            if q.is_symlink() and not q.resolve().is_relative_to(root_r):
                raise AppError(f"{q.relative_to(root_r)} is a link to outside the data root; refused")
    return p


def check_corpus(path: Path) -> str:
    """Validate a GENEA-layout corpus; returns a one-line description, AppError listing problems."""
    from cgvu.corpus.genea import CorpusError, read_corpus

    try:
        c = read_corpus(path)
    except CorpusError as e:
        raise AppError(f"not a usable GENEA-layout corpus: {e}") from None
    counts = ", ".join(f"{len(c.split(s))} {s}" for s in ("train", "val", "test"))
    if not c.split("train"):
        raise AppError(f"{path.name}: the corpus has no training recordings ({counts})")
    minutes = sum(r.duration_s for r in c.recordings) / 60
    return f"{len(c.recordings)} recordings ({counts}), {minutes:.1f} min"


def _safe_member(name: str) -> PurePosixPath:
    if "\\" in name or name.startswith("/") or re.match(r"^[A-Za-z]:", name):
        raise AppError(f"the zip holds an absolute or Windows path {name!r}; refused")
    p = PurePosixPath(name)
    if any(part == ".." for part in p.parts):
        raise AppError(f"the zip holds a path leading out of its folder ({name!r}); refused")
    return p


def extract_zip(zip_path: Path, dest: Path, max_bytes: int, max_files: int) -> Path:
    """Extract ``zip_path`` into the new folder ``dest``, safely: refuses absolute paths, ``..``,
    symlinks and special files, more than ``max_files`` files or ``max_bytes`` uncompressed bytes
    (counted while extracting, so a lying header does not help). All or nothing."""
    if not zipfile.is_zipfile(zip_path):
        raise AppError("the uploaded file is not a zip archive")
    if dest.exists():
        raise AppError(f"{dest.name} exists already")
    tmp = dest.with_name(f".{dest.name}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        with zipfile.ZipFile(zip_path) as z:
            infos = z.infolist()
            files = [i for i in infos if not i.is_dir()]
            if len(files) > max_files:
                raise AppError(f"the zip holds {len(files)} files; at most {max_files} are accepted")
            if sum(i.file_size for i in files) > max_bytes:
                raise AppError(f"the zip unpacks to more than {max_bytes / 2**30:.1f} GiB; refused")
            total = 0
            for info in infos:
                rel = _safe_member(info.filename)
                mode = info.external_attr >> 16
                if stat.S_ISLNK(mode):
                    raise AppError(f"the zip holds a symbolic link ({info.filename!r}); refused")
                if stat.S_IFMT(mode) not in (0, stat.S_IFREG, stat.S_IFDIR):  # 0: permission bits only
                    raise AppError(f"the zip holds a special file ({info.filename!r}); refused")
                target = tmp.joinpath(*rel.parts)
                if info.is_dir():
                    target.mkdir(parents=True, exist_ok=True)
                    continue
                target.parent.mkdir(parents=True, exist_ok=True)
                with z.open(info) as src, open(target, "wb") as dst:
                    while chunk := src.read(1 << 20):
                        total += len(chunk)
                        if total > max_bytes:
                            raise AppError(f"the zip unpacks to more than {max_bytes / 2**30:.1f} GiB; refused")
                        dst.write(chunk)
        tmp.rename(dest)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError, EOFError) as e:
        shutil.rmtree(tmp, ignore_errors=True)
        raise AppError(f"the zip cannot be read ({type(e).__name__}: {e})") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dest


def corpus_in(folder: Path) -> Path:
    """The GENEA-layout folder in an extracted zip: the folder itself or its one subfolder."""
    if is_corpus_folder(folder):
        return folder
    subs = [p for p in folder.iterdir() if p.is_dir() and not p.name.startswith((".", "__MACOSX"))]
    if len(subs) == 1 and is_corpus_folder(subs[0]):
        return subs[0]
    raise AppError("the zip does not hold a GENEA-layout corpus: expected Audio/ and Motion/ (and optionally "
                   "Transcripts/, splits.json) at its top level or in its one top folder")


def safe_name(text: str, default: str = "run") -> str:
    s = re.sub(r"[^A-Za-z0-9_.-]+", "-", (text or "").strip()).strip("-.")[:40]
    return s or default


# ----------------------------------------------------------------------------------------------
# Training settings
# ----------------------------------------------------------------------------------------------
def training_config(epochs, batch_size, lr_g, lr_d, seed, activation, use_states, residual, use_gan,
                    hidden=None, steps_per_epoch=None, rollout=None, configuration="default") -> Config:
    """The Train tab's settings on top of a named configuration, as a Config (AppError naming the bad value)."""
    if configuration not in PRESETS:
        raise AppError(f"configuration must be one of {', '.join(PRESETS)}, got {configuration!r}")
    def whole(name, v, lo, hi):
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise AppError(f"{name} must be a whole number, got {v!r}") from None
        if not f.is_integer() or not lo <= f <= hi:
            raise AppError(f"{name} must be a whole number from {lo} to {hi}, got {v!r}")
        return int(f)

    def rate(name, v):
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise AppError(f"{name} must be a number, got {v!r}") from None
        if not 0 < f < 1:
            raise AppError(f"{name} must be between 0 and 1, got {v!r}")
        return f

    if activation not in ("sine", "relu"):
        raise AppError(f"activation must be sine or relu, got {activation!r}")
    sets = [f"train.epochs={whole('epochs', epochs, 1, 10000)}",
            f"train.batch_size={whole('batch size', batch_size, 1, 4096)}",
            f"train.lr_g={rate('generator learning rate', lr_g)!r}",
            f"train.lr_d={rate('discriminator learning rate', lr_d)!r}",
            f"train.seed={whole('seed', seed, 0, 2**31 - 1)}",
            f"model.activation={activation}", f"model.use_states={str(bool(use_states)).lower()}",
            f"model.residual={str(bool(residual)).lower()}", f"train.use_gan={str(bool(use_gan)).lower()}"]
    if hidden not in (None, ""):
        sets.append(f"model.hidden={whole('hidden size', hidden, 8, 4096)}")
    if steps_per_epoch not in (None, ""):
        sets.append(f"train.steps_per_epoch={whole('steps per epoch', steps_per_epoch, 0, 10**7)}")
    if rollout not in (None, ""):
        sets.append(f"train.rollout={whole('rollout frames', rollout, 1, 1000)}")
    cfg = preset(configuration).with_overrides(sets)
    if cfg.train.rollout < cfg.model.disc_frames:
        raise AppError(f"rollout frames must be at least {cfg.model.disc_frames} (the discriminator's window), "
                       f"got {cfg.train.rollout}")
    return cfg


# ----------------------------------------------------------------------------------------------
# The training job: one at a time, in a background thread
# ----------------------------------------------------------------------------------------------
@dataclass
class TrainPlan:
    out_dir: Path  # the new run folder (its model.pt appears in the picker)
    config: Config
    corpus_dir: Path | None = None  # a checked GENEA-layout corpus ...
    seg_dir: Path | None = None  # ... or a SeG release to build one from first, into seg_corpus_dir
    seg_corpus_dir: Path | None = None
    corpus_label: str = ""


@dataclass
class JobState:
    run: str = ""
    phase: str = "idle"  # idle | building corpus | preprocessing | training | finished | stopped | failed
    message: str = ""
    epoch: int = 0  # epochs finished
    epochs: int = 0
    step: int = 0  # steps done in the current epoch
    steps_per_epoch: int | None = None
    rows: list[dict] = field(default_factory=list)
    model: str | None = None  # model.pt, once one exists
    started: float | None = None
    finished: float | None = None
    version: int = 0

    @property
    def running(self) -> bool:
        return self.phase in ("starting", "building corpus", "preprocessing", "training")


class TrainingManager:
    """Runs one training job at a time in a daemon thread; everything else reads snapshots.

    A stop is a request: the trainer checks it before every step and, on a stop, keeps the model of
    the last finished epoch (written atomically at that epoch's end), so a stop or a crash never
    leaves a broken model.pt."""

    def __init__(self):
        self._lock = threading.Lock()
        self._state = JobState()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def snapshot(self) -> JobState:
        with self._lock:
            s = self._state
            return replace(s, rows=list(s.rows))

    def _update(self, **kw):
        with self._lock:
            for k, v in kw.items():
                setattr(self._state, k, v)
            self._state.version += 1

    def _refuse_if_running(self):
        s = self._state
        if s.running:
            raise AppError(f"a training job is already running ({s.run}: {s.phase}"
                           f"{f', epoch {s.epoch + 1}/{s.epochs}' if s.phase == 'training' else ''}); "
                           "wait for it to finish or stop it first")

    def ensure_idle(self) -> None:
        """AppError when a job is running (checked again, atomically, by ``start``)."""
        with self._lock:
            self._refuse_if_running()

    def start(self, plan: TrainPlan) -> JobState:
        with self._lock:
            self._refuse_if_running()
            self._stop.clear()
            self._state = JobState(run=plan.out_dir.name, phase="starting", epochs=plan.config.train.epochs,
                                   started=time.time(), version=self._state.version + 1,
                                   message=f"corpus: {plan.corpus_label}")
            self._thread = threading.Thread(target=self._run, args=(plan,), name=f"train-{plan.out_dir.name}",
                                            daemon=True)
            self._thread.start()
            return replace(self._state, rows=[])

    def stop(self) -> bool:
        """Ask the running job to stop; False when none runs."""
        with self._lock:
            if not self._state.running:
                return False
            self._stop.set()
            self._state.message = {
                "building corpus": "stopping when the corpus build ends (it cannot be interrupted) ...",
                "preprocessing": "stopping when preprocessing ends (it cannot be interrupted; training will not start) ...",
            }.get(self._state.phase, "stopping after the current step ...")
            self._state.version += 1
            return True

    def wait(self, timeout: float | None = None) -> JobState:
        t = self._thread
        if t is not None:
            t.join(timeout)
        return self.snapshot()

    def _should_stop(self) -> bool:
        with self._lock:
            st = self._state
            if st.phase != "training":
                st.phase = "training"
                st.message = ""
            st.step += 1
            st.version += 1
        return self._stop.is_set()

    def _on_epoch(self, row: dict):
        with self._lock:
            st = self._state
            st.rows.append(dict(row))
            st.epoch = int(row["epoch"])
            if st.steps_per_epoch is None:
                st.steps_per_epoch = st.step
            st.step = 0
            st.version += 1

    def _run(self, plan: TrainPlan):
        from cgvu.train import train

        model = plan.out_dir / "model.pt"
        try:
            corpus = plan.corpus_dir
            if plan.seg_dir is not None:
                corpus = plan.seg_corpus_dir
                if (corpus / "build_report.json").is_file() and is_corpus_folder(corpus):
                    self._update(message=f"using the corpus built before from this SeG folder ({corpus.name})")
                else:
                    from cgvu.corpus.seg import build_seg_corpus

                    self._update(phase="building corpus", message=f"building {corpus.name} from {plan.seg_dir.name} "
                                 "(speech synthesis and alignment of every take: minutes)")
                    # workers=1: worker processes would re-import the app's main module
                    build_seg_corpus(plan.seg_dir, corpus, progress=False, workers=1)
                if self._stop.is_set():
                    self._update(phase="stopped", message="stopped before training started", finished=time.time())
                    return
            self._update(phase="preprocessing", message="computing the corpus features (cached for later runs)")
            train(corpus, plan.out_dir, plan.config, progress=False, on_epoch=self._on_epoch,
                  should_stop=self._should_stop)
            st = self.snapshot()
            stopped = self._stop.is_set()
            msg = (f"stopped; the model of epoch {st.epoch} is kept" if stopped and st.epoch else
                   "stopped before the first epoch finished: no model was saved" if stopped else
                   f"finished {st.epoch} epochs")
            self._update(phase="stopped" if stopped else "finished", message=msg, finished=time.time(),
                         model=str(model) if model.is_file() else None)
        except Exception as e:  # noqa: BLE001 - the thread's outcome must reach the user, whatever it is
            log.exception("training job %s failed", plan.out_dir.name)
            kept = f"; the model of epoch {self.snapshot().epoch} is kept" if model.is_file() else ""
            self._update(phase="failed", message=f"{type(e).__name__}: {e}{kept}", finished=time.time(),
                         model=str(model) if model.is_file() else None)


def status_markdown(st: JobState) -> str:
    if st.phase == "idle":
        return "No training job has run since the app started."
    head = f"**{st.run}**: {st.phase}"
    if st.phase == "training":
        steps = f"/{st.steps_per_epoch}" if st.steps_per_epoch else ""
        head += f", epoch {min(st.epoch + 1, st.epochs)}/{st.epochs}, step {st.step}{steps}"
    elif st.epoch:
        head += f", {st.epoch}/{st.epochs} epochs"
    lines = [head]
    if st.rows:
        r = st.rows[-1]
        val = float(r.get("val_mse", float("nan")))
        val_text = f"val MSE {val:.4f}" if np.isfinite(val) else "no validation split"
        lines.append(f"last epoch {r['epoch']}: loss {r['train_loss']:.4f}, train MSE {r['train_mse']:.4f}, {val_text}")
    if st.message:
        lines.append(st.message)
    if st.started:
        end = st.finished or time.time()
        lines.append(f"{end - st.started:.0f} s {'so far' if st.running else 'in all'}")
    return "  \n".join(lines)


LOSS_COLUMNS = ("epoch", "train_loss", "train_mse", "val_mse", "entropy", "g_adv", "d_loss", "temperature", "seconds")


def loss_table(rows: list[dict]) -> list[list]:
    return [[round(float(r[c]), 5) if c != "epoch" else int(r[c]) for c in LOSS_COLUMNS] for r in rows]


def loss_plot(rows: list[dict], path: Path, title: str) -> Path | None:
    from cgvu.outputs import plots

    if not rows:
        return None
    return plots.training_curves(rows, path, title=title)


# ----------------------------------------------------------------------------------------------
# Model card
# ----------------------------------------------------------------------------------------------
_IMAGE_RE = re.compile(r"!\[([^\]]*)\]\(([^)\s]+)\)")


def _table(d: dict) -> str:
    rows = "\n".join(f"| `{k}` | {v} |" for k, v in d.items())
    return "| setting | value |\n|---|---|\n" + rows


def _two_tables(model: dict, train: dict) -> str:
    """The model and train settings side by side in one four-column table."""
    m, t = list(model.items()), list(train.items())
    rows = []
    for i in range(max(len(m), len(t))):
        a = f"`model.{m[i][0]}` | {m[i][1]}" if i < len(m) else " | "
        b = f"`train.{t[i][0]}` | {t[i][1]}" if i < len(t) else " | "
        rows.append(f"| {a} | {b} |")
    return "| model setting | value | training setting | value |\n|---|---|---|---|\n" + "\n".join(rows)


def model_card(settings: AppSettings, label: str, out_dir: Path) -> tuple[str, Path | None, list[tuple[str, str]]]:
    """(markdown, loss-curve PNG or None, [(figure path, caption)]) for the picked model, from its
    checkpoint (training data, config, history) and a MODEL_CARD.md beside it, when there is one."""
    from cgvu.pipeline import load_model

    path = model_path(settings, label)
    m = load_model(path)
    info, cfg = m.info, m.config
    out_dir.mkdir(parents=True, exist_ok=True)
    hist = info.get("history") or []
    lines = [f"## {label}", f"File `{path.name}` ({path.stat().st_size / 1e6:.1f} MB), "
             f"{info.get('epochs_trained', len(hist))} epochs trained, "
             f"{sum(v.numel() for v in m.generator.parameters()) / 1e6:.2f} M generator parameters, "
             f"skeleton of {m.skeleton.n_joints} joints."]
    lic = info.get("license")
    build = info.get("corpus_build") or {}
    if not lic and "seg_dir" in build:
        lic = ("non-commercial research use only: trained on data built from the MOCCA SeG dataset, "
               "whose license forbids commercial use and redistribution")
    lines += ["", f"**License:** {lic or 'not recorded in the checkpoint; the training data license applies'}"]
    lines += ["", "### Training data", f"Corpus `{info.get('corpus', '?')}`."]
    splits = info.get("splits") or {}
    if splits:
        lines += ["", "| split | recordings | minutes |", "|---|---|---|"]
        lines += [f"| {k} | {v.get('recordings')} | {v.get('minutes')} |" for k, v in splits.items()]
    if build:
        keep = {k: v for k, v in build.items() if not isinstance(v, (dict, list)) and k not in ("seg_dir", "out_dir")}
        if keep:
            lines += ["", "Corpus build:", "", _table(keep)]
    if hist:
        last = hist[-1]
        lines += ["", "### Curves", f"Last epoch {last.get('epoch')}: train MSE {last.get('train_mse', float('nan')):.4f}, "
                  f"validation MSE {last.get('val_mse', float('nan')):.4f} (the curves are drawn above)."]
    lines += ["", "### Config", "", _two_tables(cfg.model.__dict__, cfg.train.__dict__)]
    figures = []
    card = model_card_path(path)
    if card is not None:
        text = card.read_text(encoding="utf-8")
        for alt, ref in _IMAGE_RE.findall(text):
            src = (card.parent / ref).resolve()
            if src.is_file() and src.is_relative_to(card.parent.resolve()) and src.suffix.lower() in (".png", ".jpg"):
                dst = out_dir / f"card_{len(figures)}{src.suffix.lower()}"
                shutil.copyfile(src, dst)
                figures.append((str(dst), alt or src.name))
        text = _IMAGE_RE.sub(lambda mt: f"*(figure: {mt.group(1) or mt.group(2)}, shown below)*", text)
        lines += ["", "---", f"### {card.name}", "", text]
    else:
        from cgvu import train as train_mod

        # the training module's docstring lists them: "Decisions where ... :\n* ...\n* ...\n\nReproducibility"
        decisions = train_mod.__doc__.split("Decisions", 1)[-1].split(":", 1)[-1].split("Reproducibility", 1)[0]
        lines += ["", "### Decisions where the paper is silent or ambiguous (from cgvu.train)", "", decisions.strip()]
    curve = loss_plot(hist, out_dir / "curves.png", f"{label}: training curves") if hist else None
    return "\n".join(lines), curve, figures


# ----------------------------------------------------------------------------------------------
# Process set-up
# ----------------------------------------------------------------------------------------------
M_ARENA_MAX = -8  # glibc <malloc.h>


def limit_malloc_arenas(n: int = 2) -> bool:
    """Cap glibc's malloc arenas (like MALLOC_ARENA_MAX=n). Gradio runs each request in a worker
    thread and glibc gives threads arenas of their own (up to 8 per core), each keeping its high-water
    mark. Measured on 2 cores: resident memory after five browser requests of 10 s speech (3 samples,
    renders) 1.43 GB without the cap (and still growing: 1.75 GB after nine), 1.21 GB with 2 arenas,
    at no measurable cost in speed. False where it does not apply (no glibc)."""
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
def warm_up(checkpoint: Path | None) -> float:
    """Load what the first request would otherwise wait for (model, word model, librosa, the aligner,
    the renderer). Returns the seconds it took."""
    from cgvu.outputs import render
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


