"""Speech (+ words) -> several sampled gestures: the one pipeline the CLI, the app and the notebook call.

    Pipeline(checkpoint).generate(request) -> GenerationResult      (in memory, nothing written)

Inference only: speech comes in as a file or as an array (``GenerationRequest.audio``, with
``sample_rate``), words as text, a transcript file or a list of ``Word``; the result stays in memory.
Files are read here at the edge (speech, transcript, rig) and written elsewhere: ``cgvu.outputs``
(``write_outputs`` for BVH, states, renders and result.json; ``generate_to_dir`` for the CLI).

Sampling: all samples are drawn in one batch, autoregressively, for exactly as many frames as the
speech lasts at 20 fps (``cgvu.timeline.n_frames``), starting from the training data's start pose.
Sample ``k`` draws its Gumbel noise from its own ``torch.Generator`` seeded with (seed, k), so the
same inputs and seed give byte-identical files, and sample 1 gets the same noise however many
samples are asked for (its output still differs slightly: batched float rounding, ~1e-7, grows
over an autoregressive rollout).

Post-processing (paper eq. 11): a symmetric 3-tap temporal average over frames t-1, t, t+1 applied,
as the paper prints it, to the frames at fixed spacing t = 2, 4, 6, ... (counted from 1; the
others keep the network's output), on the 6D rotations and root offset before Gram-Schmidt
re-orthonormalisation. Decision: the printed weights sum to 1.5, which would scale every smoothed
pose by 1.5; we normalise them to sum to 1, weights (0.25, 0.5, 0.25) (edges repeat the end frame).
``ModelConfig.smoothing`` = "every_frame" (a switch) smooths every frame; "none" none.

Output frame rate: the model runs at 20 fps; ``GenerationRequest.fps`` (30 or 60 for most engines
and Blender scenes) writes the BVH files at that rate, resampled from the smoothed 20 fps result by
per-joint quaternion slerp (root linearly, ``cgvu.skeleton.resample_pose``) to
``round(n_frames * fps / 20)`` frames, so the file lasts as long as the speech. States, heatmaps,
positions and renders stay at 20 fps, the model's own rate.
"""

from __future__ import annotations

import logging
import os
import re
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np
import torch

from cgvu import bvh, paths, timeline
from cgvu.checkpoint import CheckpointError, LoadedModel, load
from cgvu.config import MAX_OUTPUT_FPS, MAX_SAMPLES, MAX_SEED, MAX_SMOOTHING_WEIGHT, SMOOTHING_MODES, TEMPERATURE_RANGE
from cgvu.errors import UserError
from cgvu.model import Draws, Speech, effective_noise_blend, selection_args
from cgvu.skeleton import forward_kinematics, pose_channels
from cgvu.speech import audio, prealign, text
from cgvu.speech.align import WordTiming, add_text_check, check_text, needs_text_check, preload_check, word_timings
from cgvu.speech.words import Word, read_transcript, validate
from cgvu.threads import one_torch_thread
from cgvu.timeline import FPS

log = logging.getLogger(__name__)

MAX_DURATION_S = 600.0  # 10 minutes (measured: 4 samples peak at 1.7 GB resident); longer input is refused
SMOOTHING_WEIGHT = 0.25  # eq. 11's neighbour weight, normalised: the kernel (0.25, 0.5, 0.25) (see the module docstring)


class GenerationError(UserError, ValueError):
    """Input the pipeline cannot generate from; the message says what to change."""


@dataclass(frozen=True)
class ForceState:
    """Force state ``state`` of SRRFC module ``module`` (both 0-based) from start_s to end_s."""

    module: int
    state: int
    start_s: float
    end_s: float


def parse_force_state(spec: str) -> ForceState:
    """CLI form ``MODULE:STATE:START_S-END_S`` with 1-based module and state, e.g. ``2:3:1.0-2.5``."""
    m = re.fullmatch(r"\s*(\d+):(\d+):([0-9.]+)-([0-9.]+)\s*", spec)
    if not m:
        raise GenerationError(f"--force-state takes MODULE:STATE:START_S-END_S (e.g. 2:3:1.0-2.5), got {spec!r}")
    mod, st, a, b = int(m.group(1)), int(m.group(2)), float(m.group(3)), float(m.group(4))
    if mod < 1 or st < 1:
        raise GenerationError(f"--force-state: module and state are counted from 1, got {spec!r}")
    return ForceState(mod - 1, st - 1, a, b)


@dataclass
class GenerationRequest:
    """What to generate: the speech, its text or timed words, the model, samples, seed, temperature and outputs."""

    audio: str | os.PathLike | np.ndarray  # a speech file, or samples (n,) or (n, channels) at sample_rate
    text: str | None = None
    transcript: str | os.PathLike | list[Word] | None = None  # GENEA JSON / TextGrid file, or timed words
    checkpoint: str | os.PathLike | None = None
    samples: int = 3
    seed: int = 0
    temperature: float | None = None
    force: list[ForceState] = field(default_factory=list)
    render: bool = False
    fps: float = FPS  # frame rate of the written BVH files (the model runs at 20 fps)
    target_skeleton: str | os.PathLike | bvh.Skeleton | None = None  # a rig (BVH file or Skeleton) to write on
    joint_map: str | os.PathLike | dict | None = None  # {part: joint name} (JSON file or dict) completing the rig's mapping
    check_text: bool = True  # listen to the speech and say when the given text does not match it
    sample_rate: int | None = None  # of ``audio`` when it is an array
    # the longest speech this request may give, checked once decoded (a server's own limit, e.g. the
    # app's CGVU_MAX_SPEECH_S, holds for every format, also those whose header tells no duration)
    max_duration_s: float = MAX_DURATION_S


@dataclass
class Sample:
    """One sampled gesture sequence: its motion, state choices alpha (M, T, K), positions (T, J, 3) in cm and poses (T, D)."""

    motion: bvh.Motion  # the checkpoint's skeleton (or the target rig) at the requested output rate
    alpha: np.ndarray  # (M, T, K) state selection per module and frame (20 fps, as everything below)
    positions: np.ndarray  # (T, J, 3) joint positions, cm
    pose: np.ndarray  # (T, D) raw pose vectors after smoothing


@dataclass(frozen=True)
class GenerationResult:
    """What ``Pipeline.generate`` made; nothing changes it afterwards (``timings_s`` is read-only:
    a writer keeps its own timings, e.g. ``write_outputs``'s summary)."""

    samples: list[Sample]
    words: list[Word]
    words_source: str
    words_note: str
    fps: int
    n_frames: int
    duration_s: float
    seed: int
    temperature: float
    timings_s: MappingProxyType  # seconds by stage
    audio_path: Path | None  # the speech file (None when the speech came as an array)
    model: LoadedModel
    force: list[ForceState]
    bvh_fps: float = FPS
    audio: audio.AudioReport | None = None  # what was done to the recording (channel, gain, notes)
    retarget: dict | None = None  # the rig written on and its joint mapping, when retargeted
    speech: np.ndarray | None = None  # (n,) float32 at 16 kHz: what the model heard (renders mux it in)

    def summary(self) -> dict:
        """The result without its arrays, as a JSON-able dict (the body of result.json); times in seconds."""
        return {
            "fps": self.fps,
            "n_frames": self.n_frames,
            "duration_s": round(self.duration_s, 4),
            "bvh_fps": self.bvh_fps,
            "bvh_frames": self.samples[0].motion.n_frames if self.samples else 0,
            "words": [{"word": w.word, "start_s": round(w.start_s, 3), "end_s": round(w.end_s, 3)} for w in self.words],
            "words_source": self.words_source,
            "words_note": self.words_note,
            "seed": self.seed,
            "temperature": self.temperature,
            "n_samples": len(self.samples),
            "force": [f.__dict__ for f in self.force],
            "audio": self.audio.to_dict() if self.audio else None,
            "retarget": self.retarget,
            "checkpoint": str(self.model.path) if self.model.path else None,
            "timings_s": {k: round(v, 4) for k, v in self.timings_s.items()},
        }


@dataclass(frozen=True)
class _Plan:
    """A request's checked settings: samples, temperature, BVH rate, the rig's retargeter or None."""

    samples: int
    temperature: float
    bvh_fps: float
    retarget: object | None


@dataclass(frozen=True)
class _Heard:
    """The speech as read: samples y (n,) at 16 kHz, its report, its frames, the forced states
    (S, T, M) or None, and the seconds reading it took."""

    y: np.ndarray
    report: audio.AudioReport
    n_frames: int
    force: torch.Tensor | None
    seconds: float


_MODELS: dict[tuple, LoadedModel] = {}  # in order of use, the most recent last
MAX_CACHED_MODELS = 3  # the app's picker may visit any number of models; memory holds this many


def load_model(checkpoint: str | os.PathLike | None = None) -> LoadedModel:
    """Load (and cache per process, the last MAX_CACHED_MODELS used) a model; the shipped default
    when ``checkpoint`` is None."""
    path = Path(checkpoint) if checkpoint else paths.DEFAULT_CHECKPOINT
    if not path.is_file():
        hint = " (the shipped default model is missing: reinstall or pass --checkpoint)" if checkpoint is None else ""
        raise CheckpointError(f"checkpoint not found: {path}{hint}")
    key = (str(path.resolve()), path.stat().st_mtime_ns)
    model = _MODELS.pop(key, None)
    if model is None:
        model = load(path)
        # a file rewritten (a training run writes model.pt every epoch) replaces its older copy
        for old in [k for k in _MODELS if k[0] == key[0]]:
            _MODELS.pop(old, None)
    _MODELS[key] = model  # the most recently used last
    while len(_MODELS) > MAX_CACHED_MODELS:
        _MODELS.pop(next(iter(_MODELS)))
    return model


def smooth(pose: np.ndarray, mode: str = "alternate", weight: float = SMOOTHING_WEIGHT, passes: int = 1) -> np.ndarray:
    """(..., T, D) -> the eq. 11 temporal average (see the module docstring), vectorised: the kernel
    (weight, 1 - 2 weight, weight) over frames t - 1, t, t + 1.
    "alternate": frames 2, 4, 6, ... (1-based; 0-based 1, 3, 5, ...) are averaged with their raw
    neighbours, the others kept; "every_frame": every frame; "none": a copy. ``passes``: the
    average applied that many times in a row (``model.smoothing_passes``; 1 as printed)."""
    if mode not in SMOOTHING_MODES:
        raise ValueError(f"smoothing must be one of {SMOOTHING_MODES}, got {mode!r}")
    if not 0.0 <= weight <= MAX_SMOOTHING_WEIGHT:
        raise ValueError(f"smoothing weight must be in [0, 1/3], got {weight}")
    if passes < 1:
        raise ValueError(f"smoothing passes must be >= 1, got {passes}")
    if mode == "none" or pose.shape[-2] < 3:
        return pose.copy()
    k = np.array([weight, 1.0 - 2.0 * weight, weight])
    for _ in range(passes):  # a few whole-array passes, not a per-frame loop
        pose = _smooth_once(pose, mode, k)
    return pose


def _smooth_once(pose: np.ndarray, mode: str, k: np.ndarray) -> np.ndarray:
    """One pass of eq. 11's kernel ``k`` (see :func:`smooth`), mode "alternate" or "every_frame"."""
    padded = np.concatenate([pose[..., :1, :], pose, pose[..., -1:, :]], axis=-2)  # padded[t + 1] = pose[t]
    if mode == "every_frame":
        return k[0] * padded[..., :-2, :] + k[1] * padded[..., 1:-1, :] + k[2] * padded[..., 2:, :]
    out = pose.copy()
    n = pose.shape[-2] // 2  # the frames 1, 3, 5, ... only (the same numbers, half the work)
    before, at, after = padded[..., 1 : 2 * n : 2, :], padded[..., 2 : 2 * n + 1 : 2, :], padded[..., 3 : 2 * n + 2 : 2, :]
    out[..., 1::2, :] = k[0] * before + k[1] * at + k[2] * after
    return out


class Pipeline:
    """Speech -> sampled gestures with one loaded model; see :meth:`generate`."""

    def __init__(self, checkpoint: str | os.PathLike | None = None, preload_aligner: bool = True):
        """Load the model, the word model (BERT) and the aligner: ``timings_s["load"]`` is all of it
        (once per process: later Pipelines reuse them, and their load is ~0). ``preload_aligner=False``
        leaves the aligner to be built when first used (0.1-0.2 s, then under ``alignment``): the CLI
        does so when a child process aligns the text (``cgvu.speech.prealign``)."""
        t = time.perf_counter()
        self.model = load_model(checkpoint)
        text.preload()
        if preload_aligner:
            from cgvu.speech import align

            align.preload()
        self.load_s = time.perf_counter() - t

    # -- inputs --------------------------------------------------------------------------------
    def _words(self, y: np.ndarray, req: GenerationRequest) -> WordTiming:
        sr = audio.SAMPLE_RATE
        if isinstance(req.transcript, (list, tuple)):
            words = validate(list(req.transcript), "the given words", duration_s=audio.duration_s(y, sr))
            return WordTiming(words, "given", f"{len(words)} timed words given")
        if req.transcript is not None:
            words = read_transcript(req.transcript)
            validate(words, str(req.transcript), duration_s=audio.duration_s(y, sr))
            return WordTiming(words, "given", f"{len(words)} timed words from {Path(req.transcript).name}")
        return word_timings(y, sr, text=req.text, check=False)  # the check runs beside the rest (generate)

    def speech_features(self, y: np.ndarray, words: list[Word], n_frames: int) -> tuple[np.ndarray, np.ndarray]:
        """Normalised, padded speech features: mel (n + F - 1, 27) and words (n + F - 1, 32; 64 with
        phrase features)."""
        m = self.model
        Fw = m.config.model.future_frames
        mel = m.norm.speech_mel(audio.log_mel(y, audio.SAMPLE_RATE)[:n_frames], m.config.model.mel_norm)
        if words:
            # One torch thread here too, always: torch's thread count is shared by the app's request
            # threads, and another request entering one_torch_thread changed it in the middle of
            # this forward pass, which changed the word features in the last bits and the poses by
            # up to 4e-5 (found by cgvu.eval.load: 2 of 4 app answers differed from the library's;
            # tests/test_fast_pipeline).
            with one_torch_thread():
                vecs = m.pca.transform(text.encode_words([w.word for w in words]))
        else:
            vecs = np.zeros((0, m.pca.components.shape[0]), np.float32)
        wf = text.frame_features(vecs, words, n_frames, FPS, phrases=m.config.model.phrase_features)
        return timeline.pad_speech(mel, wf, Fw, m.norm.silence_mel)

    def _check_forced_states(self, force: list[ForceState]) -> None:
        """Each forced state names a module and a state the model has, over a non-empty range."""
        mc = self.model.config.model
        if force and not mc.use_states:
            raise GenerationError("this model was trained without states (ablation); there is no state to force")
        for f in force:
            if not 0 <= f.module < mc.n_modules:
                raise GenerationError(f"module {f.module + 1} does not exist: the model has modules 1-{mc.n_modules}")
            if not 0 <= f.state < mc.n_states:
                raise GenerationError(f"state {f.state + 1} does not exist: each module has states 1-{mc.n_states}")
            if not f.end_s > f.start_s:
                raise GenerationError(f"forced state range {f.start_s}-{f.end_s} s is empty")

    def _force_tensor(self, force: list[ForceState], S: int, n_frames: int) -> torch.Tensor | None:
        """(S, n_frames, M) the forced state per module and frame, -1 where free (None without any);
        the modules and states were checked with the request (``_check``), a range that starts
        after the speech ends is refused here."""
        if not force:
            return None
        out = torch.full((S, n_frames, self.model.config.model.n_modules), -1, dtype=torch.long)
        for f in force:
            a, b = timeline.frame_span(f.start_s, f.end_s)
            a, b = max(0, a), min(n_frames, b)
            if a >= n_frames:
                raise GenerationError(
                    f"forced state range starts at {f.start_s} s, after the speech ends ({timeline.duration_s(n_frames):.2f} s)"
                )
            out[:, a:b, f.module] = f.state
        return out

    def _retargeter(self, req: GenerationRequest):
        """The Retargeter for ``req.target_skeleton`` (None without one); GenerationError for a rig
        that cannot be read or driven."""
        if req.target_skeleton is None:
            if req.joint_map is not None:
                raise GenerationError("a joint map needs a target skeleton (--target-skeleton RIG.bvh)")
            return None
        from cgvu.retarget import Retargeter, RetargetError, read_joint_map

        if isinstance(req.target_skeleton, bvh.Skeleton):
            rig, name = req.target_skeleton, "the given skeleton"
        else:
            path = Path(req.target_skeleton)
            if not path.is_file():
                raise GenerationError(f"target skeleton not found: {path}")
            rig, name = None, path.name
        try:
            rig = rig if rig is not None else bvh.read(path).skeleton
            jm = req.joint_map
            if jm is not None and not isinstance(jm, dict):
                jm = read_joint_map(jm)
            r = Retargeter(self.model.skeleton, rig, jm, target_name=name)
        except RetargetError as e:
            raise GenerationError(str(e)) from None
        r.fit_floor(self.model.codec.root_mean)
        return r

    # -- generation: check -> read speech -> timed words -> sample -> decode ----------------------
    def generate(self, req: GenerationRequest, progress=None, prealigned=None) -> GenerationResult:
        """Run the whole pipeline in memory. ``progress(fraction, message)`` is called per stage.
        ``prealigned``: a ``cgvu.speech.prealign.ChildAlignment`` of this request's speech file and
        text, started before this process loaded the model (the CLI does); its words are used when
        it aligned exactly this text to exactly the samples read here, else the text is aligned
        here as always. Then ``timings_s["alignment"]`` is what the wait for it took and
        ``alignment_in_child`` the child's own time."""
        say = progress or (lambda f, msg: None)
        plan = self._check(req)
        timings = {"load": self.load_s}
        say(0.02, "reading audio")
        heard = self._read_speech(req, plan, timings)
        say(0.1, "finding word timings")
        wt, checking, sampled = self._timed_words(req, heard, prealigned, timings)
        say(0.3, "computing speech features")
        t = time.perf_counter()
        mel, wf = self.speech_features(heard.y, wt.words, heard.n_frames)
        timings["features"] = time.perf_counter() - t + heard.seconds
        say(0.45, f"sampling {plan.samples} gesture(s)")
        t = time.perf_counter()
        poses, alphas = self._sample(req, plan, heard, mel, wf)
        samples = self._decode(plan, poses, alphas)
        timings["generation"] = time.perf_counter() - t  # rollout, smoothing, kinematics, BVH channels
        sampled.set()
        if checking is not None:
            self._finish_text_check(wt, checking, timings)
        return GenerationResult(
            samples=samples,
            words=wt.words,
            words_source=wt.source,
            words_note=wt.note,
            fps=FPS,
            n_frames=heard.n_frames,
            duration_s=timeline.duration_s(heard.n_frames),
            seed=int(req.seed),
            temperature=plan.temperature,
            timings_s=MappingProxyType(timings),
            audio_path=None if isinstance(req.audio, np.ndarray) else Path(req.audio),
            model=self.model,
            force=list(req.force),
            bvh_fps=int(plan.bvh_fps) if plan.bvh_fps.is_integer() else plan.bvh_fps,
            audio=heard.report,
            retarget=_retarget_summary(plan.retarget),
            speech=heard.y,
        )

    def _check(self, req: GenerationRequest) -> "_Plan":
        """Every setting of ``req`` checked before any work (GenerationError naming it): the sample
        count, the seed, the temperature, the output rate, the rig, the forced states' modules and
        states (their times are checked against the speech once it is read)."""
        cfg = self.model.config
        n = req.samples
        if isinstance(n, bool) or not isinstance(n, (int, float)) or not float(n).is_integer() or not 1 <= n <= MAX_SAMPLES:
            raise GenerationError(f"number of samples must be a whole number 1-{MAX_SAMPLES}, got {req.samples!r}")
        if isinstance(req.seed, bool) or not float(req.seed).is_integer() or not 0 <= req.seed <= MAX_SEED:
            raise GenerationError(f"the seed must be a whole number from 0 to {MAX_SEED}, got {req.seed!r}")
        temperature = float(req.temperature) if req.temperature is not None else cfg.sampling_temperature
        if not TEMPERATURE_RANGE[0] <= temperature <= TEMPERATURE_RANGE[1]:
            raise GenerationError(
                f"temperature must be between {TEMPERATURE_RANGE[0]:g} and {TEMPERATURE_RANGE[1]:g}, got {temperature}"
            )
        bvh_fps = float(req.fps)
        if not 1 <= bvh_fps <= MAX_OUTPUT_FPS:
            raise GenerationError(f"the output frame rate must be 1-{MAX_OUTPUT_FPS} fps, got {req.fps:g}")
        retarget = self._retargeter(req)  # a rig that cannot be driven fails here
        self._check_forced_states(list(req.force))
        return _Plan(int(n), temperature, bvh_fps, retarget)

    def _read_speech(self, req: GenerationRequest, plan: "_Plan", timings: dict) -> "_Heard":
        """The speech as the model hears it (mono, 16 kHz, prepared), its length checked, and the
        forced states as a (S, T, M) tensor against its frames."""
        mc = self.model.config.model
        t = time.perf_counter()
        y, report = self._speech(req)
        dur = audio.duration_s(y)
        min_s = timeline.duration_s(mc.future_frames)
        if dur < min_s:
            raise GenerationError(f"the speech lasts {dur:.2f} s; give at least {min_s:.1f} s (the model's window)")
        limit = min(float(req.max_duration_s), MAX_DURATION_S)
        if dur > limit:
            raise GenerationError(f"the speech lasts {dur:.0f} s; the limit is {limit:g} s (split longer recordings)")
        n_frames = timeline.n_frames(len(y), audio.SAMPLE_RATE)
        force = self._force_tensor(list(req.force), plan.samples, n_frames)  # before the words: a bad one costs nothing
        return _Heard(y, report, n_frames, force, time.perf_counter() - t)

    def _timed_words(self, req: GenerationRequest, heard: "_Heard", prealigned, timings: dict):
        """(WordTiming, the text check's future or None, the event that frees its second core).
        Listening for whether given text matches the speech (Whisper, ~1-2 s) runs in a thread beside
        features and sampling (CTranslate2 releases the GIL): it hears its first window on the core
        the sampling leaves free, and the rest two at a time once ``sampled`` is set (if the sampling
        fails, the check's one worker hears every window and ends)."""
        aligning = prealign.aligns_text(req.text, req.transcript)
        if req.check_text and aligning:
            # the check of aligned text listens with Whisper: its import and load (~0.7 s cold) run
            # beside the alignment, in the check's own thread, so the check starts at once after it
            _CHECKER.submit(preload_check)
        t = time.perf_counter()
        wt = None
        if prealigned is not None and aligning:
            wt = prealigned.result(heard.y, req.text)
            if wt is not None:
                timings["alignment_in_child"] = prealigned.seconds
        if wt is None:
            wt = self._words(heard.y, req)
        timings["alignment"] = time.perf_counter() - t
        checking, sampled = None, threading.Event()
        if req.check_text and needs_text_check(wt):
            checking = _CHECKER.submit(_timed, check_text, heard.y, audio.SAMPLE_RATE, wt.words, sampled)
        return wt, checking, sampled

    def _sample(self, req: GenerationRequest, plan: "_Plan", heard: "_Heard", mel, wf):
        """The generator's poses (S, T, D) and alphas (S, T, M, K), normalised, for one speech
        shared by the S samples: sample k draws its noise from seed * 1009 + k, on one thread."""
        m = self.model
        mc, S, n_frames = m.config.model, plan.samples, heard.n_frames
        gumbel = torch.stack([_sample_gumbel(req.seed, k, n_frames, mc) for k in range(S)])  # (S, T, M, K)
        past = torch.as_tensor(m.norm.pose(m.start_pose), dtype=torch.float32)[None, None].expand(S, mc.past_frames, -1)
        a_t = torch.as_tensor(mel)[None].expand(S, -1, -1)
        w_t = torch.as_tensor(wf)[None].expand(S, -1, -1)
        t_gumbel, scale = selection_args(mc, plan.temperature, m.config.train.temp_end)
        with torch.inference_mode(), one_torch_thread():
            draws = Draws(
                t_gumbel, gumbel if mc.use_states else None, None, scale, effective_noise_blend(mc), heard.force, mc.state_spread
            )
            return m.generator.sample(Speech(a_t, w_t), past.contiguous(), n_frames, draws)

    def _decode(self, plan: "_Plan", poses: torch.Tensor, alphas: torch.Tensor) -> list[Sample]:
        """Poses -> samples: eq. 11's smoothing, then per sample Gram-Schmidt, kinematics and the
        BVH channels (on the rig, at the output rate) over all frames and joints at once; two
        samples at a time, one per core (numpy releases the GIL; memory stays bounded for 10
        minutes x 8 samples)."""
        m, retarget, bvh_fps = self.model, plan.retarget, plan.bvh_fps
        mc = m.config.model
        raw = m.norm.pose_inv(poses.numpy().astype(np.float64))  # (S, T, D)
        raw = smooth(raw, mc.smoothing, mc.smoothing_weight, mc.smoothing_passes)
        out_sk = retarget.target if retarget else m.skeleton

        def kinematics(k: int):
            root, rot = m.codec.decode(raw[k])  # (T, 3), (T, J, 3, 3)
            pos = forward_kinematics(m.skeleton, root, rot)
            if retarget:
                root, rot = retarget(root, rot)
            if bvh_fps == FPS:
                return pos, bvh.Motion(out_sk, pose_channels(out_sk, root, rot, valid=True), 1.0 / FPS, decimals=6)
            return pos, motion_at_rate(out_sk, root, rot, bvh_fps)

        positions, motions = zip(*_KINEMATICS.map(kinematics, range(len(raw))))
        alpha = alphas.numpy().transpose(0, 2, 1, 3).astype(np.float32)  # (S, M, T, K)
        return [Sample(motions[s], alpha[s], positions[s], raw[s]) for s in range(len(raw))]

    @staticmethod
    def _finish_text_check(wt: WordTiming, checking, timings: dict) -> None:
        """Wait for the text check and add its note; a failed check is said, never fatal."""
        t = time.perf_counter()
        try:
            check, timings["text_check"] = checking.result()
            add_text_check(wt, check)
        except Exception as e:  # noqa: BLE001 - a courtesy: the gestures never depend on it
            log.warning("text check failed: %s", e)
            wt.note += f"; the text was not checked against the speech ({e})"
        timings["text_check_wait"] = time.perf_counter() - t  # what the check added to the wall time

    @staticmethod
    def _speech(req: GenerationRequest) -> tuple[np.ndarray, audio.AudioReport]:
        """The request's speech as mono float32 at 16 kHz, prepared (cgvu.speech.audio), and its report."""
        if isinstance(req.audio, np.ndarray):
            if not req.sample_rate:
                raise GenerationError("speech given as an array needs its sample_rate (samples per second)")
            return audio.prepare_speech(req.audio, int(req.sample_rate), audio.SAMPLE_RATE, source="the given speech")
        return audio.load_speech(req.audio, audio.SAMPLE_RATE)


def motion_at_rate(skeleton: bvh.Skeleton, root: np.ndarray, rot: np.ndarray, fps: float) -> bvh.Motion:
    """A 20 fps pose (T, 3), (T, J, 3, 3) as a Motion at ``fps`` lasting as long (module docstring)."""
    from cgvu.skeleton import pose_to_motion, resample_pose

    n_out = max(1, int(round(len(rot) * fps / FPS)))
    # the generator's rotations (Gram-Schmidt) and their slerp are proper rotations: scipy's checks
    # are skipped (the same angles; 60 s at 60 fps: about half the time)
    root, rot = resample_pose(root, rot, FPS, fps, n_out=n_out, valid=True)
    return pose_to_motion(skeleton, root, rot, 1.0 / fps, decimals=6, valid=True)


_CHECKER = ThreadPoolExecutor(max_workers=1, thread_name_prefix="cgvu-text-check")
_KINEMATICS = ThreadPoolExecutor(max_workers=2, thread_name_prefix="cgvu-kinematics")


def _retarget_summary(retarget) -> dict | None:
    """result.json's ``retarget``: the rig written on and its joint mapping (None without one)."""
    if retarget is None:
        return None
    t = retarget.tgt
    return {
        "target_skeleton": retarget.target_name,
        "convention": t.convention,
        "joints": retarget.target.n_joints,
        "parts": t.describe(),
    }


def _timed(fn, *args):
    t = time.perf_counter()
    return fn(*args), time.perf_counter() - t


def _sample_gumbel(seed: int, k: int, n_frames: int, mc) -> torch.Tensor:
    from cgvu.layers import gumbel_noise

    g = torch.Generator().manual_seed(int(seed) * 1009 + k)  # one stream per (seed, sample)
    return gumbel_noise((n_frames, mc.n_modules, mc.n_states), g)
