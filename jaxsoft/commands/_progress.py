"""Progress lines of the `jaxsoft` commands: `[  12.3 s] message` on stderr, unless quiet."""

from __future__ import annotations

import sys
import time

from jaxsoft.interrupts import stop_if_signalled


class Progress:
    """`progress("compiling")` prints `[   1.2 s] compiling` to stderr (seconds since the
    command started), nothing when `quiet`. Each command gets one as `args.progress`; pass
    it (or `progress.quiet`) on to library calls that report stages."""

    def __init__(self, quiet=False, stream=None):
        self.quiet, self._stream, self._start = quiet, stream, time.perf_counter()

    def elapsed(self) -> float:
        """Seconds since the command started."""
        return time.perf_counter() - self._start

    def __call__(self, message):
        stop_if_signalled()
        if not self.quiet:
            print(f"[{self.elapsed():7.1f} s] {message}", file=self._stream or sys.stderr, flush=True)
