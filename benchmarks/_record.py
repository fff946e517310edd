"""What every benchmark's JSON result carries (name, command, date, machine) and how it is
written; `in_turn` times cases interleaved (the machine's speed drifts within minutes)."""

from __future__ import annotations

import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path


def header(name, jax=None):
    """`benchmark`, `command`, `date` (UTC), `machine` (platform, processor, CPUs, 1-min load
    average) and, given the imported `jax` module, its first device and `jax_version`."""
    machine = {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "cpus": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
    }
    record = {
        "benchmark": name,
        "command": " ".join([Path(sys.executable).name] + sys.argv),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": machine,
    }
    if jax is not None:
        machine["device"] = str(jax.devices()[0])
        record["jax_version"] = jax.__version__
    return record


def write(path, record):
    """Write `record` as indented JSON to `path` (folders made as needed) and say so."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(record, indent=2) + "\n")
    print(f"wrote {path}")


def in_turn(calls, repeats):
    """Wall seconds of each of `calls` (`{key: function}`), called in turn `repeats` times
    (after one untimed call each, the compile): `{key: [seconds, ...]}`."""
    for call in calls.values():
        call()
    times = {key: [] for key in calls}
    for _ in range(repeats):
        for key, call in calls.items():
            begin = time.perf_counter()
            call()
            times[key].append(time.perf_counter() - begin)
    return times
