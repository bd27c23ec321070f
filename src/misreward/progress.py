"""Progress with an ETA: a tqdm bar on a terminal, plain log lines (every 10%) elsewhere."""

from __future__ import annotations

import logging
import sys
import time

from tqdm import tqdm

log = logging.getLogger("misreward")


class Progress:
    def __init__(self, total: int, desc: str, unit: str = "it"):
        self.total, self.desc, self.unit = max(int(total), 1), desc, unit
        self.n, self.start, self._next_log = 0, time.time(), 0.1
        self.bar = tqdm(total=self.total, desc=desc, unit=unit, dynamic_ncols=True) if sys.stderr.isatty() else None

    def update(self, n: int = 1) -> None:
        self.n += n
        if self.bar is not None:
            self.bar.update(n)
        elif self.n / self.total >= self._next_log:
            elapsed = time.time() - self.start
            eta = elapsed * (self.total - self.n) / max(self.n, 1)
            log.info("%s: %d/%d %s (%.0f%%), %.0fs elapsed, ETA %.0fs",
                     self.desc, self.n, self.total, self.unit, 100 * self.n / self.total, elapsed, eta)
            while self._next_log <= self.n / self.total:
                self._next_log += 0.1

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
