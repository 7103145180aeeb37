"""one_torch_thread under concurrent callers (the app's requests run in worker threads).

torch's thread count is a process-wide default that each thread picks up when it first runs torch
work (then keeps its own): so what the last caller leaves behind is what every new worker thread
gets, and a thread's own count depends on its history."""

import threading

import pytest
import torch

from cgvu.threads import one_torch_thread


def in_new_thread(fn):
    out = {}
    t = threading.Thread(target=lambda: out.setdefault("v", fn()))
    t.start()
    t.join(10)
    return out["v"]


@pytest.fixture
def two_threads():
    """torch at 2 threads for the test, the setting before restored after it."""
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


def together(*fns):
    """Run each function in its own thread and wait for all."""
    threads = [threading.Thread(target=f) for f in fns]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)


def test_overlapping_callers_leave_the_callers_setting_behind(two_threads):
    a_in, b_in, a_out = threading.Event(), threading.Event(), threading.Event()
    seen = {}

    def a():
        with one_torch_thread():
            a_in.set()
            b_in.wait(5)
        a_out.set()

    def b():
        a_in.wait(5)
        with one_torch_thread():
            b_in.set()
            a_out.wait(5)  # a has left while b is inside
            seen["b_after_a_left"] = torch.get_num_threads()

    together(a, b)
    assert seen["b_after_a_left"] == 1  # a leaving did not end b's one-thread section
    # b entered while a had set 1; it must not "restore" 1 for good when it leaves last
    assert in_new_thread(torch.get_num_threads) == 2


def test_every_caller_runs_on_one_thread_whatever_its_history(two_threads):
    # found by the app under load: a worker thread that had once left the section last (and so had
    # its own count restored to 2) entered while another request was inside, and ran its matrix
    # products on 2 threads: other bits, another gesture for the same seed (1 answer in 30)
    x_done, y_in, x_in_done = threading.Event(), threading.Event(), threading.Event()
    seen = {}

    def x():
        with one_torch_thread():
            pass  # first and last: sets 1, then restores 2 in this thread
        x_done.set()
        y_in.wait(5)
        with one_torch_thread():  # enters while y is inside
            seen["x"] = torch.get_num_threads()
        x_in_done.set()

    def y():
        x_done.wait(5)
        with one_torch_thread():
            seen["y"] = torch.get_num_threads()
            y_in.set()
            x_in_done.wait(5)

    together(x, y)
    assert seen == {"x": 1, "y": 1}
    assert in_new_thread(torch.get_num_threads) == 2  # and the setting before is back
