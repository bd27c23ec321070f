"""CPU settings for our training loops: torch intra-op threads, and float32 denormals flushed.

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


@contextmanager
def flushed_denormals():
    """Gradient steps with float32 denormals flushed to zero (the CPU's FTZ/DAZ flags), unless
    ``MISREWARD_FLUSH_DENORMALS=0`` (which reproduces stages trained before, bit for bit).

    Adam's moments of dead ReLU units decay geometrically through the denormal range, which x86
    computes in microcode: in the paper run's SAC populations half of the Adam moments were
    denormal after 1M steps and an update cost 23 % more than at the start; the per-pair reward
    loop ran 2.5x slower. A denormal moment moves a weight by < 1e-30, so a population's weights stay
    bit for bit the same (tested). Only training is scoped, since the flags are per thread and
    MuJoCo steps in this one."""
    if os.environ.get("MISREWARD_FLUSH_DENORMALS", "1") == "0":
        yield
        return
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)
