"""Thread control for small torch workloads."""
from __future__ import annotations

import contextlib

import torch


@contextlib.contextmanager
def one_torch_thread():
    """Run torch ops on one intra-op thread, then restore the caller's setting.

    For small, sequential matrix work (the autoregressive rollout, the FGD network): a second
    thread gains nothing on an idle machine and costs a lot when the cores are busy (measured:
    rollout of 60 s x 4 samples 1.6-2.1 s on one thread vs 6.7-7.2 s on two at load average 3;
    FGD training up to 35x slower with two spinning OpenMP threads on an oversubscribed CPU).
    ``torch.set_num_threads`` is process-wide, so concurrent callers all run on one thread.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)
