"""one_torch_thread under concurrent callers (the app's requests run in worker threads).

torch's thread count is a process-wide default that each thread picks up when it first runs torch
work (then keeps its own): so what the last caller leaves behind is what every new worker thread
gets."""

import threading

import torch

from cgvu.threads import one_torch_thread


def in_new_thread(fn):
    out = {}
    t = threading.Thread(target=lambda: out.setdefault("v", fn()))
    t.start()
    t.join(10)
    return out["v"]


def test_overlapping_callers_leave_the_callers_setting_behind():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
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
                seen["new_thread_while_b_inside"] = in_new_thread(torch.get_num_threads)

        ta, tb = threading.Thread(target=a), threading.Thread(target=b)
        ta.start(), tb.start()
        ta.join(10), tb.join(10)
        assert seen["new_thread_while_b_inside"] == 1  # a leaving did not end b's one-thread section
        # b entered while a had set 1; it must not "restore" 1 for good when it leaves last
        assert in_new_thread(torch.get_num_threads) == 2
    finally:
        torch.set_num_threads(before)
