"""The run folder of a Monte-Carlo run: per-process state (the completion record) and
per-chunk trajectory files, every file written atomically (temp file + `os.replace`).

- `state_p{p}of{P}.npz`: everything process p has finished: the histogram edges, the
  merged statistics of its finished chunks (with the first failures: sample, cause, step,
  time) and how many of its chunks are done. It is rewritten after each chunk, so a chunk
  counts as finished only once its statistics are in it; an interrupted chunk is
  recomputed on resume. Its `format` is `FORMAT`; a state of another format (format 1,
  before failure steps and times were kept, has none) is refused with a clear error.
- `trajectories/chunk_{k:06d}.npz`: the rollouts of chunk k (written before the state
  records the chunk).
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from jaxsoft.interrupts import held
from jaxsoft.io import write_atomic

FORMAT = 2


def state_path(out, process, n_processes):
    return Path(out) / f"state_p{process}of{n_processes}.npz"


def trajectory_path(out, chunk):
    return Path(out) / "trajectories" / f"chunk_{chunk:06d}.npz"


def save_npz(path, arrays):
    """`np.savez` of `arrays` to `path`, atomically, a signal held until it is written."""
    with held():
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        write_atomic(path, buffer.getvalue(), force=True)


def save_state(path, fingerprint, arrays):
    fingerprint = np.array(json.dumps(fingerprint, sort_keys=True))
    save_npz(path, dict(arrays, fingerprint=fingerprint, format=np.array(FORMAT)))


def load_state(path, fingerprint):
    """The arrays of a saved state; `ValueError` if it belongs to a different run or has
    another format."""
    with np.load(path) as data:
        saved = json.loads(str(data["fingerprint"]))
        arrays = {k: data[k] for k in data.files if k not in ("fingerprint", "format")}
        version = int(data["format"]) if "format" in data.files else 1
    if version != FORMAT:
        raise ValueError(
            f"{path}: cannot resume, the checkpoint has format {version} (this jaxsoft reads format {FORMAT}); "
            "start the run again (overwrite=True, or `jaxsoft montecarlo --force`)"
        )
    if saved != fingerprint:
        differ = sorted(k for k in set(saved) | set(fingerprint) if saved.get(k) != fingerprint.get(k))
        raise ValueError(f"{path}: cannot resume, the saved run differs in {', '.join(differ)}")
    return arrays


def load_trajectories(out):
    """All stored rollouts of a run folder, concatenated in sample order: `{name: array}`."""
    files = sorted((Path(out) / "trajectories").glob("chunk_*.npz"))
    if not files:
        raise FileNotFoundError(f"{out}: no stored trajectories (run with store_trajectories=True)")
    parts = []
    for file in files:
        with np.load(file) as data:
            parts.append({k: data[k] for k in data.files})
    merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "t"}
    merged["t"] = parts[0]["t"]
    order = np.argsort(merged["index"], kind="stable")
    return {k: (v if k == "t" else v[order]) for k, v in merged.items()}


def remove_stale(out, n_chunks, n_processes, keep_trajectories):
    """Before a fresh run in `out`: delete a previous run's files that the new one would
    not overwrite (states for other process counts, trajectory chunks beyond `n_chunks`,
    or all trajectory chunks unless `keep_trajectories`)."""
    out = Path(out)
    for path in out.glob("state_p*of*.npz"):
        if not path.name.endswith(f"of{n_processes}.npz"):
            path.unlink()
    for path in (out / "trajectories").glob("chunk_*.npz"):
        if not keep_trajectories or int(path.stem.split("_")[1]) >= n_chunks:
            path.unlink()
