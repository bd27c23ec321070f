"""Torch intra-op threads for our training loops.

Our networks are small (reward MLPs, SB3's 256x256 policies): on a 2-core machine a second
thread gains little when the process is alone, and when anything else runs (another RL job,
a Ray cell) every process spinning its own pool made training 3-20x slower in our benchmarks.
So training runs on ``MISREWARD_TORCH_THREADS`` threads, default 1.
"""

from __future__ import annotations

import os
from contextlib import contextmanager

import torch


@contextmanager
def torch_threads(n: int | None = None):
    n = n or int(os.environ.get("MISREWARD_TORCH_THREADS", "1"))
    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
