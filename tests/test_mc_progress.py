"""The Monte-Carlo progress meter (`mc/progress.py`) on a clock set by the test: exact counts,
rates, ETAs and call times in each report. Fast, for the mutation run (issue 15)."""

import math
import threading

import pytest

from jaxsoft.mc.progress import HEARTBEAT_S, Meter, Progress, Stopped


def test_reports_count_rate_and_eta_from_the_resumed_counts():
    now, seen = [10.0], []
    meter = Meter(
        seen.append, n_chunks=4, n_samples=100, chunks_done=1, samples_done=20, clock=lambda: now[0]
    )
    assert meter.run(lambda: "value", n_rollouts=30) == "value" and seen == []  # no time passed: no heartbeat
    now[0] = 15.0
    meter.call_done(30)  # 30 fresh rollouts in 5 s
    assert seen[-1] == Progress(1, 4, 50, 100, 5.0, 6.0, 50 / 6.0, 0.0)
    now[0] = 20.0
    meter.chunk_done()
    assert seen[-1] == Progress(2, 4, 50, 100, 10.0, 3.0, 50 / 3.0, 0.0)
    meter.call_done(50, report=False)
    assert len(seen) == 2
    now[0] = 25.0
    meter.chunk_done()
    assert seen[-1] == Progress(3, 4, 100, 100, 15.0, 80 / 15.0, 0.0, 0.0)


def test_before_any_rollout_or_any_time_rate_and_eta_are_unknown():
    now, seen = [3.0], []
    meter = Meter(seen.append, n_chunks=2, n_samples=10, clock=lambda: now[0])
    now[0] = 4.0
    meter.chunk_done()  # time passed, no rollout yet
    assert seen[-1].samples_done == 0 and math.isnan(seen[-1].rollouts_per_s) and math.isnan(seen[-1].eta_s)
    meter = Meter(seen.append, n_chunks=1, n_samples=10, clock=lambda: now[0])
    meter.call_done(5)  # rollouts, but no time passed
    assert seen[-1].samples_done == 5 and math.isnan(seen[-1].rollouts_per_s) and math.isnan(seen[-1].eta_s)
    Meter(None, 1, 10).chunk_done()  # no callback: nothing to call


def test_a_running_call_reports_its_share_of_the_horizon_every_heartbeat():
    now, seen, reported = [0.0], [], threading.Event()
    meter = Meter(lambda p: (seen.append(p), reported.set()), n_chunks=2, n_samples=40, clock=lambda: now[0])

    def call():
        meter.advance(0.25)  # a quarter of the horizon of this call's 20 rollouts
        now[0] = HEARTBEAT_S + 2.0
        assert reported.wait(10.0)  # the calling thread reported meanwhile
        return "done"

    now[0] = 2.0
    assert meter.run(call, n_rollouts=20) == "done"
    assert seen[0] == Progress(0, 2, 5, 40, HEARTBEAT_S + 2.0, 5 / (HEARTBEAT_S + 2.0), 35 * (HEARTBEAT_S + 2.0) / 5,
                               HEARTBEAT_S)  # fmt: skip
    meter.call_done(20)
    assert seen[-1].samples_done == 20 and seen[-1].call_s == 0.0
    # A call that finishes none of this process's rollouts (n_rollouts left at 0) adds none.
    reported.clear()
    start = now[0]

    def idle():
        meter.advance(0.5)
        now[0] = start + HEARTBEAT_S
        assert reported.wait(10.0)

    meter.run(idle)
    assert seen[-1].samples_done == 20 and seen[-1].rollouts_per_s == 20 / now[0]


def test_an_error_in_the_call_is_raised_in_the_caller_and_a_stopped_meter_stops_the_call():
    meter = Meter(None, 1, 10)
    with pytest.raises(KeyError, match="from the call"):
        meter.run(lambda: {}["from the call"])
    meter.stopping = True
    with pytest.raises(Stopped, match="stopped between windows"):
        meter.advance(0.5)


def test_a_signal_while_the_call_thread_starts_still_waits_for_the_call(monkeypatch):
    """A signal that arrives inside `Thread.start` is kept until the thread is started, then
    raised where `Meter.run` joins the call: no compiled call outlives the stop."""
    import signal
    import time

    from jaxsoft import cli
    from jaxsoft.interrupts import PENDING
    from jaxsoft.mc import progress

    class SignalledOnStart(threading.Thread):
        def start(self):
            super().start()
            cli._raise_for(signal.SIGINT, None)  # as the handler runs it, mid-start

    monkeypatch.setattr(progress.threading, "Thread", SignalledOnStart)
    finished = []

    def call():
        time.sleep(0.3)
        finished.append(True)

    meter = Meter(None, n_chunks=1, n_samples=1)
    try:
        with pytest.raises(KeyboardInterrupt):
            meter.run(call)
        assert finished == [True] and meter.stopping
    finally:
        PENDING.clear()
