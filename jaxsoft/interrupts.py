"""Stop requests (SIGINT, SIGTERM) that `jaxsoft`'s commands turn into exceptions.

Each is kept in `PENDING`, because Python can swallow the exception (raised inside a
garbage-collector callback, say): `stop_if_signalled` raises it again. Inside `held()`
the handler only keeps it, and it is raised on leaving: a file written there (a
Monte-Carlo checkpoint) is never cut off half-way, where numpy's archive writer would
replace the signal by an error of its own.
"""

from __future__ import annotations

import contextlib

PENDING = []  # the exception class of each signal received
_HELD = []  # one entry per `held()` being run


def stop_if_signalled():
    """Raise again the exception of a signal received earlier (see `PENDING`)."""
    if PENDING:
        raise PENDING[0]()


def holding():
    """Whether a signal is to be kept, not raised, now (inside `held()`)."""
    return bool(_HELD)


@contextlib.contextmanager
def held():
    """Run the block with signals kept, not raised; a signal received meanwhile is raised
    when the block is done."""
    _HELD.append(True)
    try:
        yield
    finally:
        _HELD.pop()
    stop_if_signalled()
