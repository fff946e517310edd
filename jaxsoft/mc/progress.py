"""Progress of a Monte-Carlo run: `Progress` (what the `progress` callback receives) and
`Meter`, which counts finished rollouts and calls the callback after each compiled call,
after each checkpointed chunk and, while a call runs, at least every `HEARTBEAT_S`."""

from __future__ import annotations

import dataclasses
import threading
import time

from jaxsoft.interrupts import held

# Longest silence while a compiled call runs, s.
HEARTBEAT_S = 2.0
# How often the thread running a call is checked, s.
_POLL_S = 0.05


class Stopped(Exception):
    """Raised in a running call's thread when the run is interrupted."""


@dataclasses.dataclass(frozen=True)
class Progress:
    """Passed to the `progress` callback (counts are this process's): after each compiled
    call, after each checkpointed chunk, and every `HEARTBEAT_S` while a call runs.

    `samples_done` counts finished rollouts (those of a resumed run included), a running
    call's by the share of its horizon windows done; `elapsed_s`
    is the time since the run (or resume) began; `rollouts_per_s` the rollouts finished per
    second since then (NaN until the first call, which includes compilation, returns);
    `eta_s` the estimated time to the end (NaN while unknown); `call_s` how long the
    running call has taken (0 after a call returned)."""

    chunks_done: int
    n_chunks: int
    samples_done: int
    n_samples: int
    elapsed_s: float
    rollouts_per_s: float
    eta_s: float
    call_s: float = 0.0


class Meter:
    """Counts this process's finished rollouts and reports them to `callback` (or nothing
    when it is None). `chunks_done` and `samples_done` start at the resumed counts."""

    def __init__(self, callback, n_chunks, n_samples, chunks_done=0, samples_done=0, clock=time.perf_counter):
        self.callback, self.n_chunks, self.n_samples, self.clock = callback, n_chunks, n_samples, clock
        self.chunks_done, self.samples_done, self.resumed = chunks_done, samples_done, samples_done
        self.start = self.last_report = self.call_start = clock()
        self.call_rollouts, self.fraction, self.stopping = 0, 0.0, False

    def _report(self, now):
        if self.callback is None:
            return
        elapsed = now - self.start
        running = self.fraction * self.call_rollouts if self.call_start is not None else 0.0
        fresh = self.samples_done + running - self.resumed
        rate = fresh / elapsed if fresh > 0 and elapsed > 0 else float("nan")
        call_s = now - self.call_start if self.call_start is not None else 0.0
        eta = max(0.0, (self.n_samples - self.samples_done - running) / rate) if rate > 0 else float("nan")
        self.last_report = now
        self.callback(
            Progress(
                self.chunks_done,
                self.n_chunks,
                self.samples_done + int(running),
                self.n_samples,
                elapsed,
                rate,
                eta,
                call_s,
            )
        )

    def run(self, fn, n_rollouts=0):
        """`fn()`, run in a thread while this one reports at least every `HEARTBEAT_S`: a
        compiled call's dispatch (and compilation, the first time) and its transfer, which
        finishes `n_rollouts` of this process's rollouts (`advance` tells how far it is)."""
        box = {}

        def target():
            try:
                box["value"] = fn()
            except BaseException as error:  # noqa: BLE001 (re-raised in the calling thread)
                box["error"] = error

        worker = threading.Thread(target=target, name="jaxsoft-montecarlo-call", daemon=True)
        self.call_rollouts, self.fraction, self.stopping = n_rollouts, 0.0, False
        self.call_start = self.clock()
        started = False
        try:
            with held():  # a signal raised inside `start` would leave the thread unjoined
                worker.start()
                started = True
            while worker.is_alive():
                worker.join(_POLL_S)
                now = self.clock()
                if worker.is_alive() and now - self.last_report >= HEARTBEAT_S:
                    self._report(now)
        except BaseException:
            # An interrupt: the call stops at its next window (`advance`); wait for the one
            # running, so that no compiled call outlives the interpreter.
            self.stopping = True
            if started:
                with held():  # a second signal waits for the join too
                    worker.join()
            raise
        self.call_start = None
        if "error" in box:
            raise box["error"]
        return box["value"]

    def advance(self, fraction):
        """The running call has done `fraction` of its horizon (called from its thread,
        between windows); raises `Stopped` once the run is being interrupted."""
        if self.stopping:
            raise Stopped("the Monte-Carlo call was stopped between windows")
        self.fraction = fraction

    def call_done(self, n_rollouts, report=True):
        """A call returned `n_rollouts` rollouts of this process's chunks (`report`: False
        when `chunk_done` follows at once)."""
        self.samples_done += n_rollouts
        if report:
            self._report(self.clock())

    def chunk_done(self):
        self.chunks_done += 1
        self._report(self.clock())
