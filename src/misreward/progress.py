"""Progress with an ETA: a tqdm bar on a terminal, plain log lines (every 10%) elsewhere; each
tick is also where a long loop notices a Ctrl-C that Python lost."""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time
from contextlib import contextmanager

from tqdm import tqdm

log = logging.getLogger("misreward")
_interrupted = False


@contextmanager
def interrupts_kept():
    """Ctrl-C as a KeyboardInterrupt that cannot be lost. Python raises it at the next bytecode,
    which may run inside a callback whose exceptions it only prints (an import lock's weakref
    callback, while torch imports lazily): 2 of 48 interrupts sent 0-1 s into a ``reward train``
    were lost so, and the run went on to its end. The flag stays set, so the next progress tick
    raises it again. A SIGINT that is ignored (a job started with ``nohup`` or ``&``) stays ignored,
    and a call from another thread (where Python cannot set handlers) is left as it was."""
    global _interrupted
    previous = signal.getsignal(signal.SIGINT)
    if previous is not signal.default_int_handler or threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        global _interrupted
        _interrupted = True
        raise KeyboardInterrupt

    _interrupted = False
    signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        _interrupted = False


class Progress:
    def __init__(self, total: int, desc: str, unit: str = "it"):
        self.total, self.desc, self.unit = max(int(total), 1), desc, unit
        self.n, self.start, self._next_log = 0, time.time(), 0.1
        self.bar = tqdm(total=self.total, desc=desc, unit=unit, dynamic_ncols=True) if sys.stderr.isatty() else None

    def update(self, n: int = 1) -> None:
        if _interrupted:
            raise KeyboardInterrupt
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
