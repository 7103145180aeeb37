"""The app under load: several clients sending /generate requests at once to a real app process.

:func:`launch_app` starts ``python app.py`` in its own process (its own work folder, models folder
and data root, a free port) and :func:`run_load` sends ``clients`` x ``requests`` requests through
``gradio_client`` from one thread per client, with render on for every other request. While it runs
a sampler reads the resident memory of the app process and of its children (ffmpeg) every 0.2 s.

Every answer is checked against the library: the BVH files must be byte for byte what
``Pipeline.generate`` + ``write_outputs`` give for the same speech, text, seed and sample count,
the summary must carry the request's seed and frame count, and a rendered request must return its
videos. After the run the app's request folders are counted (with ``CGVU_OUTPUT_MAX_AGE_S`` small,
each new request removes the folders older than that, so a long run does not fill the disk).

``python -m cgvu bench --load`` runs the full version (3 clients x 10 requests, 10-20 s of speech);
``tests/eval/test_load.py`` a bounded one on a tiny model.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cgvu import paths

PAGE = 4096


@dataclass
class LoadReport:
    """What a load test saw: latencies (s), errors and wrong answers, memory (MB) and request folders left."""

    clients: int
    requests: int
    latencies_s: list[float] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    wrong: list[str] = field(default_factory=list)
    rss_peak_mb: float = 0.0  # app process
    rss_peak_with_children_mb: float = 0.0  # app + ffmpeg and any other child
    rss_start_mb: float = 0.0
    rss_end_mb: float = 0.0
    folders_left: int = 0
    folders_made: int = 0
    wall_s: float = 0.0

    def summary(self) -> dict:
        """The report as a JSON-able dict: latency percentiles (s), peak memory (MB), folders made and left."""
        lat = np.asarray(self.latencies_s) if self.latencies_s else np.zeros(1)
        return {
            "clients": self.clients,
            "requests": self.requests,
            "answered": len(self.latencies_s),
            "errors": self.errors,
            "wrong": self.wrong,
            "latency_p50_s": round(float(np.percentile(lat, 50)), 2),
            "latency_p95_s": round(float(np.percentile(lat, 95)), 2),
            "latency_max_s": round(float(lat.max()), 2),
            "rss_start_mb": round(self.rss_start_mb, 1),
            "rss_peak_mb": round(self.rss_peak_mb, 1),
            "rss_peak_with_children_mb": round(self.rss_peak_with_children_mb, 1),
            "rss_end_mb": round(self.rss_end_mb, 1),
            "request_folders_made": self.folders_made,
            "request_folders_left": self.folders_left,
            "wall_s": round(self.wall_s, 1),
        }


# ---------------------------------------------------------------------------------- the process


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rss_mb(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * PAGE / 1e6
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return 0.0


def _children(pid: int) -> list[int]:
    """Every descendant process of ``pid`` (children are listed per thread: ffmpeg is started by
    the app's worker threads, not its main thread)."""
    kids = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except FileNotFoundError:
        return []
    for tid in tasks:
        try:
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                kids += [int(x) for x in f.read().split()]
        except (FileNotFoundError, ProcessLookupError):
            continue
    return kids + [g for k in kids for g in _children(k)]


def _exe(pid: int) -> str | None:
    try:
        return os.readlink(f"/proc/{pid}/exe")
    except OSError:
        return None


def children_rss_mb(pid: int) -> float:
    """Resident memory of every descendant of ``pid`` that runs its own program (ffmpeg). A child
    still running the parent's program is one between fork and exec: its pages are the parent's
    (with vfork its very memory), so counting them would add the whole app once more at the
    instants a render starts an encoder."""
    own = _exe(pid)
    return sum(_rss_mb(k) for k in _children(pid) if _exe(k) != own)


@contextlib.contextmanager
def launch_app(checkpoint: Path, base: Path, output_max_age_s: float = 2.0, timeout_s: float = 180.0):
    """``python app.py`` on a free port with everything under ``base``; yields (url, process).
    Raises RuntimeError with the app's log when it does not answer within ``timeout_s``."""
    base.mkdir(parents=True, exist_ok=True)
    port = _free_port()
    env = {
        **os.environ,
        "CGVU_CHECKPOINT": str(checkpoint),
        "CGVU_MODELS_DIR": str(base / "models"),
        "CGVU_DATA_ROOT": str(base / "data"),
        "CGVU_APP_WORK_DIR": str(base / "work"),
        "CGVU_OUTPUT_MAX_AGE_S": str(output_max_age_s),
        "GRADIO_SERVER_PORT": str(port),
        "GRADIO_TEMP_DIR": str(base / "gradio"),
        "GRADIO_ANALYTICS_ENABLED": "False",
    }
    log = open(base / "app.log", "wb")
    proc = subprocess.Popen([sys.executable, str(paths.REPO_ROOT / "app.py")], env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}/"
    try:
        t0 = time.monotonic()
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"the app exited with code {proc.returncode}:\n{(base / 'app.log').read_text()[-3000:]}")
            with contextlib.suppress(OSError):
                urllib.request.urlopen(url, timeout=2).close()
                break
            if time.monotonic() - t0 > timeout_s:
                raise RuntimeError(f"the app did not answer within {timeout_s:.0f} s:\n{(base / 'app.log').read_text()[-3000:]}")
            time.sleep(0.5)
        yield url, proc
    finally:
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


# ---------------------------------------------------------------------------------- the run


@dataclass(frozen=True)
class Job:
    """One request of a load test: speech file, text, seed, samples and whether to render."""

    wav: Path
    text: str
    seed: int
    samples: int
    render: bool


def expected_bvhs(checkpoint: Path, jobs: list[Job], folder: Path) -> dict[tuple, tuple[list[bytes], dict]]:
    """What the library writes for each distinct (speech, text, seed, samples): its BVH files (bytes)
    and its result.json, the reference every answer is checked against."""
    from cgvu.outputs import write_outputs
    from cgvu.pipeline import GenerationRequest, Pipeline

    pipe = Pipeline(checkpoint)
    out = {}
    for j in jobs:
        key = (str(j.wav), j.text, j.seed, j.samples)
        if key in out:
            continue
        res = pipe.generate(GenerationRequest(audio=j.wav, text=j.text, seed=j.seed, samples=j.samples, temperature=0.5))
        d = folder / f"ref_{len(out)}"
        summary = write_outputs(res, d, render=False)
        out[key] = ([(d / f"sample_{k}.bvh").read_bytes() for k in range(1, j.samples + 1)], summary)
    return out


def run_load(
    url: str, pid: int, jobs_per_client: list[list[Job]], expected: dict, work_dir: Path, atol: float = 0.0
) -> LoadReport:
    """Every client (a thread with its own gradio_client) sends its jobs one after another; each
    answer is checked by :func:`_check` (``atol`` 0: the library's bytes)."""
    from gradio_client import Client

    rep = LoadReport(clients=len(jobs_per_client), requests=sum(len(j) for j in jobs_per_client))
    lock = threading.Lock()
    done = threading.Event()
    rep.rss_start_mb = _rss_mb(pid)
    made: set[str] = set()

    def sample():
        while not done.is_set():
            own = _rss_mb(pid)
            total = own + children_rss_mb(pid)
            outputs = work_dir / "outputs"
            names = {p.name for p in outputs.iterdir()} if outputs.is_dir() else set()
            with lock:
                rep.rss_peak_mb = max(rep.rss_peak_mb, own)
                rep.rss_peak_with_children_mb = max(rep.rss_peak_with_children_mb, total)
                made.update(names)
            time.sleep(0.2)

    def client(k: int, jobs: list[Job]):
        with tempfile.TemporaryDirectory(prefix=f"cgvu-load-{k}-") as downloads:
            c = Client(url, verbose=False, download_files=downloads)
            send(k, c, jobs)

    def send(k: int, c, jobs: list[Job]):
        for i, j in enumerate(jobs):
            t0 = time.perf_counter()
            try:
                out = _generate(c, j)
            except Exception as e:  # noqa: BLE001 - every failure is reported, none stops the run
                with lock:
                    rep.errors.append(f"client {k} request {i}: {type(e).__name__}: {e}")
                continue
            dt = time.perf_counter() - t0
            problems = _check(out, j, expected[(str(j.wav), j.text, j.seed, j.samples)], atol)
            with lock:
                rep.latencies_s.append(dt)
                rep.wrong.extend(f"client {k} request {i}: {p}" for p in problems)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    t0 = time.perf_counter()
    threads = [threading.Thread(target=client, args=(k, jobs)) for k, jobs in enumerate(jobs_per_client)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    rep.wall_s = time.perf_counter() - t0
    done.set()
    sampler.join()
    rep.rss_end_mb = _rss_mb(pid)
    outputs = work_dir / "outputs"
    rep.folders_left = sum(1 for p in outputs.iterdir() if p.is_dir()) if outputs.is_dir() else 0
    rep.folders_made = len(made)
    return rep


def call_generate(
    client,
    wav: Path | None,
    text: str,
    seed: int = 1,
    samples: int = 1,
    render: bool = False,
    model: str = "default model",
    **files_and_rate,
):
    """The app's /generate through a ``gradio_client.Client`` at temperature 0.5 (the one place that
    spells its API out; the load test and tests/test_app_client.py call it); ``files_and_rate``:
    bvh_fps, and target_skeleton / joint_map as paths."""
    from gradio_client import handle_file

    extra = {
        k: handle_file(str(v)) if k in ("target_skeleton", "joint_map") and v is not None else v
        for k, v in files_and_rate.items()
    }
    return client.predict(
        audio=None if wav is None else handle_file(str(wav)),
        text=text,
        transcript=None,
        model=model,
        seed=seed,
        samples=samples,
        temperature=0.5,
        render=render,
        **extra,
        api_name="/generate",
    )


def _generate(client, job: Job):
    """/generate through ``client`` for ``job`` (the default model)."""
    return call_generate(client, job.wav, job.text, seed=job.seed, samples=job.samples, render=job.render)


def _check(out, job: Job, want: tuple[list[bytes], dict], atol: float = 0.0) -> list[str]:
    """What is wrong with one /generate answer (empty when it is right); ``want``: the library's
    BVH files and result.json. ``atol`` 0: the BVH files must be the same bytes; above 0: the
    same frames and channels, values within ``atol`` (a different seed or speech moves them by
    degrees)."""
    bvhs, summary = out[0], out[2]
    want_bvhs, want_summary = want
    problems = []
    got = [Path(p).read_bytes() for p in bvhs]
    if got != want_bvhs:
        gap = _largest_difference(got, want_bvhs)
        if atol <= 0 or gap is None or gap > atol:
            fields = ("n_frames", "words_source", "words", "temperature", "checkpoint")
            differ = [k for k in fields if summary.get(k) != want_summary.get(k)]
            size = "other frames or channels" if gap is None else f"by up to {gap:.2g}"
            problems.append(
                f"BVH files differ from the library's for seed {job.seed} ({len(got)} files, {size}; "
                f"result.json differs in: {differ})"
            )
    if summary.get("seed") != job.seed:
        problems.append(f"summary seed {summary.get('seed')} != {job.seed}")
    if job.render:
        videos = [
            v
            for v in out[3:]
            if isinstance(v, (str, dict)) and str(v.get("video") if isinstance(v, dict) else v).endswith(".mp4")
        ]
        if len(videos) < job.samples:
            problems.append(f"{len(videos)} video(s) for {job.samples} sample(s)")
    return problems


def _largest_difference(got: list[bytes], want: list[bytes]) -> float | None:
    """The largest channel difference between two lists of BVH files; None when they differ in
    number, hierarchy, frames or channels."""
    from cgvu import bvh

    if len(got) != len(want):
        return None
    gap = 0.0
    for a, b in zip(got, want):
        try:
            ma, mb = bvh.parse(a.decode()), bvh.parse(b.decode())
        except ValueError:
            return None
        if ma.values.shape != mb.values.shape or ma.skeleton.names != mb.skeleton.names:
            return None
        gap = max(gap, float(np.abs(ma.values - mb.values).max(initial=0.0)))
    return gap


def plan_jobs(clips: list[tuple[Path, str]], clients: int, requests: int, samples: int = 2) -> list[list[Job]]:
    """Per client ``requests`` jobs: clips in turn, render on every other request, a seed per
    (client, request) pair so every answer differs from the others'."""
    return [
        [
            Job(clips[(k + i) % len(clips)][0], clips[(k + i) % len(clips)][1], 1000 * k + i, samples, render=(i % 2 == 1))
            for i in range(requests)
        ]
        for k in range(clients)
    ]


def one_request(url: str, wav: Path, text: str, samples: int = 3, seed: int = 0) -> dict:
    """One rendered /generate request on an idle app: the app's own timings (seconds from the
    click: ``first_result`` for the BVH files, ``first_video`` for the videos, ``total``) and the
    client's wall time."""
    from gradio_client import Client

    with tempfile.TemporaryDirectory(prefix="cgvu-one-") as downloads:
        c = Client(url, verbose=False, download_files=downloads)
        t0 = time.perf_counter()
        out = _generate(c, Job(wav, text, seed, samples, render=True))
        wall = time.perf_counter() - t0
    t = out[2]["timings_s"]
    got = {k: round(float(t[k]), 2) for k in ("first_result", "first_video", "total", "render") if k in t}
    return {**got, "client_wall": round(wall, 2)}


def app_under_load(
    checkpoint: Path,
    clips: list[tuple[Path, str]],
    clients: int = 3,
    requests: int = 10,
    samples: int = 2,
    single: tuple[Path, str] | None = None,
) -> dict:
    """Launch the app, compute the references, time ``single`` (a rendered 3-sample request on the
    idle app, after a 1-sample warm-up request) when given, run the load; returns the summary."""
    with tempfile.TemporaryDirectory(prefix="cgvu-load-") as tmp:
        base = Path(tmp)
        jobs = plan_jobs(clips, clients, requests, samples)
        expected = expected_bvhs(checkpoint, [j for js in jobs for j in js], base / "refs")
        with launch_app(checkpoint, base / "app") as (url, proc):
            alone = None
            if single is not None:
                one_request(url, *single, samples=1)  # warm-up: the first request loads the renderer
                alone = one_request(url, *single, samples=3)
            rep = run_load(url, proc.pid, jobs, expected, base / "app" / "work")
        out = rep.summary()
        if alone is not None:
            out["one_request_3_samples"] = alone
        return out
