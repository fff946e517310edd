"""Compile jitted functions in background threads while the caller works on.

XLA compiles without holding the GIL, so on a multi-core CPU a fit's programs (the
Jacobian, the fastest-mode probe, the open-loop predictions) compile while the
equation-error initializer runs. A later call with arguments of the same shapes and
dtypes finds the executable in JAX's cache.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor


class CompileAhead:
    """Named background compilations: `submit`, then `wait` before the first real call
    (a call while the compile runs would compile the function a second time). As a
    context manager it drops, on exit, the compilations not started yet."""

    def __init__(self, workers=2):
        self._pool = ThreadPoolExecutor(workers, thread_name_prefix="jaxsoft-compile")
        self._jobs = {}

    def submit(self, name, jitted, *args):
        """Compile `jitted` for `args` (static ones included, as for a call)."""
        if name not in self._jobs:
            self._jobs[name] = self._pool.submit(lambda: jitted.lower(*args).compile())

    def wait(self, name):
        """Block until `name` has compiled. A failed compile is not raised here: the real
        call compiles again and raises the error where it belongs."""
        job = self._jobs.pop(name, None)
        if job is not None:
            job.exception()  # waits for the result, which is JAX's cache entry

    def close(self):
        """Drop the compilations not started yet (running ones finish in the background)."""
        self._pool.shutdown(wait=False, cancel_futures=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
