"""A dependency-free progress bar on stderr (quiet when stderr is not a terminal)."""
from __future__ import annotations

import sys
import time


class Progress:
    """Progress of a long run: ``update(done, total, label)``, then ``close()``."""

    def __init__(self, title: str, stream=None):
        self.title, self.stream = title, stream or sys.stderr
        self.t0 = time.perf_counter()
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last = None

    def update(self, done: int, total: int, label: str = "") -> None:
        elapsed = time.perf_counter() - self.t0
        eta = elapsed / done * (total - done) if done else 0.0
        width = 28
        fill = int(width * done / max(total, 1))
        line = (f"{self.title} [{'#' * fill}{'.' * (width - fill)}] {done}/{total} "
                f"{elapsed:6.1f}s eta {eta:5.1f}s {label}")
        if self.tty:
            self.stream.write("\r" + line[:120].ljust(120))
        elif done == total or self._last is None or time.perf_counter() - self._last > 10:
            self.stream.write(line + "\n")
            self._last = time.perf_counter()
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
