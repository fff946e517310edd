"""What every benchmark's JSON result carries (name, command, date, machine) and how it is written."""

from __future__ import annotations

import datetime
import json
import os
import platform
import sys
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
