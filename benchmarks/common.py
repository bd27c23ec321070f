"""Shared by the benchmarks: name the machine next to every absolute figure."""

import os
import platform
import time

import torch


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            info = dict(line.split(":", 1) for line in f.read().split("\n\n")[0].splitlines() if ":" in line)
        info = {k.strip(): v.strip() for k, v in info.items()}
        cpu = f"{info['model name']} (model {info['model']}, stepping {info['stepping']})"  # the name alone hides the generation
    except (OSError, KeyError):
        pass
    return (f"{platform.node()}: {cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, torch {torch.__version__}; "
            f"gauge: {speed_gauge()}")


def speed_gauge(seconds: float = 0.5) -> str:
    """Two one-core figures that tell machines of the same name apart (they differ by up to 3x
    here): a large matmul's GFLOP/s, and the CPU µs of one small one, the size of our networks'
    layers, where per-op overhead dominates."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        big, small, weight = torch.randn(256, 256), torch.randn(256, 100), torch.randn(100, 100)
        rates = []
        for x, w in ((big, big), (small, weight)):
            n, start = 0, time.process_time()
            while time.process_time() - start < seconds:
                for _ in range(20):
                    x @ w
                n += 20
            rates.append((time.process_time() - start) / n)
        return f"{2 * 256 ** 3 / rates[0] / 1e9:.0f} GFLOP/s (256² matmul), {rates[1] * 1e6:.1f} µs per 256×100×100 matmul"
    finally:
        torch.set_num_threads(previous)
