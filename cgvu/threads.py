"""Thread control for small torch workloads."""

from __future__ import annotations

import contextlib
import threading

import torch

_lock = threading.Lock()
_users = 0  # callers inside one_torch_thread now
_saved = None  # the thread count before the first of them entered


@contextlib.contextmanager
def one_torch_thread():
    """Run torch ops on one intra-op thread, then restore the caller's setting.

    For small, sequential matrix work (the autoregressive rollout, the FGD network): a second
    thread gains nothing on an idle machine and makes the work several times slower when the cores
    are busy (two OpenMP threads spinning on an oversubscribed CPU).

    torch's thread count is partly per thread: ``torch.set_num_threads`` sets the calling thread's
    count and the default that threads pick up when they first run torch work, and a thread keeps
    its own after that. So every caller sets 1 for itself when it enters, whatever another caller
    did: a worker thread that once left last (its own count restored to 2) and entered while
    another request was inside would otherwise keep 2, and give other bits (tests/test_threads.py). The
    first caller to enter saves the count and the last to leave restores it; a caller leaving
    while others are still inside restores its own count (the others have set theirs). Without
    the count a request finishing early would restore two threads under another still running, or
    two overlapping requests would "restore" 1 for good.
    """
    global _users, _saved
    with _lock:
        own = torch.get_num_threads()
        if _users == 0:
            _saved = own
        _users += 1
        torch.set_num_threads(1)
    try:
        yield
    finally:
        with _lock:
            _users -= 1
            torch.set_num_threads(_saved if _users == 0 else own)
