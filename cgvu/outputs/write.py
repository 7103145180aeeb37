"""One generation's files: BVH per sample, states.npz, result.json, and the renders (videos with the
speech, state heatmaps, wrist trajectories). The CLI writes them in one call (``write_outputs``);
the app streams them piece by piece with the same functions (``write_outputs`` without renders,
then ``render_sample_videos``, ``render_heatmaps``, ``render_wrists``, ``finish_outputs``), so both
give the same files.

    out_dir/sample_<k>.bvh       the sampled motion, at the requested frame rate (on the rig, if any)
    out_dir/sample_<k>.glb       (glb) the same motion as an animated glTF 2.0 binary (cgvu.outputs.gltf)
    out_dir/states.npz           alpha (S, M, T, K), fps, words (JSON)
    out_dir/result.json          GenerationResult.summary() + file names, renders and timings
    out_dir/sample_<k>.mp4       (renders) each sample with the speech muxed in
    out_dir/side_by_side.mp4     (renders, several samples) all samples in one video
    out_dir/states_sample_<k>.png, wrists.png   (renders) heatmaps and wrist trajectories
"""

from __future__ import annotations

import json
import os
import re
import shutil
import threading
import time
import zipfile
from pathlib import Path

import numpy as np

from cgvu import bvh
from cgvu.io import atomic_write_text

ZIP_NAME = "cgvu_result.zip"
RENDER_LOCK = threading.Lock()  # one offscreen VTK render at a time in this process
# the files a result folder may hold (the module docstring's list): a folder holding only these and
# a result.json written by cgvu is a previous result, which a new one may replace
_OUTPUT_FILE = re.compile(
    r"sample_\d+\.(bvh|glb|mp4)|states_sample_\d+\.png|side_by_side\.mp4|wrists\.png|states\.npz|result\.json|speech\.wav"
)


def check_out_dir(out_dir: str | os.PathLike) -> Path:
    """``out_dir`` resolved, if a result may be written there: it does not exist, is empty, or holds
    a previous cgvu result and nothing else (which the new one replaces). Raises FileExistsError
    otherwise, before any work is done, so that no folder of the user's is ever deleted."""
    out = Path(out_dir).expanduser().resolve()
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out} is a file, not a folder; choose another --out")
    if out == Path.cwd().resolve() or out in Path.cwd().resolve().parents:
        raise FileExistsError(f"{out} is the current folder or holds it; choose a new folder for --out")
    names = [p.name for p in out.iterdir()] if out.exists() else []
    if not names:
        return out
    foreign = sorted(n for n in names if not _OUTPUT_FILE.fullmatch(n))
    if foreign:
        why = "it holds files cgvu did not write: " + ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
    elif not _is_cgvu_result(out / "result.json"):
        why = "its result.json is not cgvu's"
    else:
        return out
    raise FileExistsError(
        f"{out} is not empty and is not a previous cgvu result ({why}); choose another --out "
        "(a result replaces only a previous result)"
    )


def _is_cgvu_result(path: Path) -> bool:
    """``path`` is a result.json that write_outputs wrote (it names the samples and the states)."""
    try:
        previous = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return isinstance(previous, dict) and {"samples", "states"} <= previous.keys()


def write_outputs(result, out_dir: str | os.PathLike, render: bool = False, progress=None, glb: bool = False) -> dict:
    """Write BVH, (GLB), states.npz, (renders) and result.json into ``out_dir``; returns result.json's
    content. ``glb``: also each sample as an animated GLB (``summary["glb"]``, timed as "glb").

    Everything is written into a temporary sibling folder first and moved into place at the end, so
    a failure never leaves a half-written ``out_dir``. An existing ``out_dir`` must be empty or hold
    a previous cgvu result and nothing else (which is replaced; ``check_out_dir``)."""
    say = progress or (lambda f, msg: None)
    out_dir = check_out_dir(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_dir.parent / f".{out_dir.name}.partial-{os.getpid()}-{time.monotonic_ns()}"
    tmp.mkdir()
    timings = dict(result.timings_s)  # the result stays as the pipeline made it; these are the files'
    try:
        summary = result.summary()
        t = time.perf_counter()
        names = []
        for k, s in enumerate(result.samples, 1):
            name = f"sample_{k}.bvh"
            bvh.write(s.motion, tmp / name, decimals=6)
            names.append(name)
        alpha = np.stack([s.alpha for s in result.samples])  # (S, M, T, K)
        np.savez_compressed(
            tmp / "states.npz", alpha=alpha, fps=np.array(result.fps), words=np.array(json.dumps(summary["words"]))
        )
        summary["samples"] = names
        summary["states"] = "states.npz"
        timings["export"] = time.perf_counter() - t
        if glb:
            t = time.perf_counter()
            summary["glb"] = [p.name for p in write_glbs(result, tmp)]
            timings["glb"] = time.perf_counter() - t
        if render:
            say(0.6, "rendering")
            t = time.perf_counter()
            summary["renders"] = render_outputs(result, tmp, progress=say)
            timings["render"] = time.perf_counter() - t
        else:
            timings["render"] = 0.0
        summary["timings_s"] = {k: round(v, 4) for k, v in timings.items()}
        (tmp / "result.json").write_text(json.dumps(summary, indent=2))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _put_in_place(tmp, out_dir)
    return summary


def _put_in_place(tmp: Path, out_dir: Path) -> None:
    """Move the finished result ``tmp`` to ``out_dir``. ``out_dir`` is checked again first (a render
    takes minutes; a file added meanwhile is the user's): refused, the new result stays, renamed
    beside it, and the error says where. A previous result is moved aside before the new one moves
    in and deleted only after, so a crash in between loses neither (the previous one is put back)."""
    try:
        check_out_dir(out_dir)
    except FileExistsError as e:
        kept = out_dir.parent / f"{out_dir.name}.new-{time.strftime('%Y%m%d-%H%M%S')}-{time.monotonic_ns() % 10**6:06d}"
        os.replace(tmp, kept)
        raise FileExistsError(f"{e}; the new result is in {kept}") from None
    old = None
    if out_dir.exists():
        old = out_dir.parent / f".{out_dir.name}.old-{os.getpid()}-{time.monotonic_ns()}"
        os.replace(out_dir, old)
    try:
        os.replace(tmp, out_dir)
    except BaseException:
        if old is not None:
            os.replace(old, out_dir)
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_glbs(result, folder: Path) -> list[Path]:
    """Every sample's motion as an animated GLB, ``sample_<k>.glb`` beside its BVH (cgvu.outputs.gltf)."""
    from cgvu.outputs import gltf

    if not result.samples:
        return []
    frame = gltf.scene_frame(result.samples[0].motion.skeleton)  # units and up axis: one skeleton for all
    return [gltf.write_glb(s.motion, folder / f"sample_{k}.glb", frame=frame) for k, s in enumerate(result.samples, 1)]


def render_outputs(result, folder: Path, progress=None) -> dict:
    """Per-sample MP4s with the speech, a side-by-side MP4 (several samples), the state heatmaps and
    the wrist-trajectory picture, into ``folder``. Returns their file names (result.json's "renders")."""
    from concurrent.futures import ThreadPoolExecutor

    say = progress or (lambda f, msg: None)
    S = len(result.samples)
    say(0.6, f"rendering {S} sample video(s) and the state heatmaps")
    # The pictures are drawn in a thread beside the videos: the video render leaves part of the two
    # cores idle (its drawing waits on the encoders and back), and matplotlib fills some of it. 20 s
    # of 3 samples (pictures alone 1.7-2.2 s), paired runs: 0.4 s faster on average, in 5 of 6.
    with ThreadPoolExecutor(1, thread_name_prefix="cgvu-pictures") as pool:
        pictures = pool.submit(lambda: (render_heatmaps(result, folder), render_wrists(result, folder)))
        videos = render_sample_videos(result, folder)  # (if it fails, leaving the pool waits for the pictures)
        heatmaps, wrists = pictures.result()  # raises what drawing them raised
    out = {"videos": [p.name for p in videos[:S]], "heatmaps": [p.name for p in heatmaps], "trajectories": wrists.name}
    if S > 1:
        out["side_by_side"] = videos[-1].name
    return out


def speech_file(result, folder: Path) -> Path:
    """The speech to mux into the videos: the user's file, or (speech given as an array) a 16 kHz WAV
    of it written into ``folder``."""
    if result.audio_path is not None:
        return Path(result.audio_path)
    from cgvu.speech import audio

    p = folder / "speech.wav"
    if not p.is_file():
        audio.write_wav(p, result.speech, audio.SAMPLE_RATE)
    return p


def render_heatmap(result, k: int, folder: Path, title: str | None = None) -> Path:
    """State heatmap of sample ``k`` (1-based): ``states_sample_<k>.png``."""
    from cgvu.outputs import plots

    return plots.state_heatmaps(
        result.samples[k - 1].alpha,
        result.words,
        result.fps,
        folder / f"states_sample_{k}.png",
        title=title or f"state selection, sample {k}",
    )


def render_heatmaps(result, folder: Path) -> list[Path]:
    """Every sample's state heatmap (``states_sample_<k>.png``), laid out once for all of them."""
    from cgvu.outputs import plots

    S = len(result.samples)
    return plots.state_heatmaps_many(
        [s.alpha for s in result.samples],
        result.words,
        result.fps,
        [folder / f"states_sample_{k}.png" for k in range(1, S + 1)],
        [f"state selection, sample {k}" for k in range(1, S + 1)],
    )


def render_sample_videos(result, folder: Path) -> list[Path]:
    """Every sample's MP4 (sample_k.mp4) and, for several samples, side_by_side.mp4, in one rendering
    pass (about half the time of rendering them one by one). Returns the sample videos, then the
    side-by-side."""
    from cgvu.outputs import render

    S = len(result.samples)
    with RENDER_LOCK:
        return render.render_samples(
            [s.positions for s in result.samples],
            result.model.skeleton.parents,
            [folder / f"sample_{k}.mp4" for k in range(1, S + 1)],
            side_by_side_path=folder / "side_by_side.mp4" if S > 1 else None,
            fps=result.fps,
            audio_path=speech_file(result, folder),
        )


def render_side_by_side(result, folder: Path, labels=None, name: str = "side_by_side.mp4", samples=None) -> Path:
    """``samples`` (default: all of ``result``'s) side by side in one MP4 with the speech."""
    from cgvu.outputs import render

    samples = result.samples if samples is None else samples
    with RENDER_LOCK:
        return render.render_side_by_side(
            [s.positions for s in samples],
            result.model.skeleton.parents,
            folder / name,
            fps=result.fps,
            audio_path=speech_file(result, folder),
            labels=labels,
        )


def render_wrists(result, folder: Path) -> Path:
    """Both wrists' trajectories of every sample: ``wrists.png``."""
    from cgvu.outputs import plots

    return plots.wrist_trajectories(
        np.stack([s.positions for s in result.samples]),
        result.model.skeleton.names,
        folder / "wrists.png",
        title="wrist trajectories",
    )


def finish_outputs(folder: Path, summary: dict, renders: dict, timings: dict) -> tuple[Path, dict]:
    """Rewrite result.json with the renders and the final ``timings`` (seconds by stage) and zip the
    whole folder (beside it, ``ZIP_NAME``). Returns the zip and the final result.json content."""
    summary = {**summary, "timings_s": {k: round(v, 4) for k, v in timings.items()}}
    if renders:
        summary["renders"] = renders
    atomic_write_text(folder / "result.json", json.dumps(summary, indent=2))
    zip_path = folder.parent / ZIP_NAME
    with zipfile.ZipFile(zip_path, "w", zipfile.ZIP_DEFLATED) as z:
        for p in sorted(folder.iterdir()):
            if p.is_file() and not p.name.startswith("."):
                z.write(p, p.name)
    return zip_path, summary


def generate_to_dir(req, out_dir: str | os.PathLike, progress=None, prealigned=None, glb: bool = False) -> dict:
    """The CLI's ``generate``: run the pipeline and write every output (see write_outputs; ``glb``:
    the GLB files too); ``prealigned`` as ``Pipeline.generate``'s."""
    from cgvu.pipeline import Pipeline

    check_out_dir(out_dir)  # before the model loads and the speech is read: a bad --out fails at once
    # the aligner is built only if the pipeline aligns after all (the child failed or does not match)
    result = Pipeline(req.checkpoint, preload_aligner=prealigned is None).generate(req, progress, prealigned=prealigned)
    return write_outputs(result, out_dir, render=req.render, progress=progress, glb=glb)
