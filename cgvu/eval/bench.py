"""``python -m cgvu bench``: the speed of every pipeline stage, as real-time factors.

For 10 s and 60 s of synthesized speech (espeak-ng, ``cgvu.speech.tts``) and 1 and 4 samples, and
20 s with 3 samples (the app's typical request, :data:`CASES`), it times
feature extraction, forced alignment (with the recogniser's check that the text matches the speech),
generation, BVH writing (20 fps, and resampled to 60 fps) and rendering, each run once after a
warm-up, and prints ``speech seconds / stage seconds`` (RTF; above 1 is faster than real time).
Generation's RTF counts the whole autoregressive rollout, smoothing and forward kinematics, with
the text check hearing its first window on the other core meanwhile; ``generation_no_check`` is
the same generation again without the check (the sampling alone, the same poses).
Per clip it also times Whisper recognition of the whole clip (what happens when no text is given)
and the text check alone.

Per case it also writes every sample's GLB (``glb``) and times the app's order of work, from the
request until every sample's GLB is written (``viewers``: when the app's 3D viewers can show them).
``--glb`` (:func:`run_glb_bench`) times the GLB output alone: 60 s x 4 samples, and 20 s x 3
samples until the viewers.

``--training CORPUS`` (:func:`run_training_bench`) measures training instead: steps of the paper's
teacher forcing and of the default's scheduled sampling (frame by frame, and in parallel passes),
on one and on two threads, as training frames per second.

``--load`` (:func:`run_load_bench`) measures the app instead: a real app process, one rendered
3-sample request of 20 s speech on the idle app (when its videos appear), then 3 clients x 10
requests at once (``cgvu.eval.load``: latency p50/p95, resident memory, every answer checked
against the library, request folders left).
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from cgvu.outputs import render_outputs, write_outputs
from cgvu.pipeline import GenerationRequest, Pipeline, motion_at_rate
from cgvu.speech import audio

PARAGRAPH = (
    "so when we talk about the future of this city we have to think about everyone who lives here "
    "the people who build it every day the ones who teach our children and the ones who keep us safe "
    "I want you to imagine a place where every street is open and every voice is heard "
)


def speech(duration_s: float, folder: Path) -> tuple[Path, str]:
    """A WAV of exactly ``duration_s`` seconds of espeak-ng speech and its text."""
    from cgvu.speech.tts import TRAIN_VOICES, synthesize

    words = PARAGRAPH.split()
    text, y = [], np.zeros(0, np.float32)
    k = 0
    while len(y) < duration_s * audio.SAMPLE_RATE:
        sentence = " ".join(words[(k * 12) % len(words) : (k * 12) % len(words) + 12])
        y = np.concatenate([y, synthesize(sentence, TRAIN_VOICES[0]), np.zeros(audio.SAMPLE_RATE // 4, np.float32)])
        text.append(sentence)
        k += 1
    n = int(duration_s * audio.SAMPLE_RATE)
    path = folder / f"speech_{int(duration_s)}s.wav"
    audio.write_wav(path, y[:n])
    # words past the cut are dropped: keep the text of whole sentences inside the clip only
    return path, " ".join(text[:-1]) if len(text) > 1 else text[0]


# (speech seconds, samples): short and long speech with one and four samples, and the app's
# typical request (20 s, 3 samples, whose render is the one users wait for)
CASES = ((10.0, 1), (10.0, 4), (20.0, 3), (60.0, 1), (60.0, 4))


def run_bench(checkpoint=None, render: bool = True, out: Path | None = None, cases=CASES) -> list[dict]:
    """Time generation (and rendering) per speech length and sample count in ``cases``; prints and returns the rows.
    Times are seconds and real-time factors (speech seconds per second); ``out``: also written as JSON."""
    rows = []
    pipe = Pipeline(checkpoint)
    durations = sorted({d for d, _ in cases})
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        clips = {d: speech(d, tmp) for d in durations}
        # warm-up: librosa/numba, BERT, pocketsphinx and the GL context are loaded once per process
        warm = pipe.generate(GenerationRequest(audio=clips[durations[0]][0], text=clips[durations[0]][1], samples=1))
        if render:
            render_outputs(warm, tmp / "warm")
        from cgvu.speech import asr
        from cgvu.speech.align import check_text, force_align

        for d in durations:
            wav, text = clips[d]
            y = audio.load(wav)
            r0 = time.perf_counter()
            heard = asr.recognise(y)
            recognition_s = time.perf_counter() - r0
            wer = asr.word_error_rate(text.split(), [w.word for w in heard])
            aligned = force_align(y, audio.SAMPLE_RATE, text)
            r0 = time.perf_counter()
            check_text(y, audio.SAMPLE_RATE, aligned or heard)
            check_s = time.perf_counter() - r0
            for n in (n for dc, n in cases if dc == d):
                r0 = time.perf_counter()  # the app's order of work: generate, then BVH and GLB files, then answer
                res = pipe.generate(GenerationRequest(audio=wav, text=text, samples=n, seed=0))
                t = dict(res.timings_s)
                written = write_outputs(res, tmp / f"out_{d}_{n}", render=False, glb=True)["timings_s"]
                t["viewers"] = time.perf_counter() - r0  # until every sample's GLB is there (the 3D viewers)
                t["export"], t["glb"] = written["export"], written["glb"]
                r0 = time.perf_counter()  # what GenerationRequest(fps=60) adds to the generation stage
                for smp in res.samples:
                    motion_at_rate(pipe.model.skeleton, *pipe.model.codec.decode(smp.pose), 60)
                t["resample_60fps"] = time.perf_counter() - r0
                # the same generation without the text check, which otherwise hears its first window
                # on the other core meanwhile: what the sampling alone takes (same seed, same poses)
                alone = pipe.generate(GenerationRequest(audio=wav, text=text, samples=n, seed=0, check_text=False))
                t["generation_no_check"] = alone.timings_s["generation"]
                if render:
                    r0 = time.perf_counter()
                    (tmp / f"r_{d}_{n}").mkdir()
                    render_outputs(res, tmp / f"r_{d}_{n}")
                    t["render"] = time.perf_counter() - r0
                row = {
                    "speech_s": d,
                    "samples": n,
                    "words_source": res.words_source,
                    **{f"{k}_s": round(v, 3) for k, v in t.items()},
                    **{f"{k}_rtf": round(d / v, 1) if v > 0 else None for k, v in t.items() if k != "load"},
                }
                # what the user waits for: the text check runs beside the other stages (only its wait
                # counts), the 60 fps resampling is an extra figure, rendering has its own column
                extra = ("load", "render", "text_check", "resample_60fps", "generation_no_check", "glb", "viewers")
                total = sum(v for k, v in t.items() if k not in extra)
                row["total_without_render_rtf"] = round(d / total, 1)
                row.update(
                    recognition_s=round(recognition_s, 3),
                    recognition_rtf=round(d / recognition_s, 1),
                    recognition_wer=round(wer, 3),
                    text_check_s=round(check_s, 3),
                )
                rows.append(row)
                print(_line(row), flush=True)
    meta = {"cpu_count": os.cpu_count(), "load_average": os.getloadavg(), "checkpoint": str(pipe.model.path)}
    print(json.dumps(meta))
    print(speed_table(rows))
    if out is not None:
        Path(out).write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    return rows


def run_glb_bench(checkpoint=None, out: Path | None = None, rounds: int = 3) -> dict:
    """The GLB output alone (``bench --glb``): writing the GLB files of 60 s x 4 samples (at 20 and at
    60 fps), and, for 20 s of speech and 3 samples in the app's order of work (generation with its
    text check, then the BVH, GLB and states files), the time from the request until every sample's
    GLB is written, i.e. until the app answers with the 3D viewers. Each is timed ``rounds`` times
    after a warm-up; the best and the median are reported (the machine's own noise only slows a
    round down)."""
    from cgvu.outputs.write import write_glbs

    pipe = Pipeline(checkpoint)
    res: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        wav, text = speech(20.0, tmp)
        long_wav, long_text = speech(60.0, tmp)
        pipe.generate(GenerationRequest(audio=wav, text=text, samples=1))  # warm-up (models, numba, aligner)
        for fps in (20, 60):
            long = pipe.generate(GenerationRequest(audio=long_wav, text=long_text, samples=4, fps=fps, check_text=False))
            write_glbs(long, tmp)  # warm-up
            times = []
            for k in range(rounds):
                (tmp / f"glb_{fps}_{k}").mkdir()
                r0 = time.perf_counter()
                files = write_glbs(long, tmp / f"glb_{fps}_{k}")
                times.append(time.perf_counter() - r0)
            res[f"glb_60s_4_samples_{fps}fps_s"] = {"best": round(min(times), 3), "median": round(float(np.median(times)), 3)}
            res[f"glb_60s_4_samples_{fps}fps_mb"] = round(sum(f.stat().st_size for f in files) / 1e6, 2)
        times, first = [], []
        for k in range(rounds + 1):
            r0 = time.perf_counter()
            result = pipe.generate(GenerationRequest(audio=wav, text=text, samples=3, seed=k))
            written = write_outputs(result, tmp / f"viewers_{k}", render=False, glb=True)["timings_s"]
            if k:  # the first round warms up
                times.append(time.perf_counter() - r0)
                first.append(written["glb"])
        res["viewers_20s_3_samples_s"] = {"best": round(min(times), 3), "median": round(float(np.median(times)), 3)}
        res["glb_20s_3_samples_s"] = {"best": round(min(first), 3), "median": round(float(np.median(first)), 3)}
        res["viewers_20s_3_samples_stages_s"] = {k: round(v, 3) for k, v in written.items()}  # the last round
    res["meta"] = {"cpu_count": os.cpu_count(), "load_average": os.getloadavg(), "checkpoint": str(pipe.model.path)}
    for k, v in res.items():
        print(f"{k}: {v}", flush=True)
    if out is not None:
        Path(out).write_text(json.dumps(res, indent=2))
    return res


# (label, configuration, overrides, scheduled-sampling probability of the step); the ratios are
# against BASELINE_MODE on one thread
TRAINING_MODES = (
    ("teacher forcing (paper)", "paper", (), 0.0),
    # the baseline: the autoregressive recipe (an earlier default) without its parallel passes
    ("scheduled sampling, frame by frame", "autoregressive", ("train.sched_sampling_passes=0",), 0.5),
    ("scheduled sampling, 1 parallel pass", "autoregressive", ("train.sched_sampling_passes=1",), 0.5),
    ("scheduled sampling, 2 parallel passes (autoregressive)", "autoregressive", (), 0.5),
    ("2 parallel passes, fused AdamW", "autoregressive", ("train.sched_sampling_passes=2", "train.fused_optimizer=true"), 0.5),
    ("2 parallel passes, bfloat16 products", "autoregressive", ("train.sched_sampling_passes=2", "train.bf16=true"), 0.5),
    # the speech-driven default: no past poses, so no scheduled sampling; the window in one batch
    ("speech-driven, no past poses (default)", "default", (), 0.0),
    ("teacher forcing (paper), bfloat16 products", "paper", ("train.bf16=true",), 0.0),
)
BASELINE_MODE = "scheduled sampling, frame by frame"


def run_training_bench(
    corpus, cache_dir=None, out: Path | None = None, threads=(1, 2), steps: int = 8, rounds: int = 3, modes=TRAINING_MODES
) -> list[dict]:
    """Training frames per second (``batch_size x rollout`` frames a step) of each mode in
    :data:`TRAINING_MODES` at each thread count: every round times ``steps`` steps of every
    (mode, threads) in turn, after one warm-up step; the best round counts (the machine's own
    noise only slows a round down). ``ratio`` is against :data:`BASELINE_MODE` (frame-by-frame
    scheduled sampling, the autoregressive recipe before its parallel passes) on one thread. The step
    is what ``cgvu train`` runs (``Trainer.step``) on ``corpus``'s features, its validation and
    checkpoints left out. On a CPU without a bfloat16 matrix unit the bfloat16 modes are not timed
    (torch emulates the products: about 40-70x slower on an AVX2 CPU, measured): their rows say
    ``skipped`` and why."""
    import torch

    from cgvu import train as train_module
    from cgvu.config import preset
    from cgvu.features import preprocess
    from cgvu.train import Trainer

    fs = preprocess(corpus, cache_dir, progress=False)
    before = torch.get_num_threads()
    trainers, skipped = {}, {}
    has_bf16 = train_module.native_bf16()  # looked up through the module: tests replace it
    for label, name, overrides, p in modes:
        cfg = preset(name).with_overrides(list(overrides))
        if cfg.train.bf16 and not has_bf16:
            skipped[label] = "this CPU has no bfloat16 matrix unit (AMX / AVX-512-BF16): torch would emulate it, far slower"
            continue
        trainers[label] = (Trainer(fs, cfg, None, {}), p, cfg.train.batch_size * cfg.train.rollout)
    best: dict[tuple[str, int], float] = {}
    try:
        for _ in range(rounds):
            for k in threads:
                torch.set_num_threads(k)
                for label, (tr, p, frames) in trainers.items():
                    tr.step(0.5, p)
                    t0 = time.perf_counter()
                    for _ in range(steps):
                        tr.step(0.5, p)
                    sec = (time.perf_counter() - t0) / steps
                    best[label, k] = min(sec, best.get((label, k), float("inf")))
    finally:
        torch.set_num_threads(before)
    if BASELINE_MODE not in trainers or 1 not in threads:
        raise ValueError(f"the training bench needs the mode {BASELINE_MODE!r} on 1 thread (its ratios are against it)")
    base = trainers[BASELINE_MODE][2] / best[BASELINE_MODE, 1]
    rows = []
    for label, *_ in modes:
        if label in skipped:
            rows += [{"mode": label, "threads": k, "skipped": skipped[label]} for k in threads]
            print(f"{label:46s} skipped: {skipped[label]}")
            continue
        frames = trainers[label][2]
        for k in threads:
            fps = frames / best[label, k]
            row = {"mode": label, "threads": k, "step_ms": round(1000 * best[label, k], 1), "frames_per_s": round(fps)}
            row["ratio"] = round(fps / base, 2)
            rows.append(row)
            ms, n = row["step_ms"], row["frames_per_s"]
            print(f"{label:46s} {k} thread(s): {ms:7.1f} ms a step, {n:6d} frames/s ({row['ratio']:.2f}x)")
    meta = {"cpu_count": os.cpu_count(), "load_average": os.getloadavg(), "corpus": str(corpus), "steps": steps, "rounds": rounds}
    print(json.dumps(meta))
    if out is not None:
        Path(out).write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    return rows


def run_load_bench(
    checkpoint=None, clients: int = 3, requests: int = 10, out: Path | None = None, durations=(10.0, 15.0, 20.0)
) -> dict:
    """The app under load (cgvu.eval.load): a real app process, ``clients`` x ``requests``
    requests of ``durations`` seconds of speech, 2 samples each, render on every other request."""
    from cgvu import paths
    from cgvu.eval.load import app_under_load

    checkpoint = Path(checkpoint) if checkpoint is not None else paths.DEFAULT_CHECKPOINT
    with tempfile.TemporaryDirectory() as tmp:
        clips = [speech(d, Path(tmp)) for d in durations]
        res = app_under_load(checkpoint, clips, clients=clients, requests=requests, single=clips[-1])
    res["speech_s"] = list(durations)
    res["meta"] = {"cpu_count": os.cpu_count(), "load_average": os.getloadavg(), "checkpoint": str(checkpoint)}
    print(
        f"app under load: {res['clients']} clients x {res['requests'] // max(res['clients'], 1)} requests, "
        f"{res['answered']} answered, {len(res['errors'])} errors, {len(res['wrong'])} wrong; latency p50 "
        f"{res['latency_p50_s']} s, p95 {res['latency_p95_s']} s; resident memory peak {res['rss_peak_mb']} MB "
        f"(with ffmpeg {res['rss_peak_with_children_mb']} MB); request folders {res['request_folders_made']} made, "
        f"{res['request_folders_left']} left",
        flush=True,
    )
    if res.get("one_request_3_samples"):
        one = res["one_request_3_samples"]
        print(
            f"one request alone ({durations[-1]:.0f} s speech, 3 samples, render): BVH files after "
            f"{one.get('first_result')} s, videos after {one.get('first_video')} s, all done after {one.get('total')} s",
            flush=True,
        )
    print(json.dumps(res))
    if out is not None:
        Path(out).write_text(json.dumps(res, indent=2))
    return res


# the README's speed table: (column, key of the row's real-time factor)
SPEED_COLUMNS = (
    ("features", "features_rtf"),
    ("alignment", "alignment_rtf"),
    ("text check (beside)", "text_check_rtf"),
    ("generation", "generation_rtf"),
    ("generation, no text check", "generation_no_check_rtf"),
    ("BVH export", "export_rtf"),
    ("GLB export", "glb_rtf"),
    ("60 fps resampling", "resample_60fps_rtf"),
    ("render", "render_rtf"),
    ("recognition (no text)", "recognition_rtf"),
    ("all but render", "total_without_render_rtf"),
)
# a stage that runs beside the others: its cell also says how long the generation waited for it
_WAITED = {"text_check_rtf": "text_check_wait_s"}


def speed_table(rows: list[dict]) -> str:
    """The rows of :func:`run_bench` as the README's Markdown speed table: real-time factors
    (speech seconds / stage seconds); the text check runs beside the other stages, so its cell
    also says how long the generation waited for it. A stage that was not timed (``--no-render``)
    reads "-"."""

    def cell(row: dict, key: str) -> str:
        v, waited = row.get(key), row.get(_WAITED.get(key, ""))
        if v is None:
            return "-"
        return f"{v:g}x" if waited is None else f"{v:g}x (waited {waited:.2f} s)"

    head = "| speech | samples | " + " | ".join(c for c, _ in SPEED_COLUMNS) + " |"
    lines = [head, "|---|---|" + "---|" * len(SPEED_COLUMNS)]
    for r in rows:
        cells = [cell(r, key) for _, key in SPEED_COLUMNS]
        lines.append(f"| {r['speech_s']:g} s | {r['samples']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _line(row: dict) -> str:
    stages = ["features", "alignment", "generation", "generation_no_check", "export", "glb", "viewers", "resample_60fps"]
    stages += ["render", "recognition"]
    parts = [f"{row['speech_s']:>4.0f} s speech, {row['samples']} sample(s):"]
    for s in stages:
        if f"{s}_s" in row:
            parts.append(f"{s} {row[f'{s}_s']:.2f} s ({row.get(f'{s}_rtf')}x)")
    parts.append(f"all but render {row['total_without_render_rtf']}x real time")
    return "  ".join(parts)
