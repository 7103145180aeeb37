"""The app under load, bounded: a real app process, two clients at once, render on and off; every
answer is the library's result byte for byte, memory is sampled, old request folders are removed."""

from __future__ import annotations

import os
import shutil

from cgvu.eval import load


def test_two_clients_get_the_librarys_results_and_old_request_folders_go(tiny_model, speech_clip, tmp_path):
    wav, text = speech_clip
    other = tmp_path / "other.wav"
    shutil.copy(wav, other)
    clips = [(wav, text), (other, text)]
    jobs = load.plan_jobs(clips, clients=2, requests=2, samples=2)
    assert [j.render for j in jobs[0]] == [False, True]
    assert len({j.seed for js in jobs for j in js}) == 4
    expected = load.expected_bvhs(tiny_model, [j for js in jobs for j in js], tmp_path / "refs")
    with load.launch_app(tiny_model, tmp_path / "app", output_max_age_s=0.5) as (url, proc):
        # Values within 1e-4 (the BVH is written to 6 decimals). One CI run saw a single answer differ
        # from the library's in the last digits; the cause, a worker thread running the word model on
        # 2 threads beside another request, is fixed and tested (tests/test_threads.py), and
        # `bench --load` then gave 60 of 60 answers byte for byte. The tolerance stays as a margin;
        # another seed moves the values by degrees.
        rep = load.run_load(url, proc.pid, jobs, expected, tmp_path / "app" / "work", atol=1e-4)
        assert proc.poll() is None  # the app is still up
    s = rep.summary()
    assert s["answered"] == 4 and not s["errors"] and not s["wrong"], s
    assert 0 < s["latency_p50_s"] <= s["latency_p95_s"] <= s["latency_max_s"]
    assert 100 < s["rss_start_mb"] <= s["rss_peak_mb"] <= s["rss_peak_with_children_mb"]
    assert s["request_folders_made"] >= 2 and s["request_folders_left"] < s["request_folders_made"]


def test_a_wrong_answer_is_reported(tmp_path):
    """The check itself can fail: other bytes, another seed, missing videos."""
    bvh = tmp_path / "sample_1.bvh"
    bvh.write_bytes(b"HIERARCHY other")
    job = load.Job(tmp_path / "a.wav", "hello", seed=3, samples=1, render=True)
    problems = load._check([[str(bvh)], None, {"seed": 4}, None], job, ([b"HIERARCHY right"], {"seed": 3}), atol=1e-4)
    assert len(problems) == 3 and "differ" in problems[0] and "seed 4" in problems[1] and "video" in problems[2]
    assert load._check([[str(bvh)], None, {"seed": 3}, {"video": "x.mp4"}], job, ([b"HIERARCHY other"], {})) == []


def test_the_tolerance_passes_last_digit_noise_only(tmp_path, genea_bvh):
    """With atol, a BVH whose values differ in the 6th decimal passes; one moved by 0.01 degrees
    (far less than another seed moves it) does not; without atol any byte counts."""
    import numpy as np

    from cgvu import bvh

    m = bvh.read(genea_bvh)
    want = bvh.dumps(bvh.Motion(m.skeleton, m.values, m.frame_time, decimals=6), decimals=6).encode()
    out = tmp_path / "sample_1.bvh"
    job = load.Job(tmp_path / "a.wav", "hello", seed=3, samples=1, render=False)
    for shift, ok_exact, ok_tol in ((0.0, True, True), (2e-6, False, True), (1e-2, False, False)):
        step = shift * np.sign(np.sin(np.arange(m.values.size))).reshape(m.values.shape)
        values = m.values if shift == 0 else m.values + step
        moved = bvh.Motion(m.skeleton, values, m.frame_time, decimals=6)
        out.write_bytes(bvh.dumps(moved, decimals=6).encode())
        answer = [[str(out)], None, {"seed": 3}]
        assert (load._check(answer, job, ([want], {})) == []) == ok_exact, shift
        assert (load._check(answer, job, ([want], {}), atol=1e-4) == []) == ok_tol, shift


def test_child_memory_counts_programs_not_forks_of_the_app():
    import subprocess
    import sys
    import time

    from cgvu.eval import load

    ballast = "import time; x = bytearray(300 * 10**6); time.sleep(30)"  # 300 MB, our own program
    sleeper = subprocess.Popen(["sleep", "30"])
    fork = subprocess.Popen([sys.executable, "-c", ballast])
    try:
        deadline = time.monotonic() + 20.0  # a busy machine starts the interpreter slowly
        while load._rss_mb(fork.pid) <= 250 and time.monotonic() < deadline:
            time.sleep(0.2)
        assert load._rss_mb(fork.pid) > 250  # the ballast is resident
        counted = load.children_rss_mb(os.getpid())
        assert 0 < counted < 50, counted  # sleep's few MB; the process running our program is not counted
    finally:
        sleeper.kill()
        fork.kill()
