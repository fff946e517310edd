"""Logs in and out: CSV (or NPZ) samples of `t, q, tau` with a JSON metadata sidecar.

CSV layout: a header row naming the columns `t, d1..dN, kappa1..kappaN, tau1..tau2N`
(optionally `dd1..ddN, dkappa1..dkappaN` for the joint rates), column order free, extra
columns ignored, one row per sample. All quantities in SI units: s, m, 1/m, N and N m^2.
The sidecar is the log's path with the suffix `.json`.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np


def column_names(n_sections, with_rates=False):
    """CSV column names for an N-section log, in the order `write_log` writes them."""
    n = int(n_sections)
    names = ["t"] + [f"d{i}" for i in range(1, n + 1)] + [f"kappa{i}" for i in range(1, n + 1)]
    names += [f"tau{i}" for i in range(1, 2 * n + 1)]
    if with_rates:
        names += [f"dd{i}" for i in range(1, n + 1)] + [f"dkappa{i}" for i in range(1, n + 1)]
    return names


def sidecar_path(path):
    """The metadata sidecar of a log: the same stem with suffix `.json`."""
    return Path(path).with_suffix(".json")


def write_atomic(path, data, force=False):
    """Write `data` (str or bytes) to `path` through a temporary file in the same folder
    and `os.replace`. Raises `FileExistsError` if `path` exists and not `force`."""
    path = Path(path)
    if path.exists() and not force:
        raise FileExistsError(f"{path} exists (use --force / force=True to overwrite)")
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = "wb" if isinstance(data, bytes) else "w"
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as handle:
            handle.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path, obj, force=False):
    """Write `obj` as indented JSON, atomically (see `write_atomic`)."""
    write_atomic(path, json.dumps(obj, indent=2, default=_json_default) + "\n", force=force)


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if hasattr(value, "__array__"):
        return np.asarray(value).tolist()
    raise TypeError(f"cannot write {type(value).__name__} to JSON")


def write_log(path, t, q, tau, qd=None, metadata=None, force=False):
    """Write a log as CSV (full float precision) plus its JSON sidecar.

    **Arguments:**
    - `t`: sample times `(T,)`, s; `q`: `(T, 2N)` joint vectors (m, 1/m);
      `tau`: `(T, 2N)` generalized forces (N, N m^2); `qd`: optional `(T, 2N)` rates.
    - `metadata`: dict stored in the sidecar; `n_sections` and `units` are filled in,
      and `mass`/`gravity` may be given as `section_mass_kg`/`gravity_m_s2`.
    - `force`: overwrite existing files (otherwise `FileExistsError`).

    Both files are written atomically (temporary file in the same folder, then rename).
    """
    path = Path(path)
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    tau = np.asarray(tau, dtype=float)
    if t.ndim != 1 or q.ndim != 2 or q.shape[0] != t.shape[0] or q.shape[1] % 2:
        raise ValueError(f"write_log: expected t (T,) and q (T, 2N), got {t.shape} and {q.shape}")
    if tau.shape != q.shape:
        raise ValueError(f"write_log: tau must have the shape of q {q.shape}, got {tau.shape}")
    columns = [t[:, None], q, tau]
    if qd is not None:
        qd = np.asarray(qd, dtype=float)
        if qd.shape != q.shape:
            raise ValueError(f"write_log: qd must have the shape of q {q.shape}, got {qd.shape}")
        columns.append(qd)
    n = q.shape[1] // 2
    side = sidecar_path(path)
    for target in (path, side):
        if target.exists() and not force:
            raise FileExistsError(f"{target} exists (use --force / force=True to overwrite)")
    meta = {"n_sections": n, "units": dict(DEFAULT_UNITS)}
    meta.update(metadata or {})
    if int(meta["n_sections"]) != n:
        raise ValueError(f"write_log: metadata n_sections = {meta['n_sections']} but q has {n} sections")
    table = np.concatenate(columns, axis=1)
    lines = [",".join(column_names(n, qd is not None))]
    lines += [",".join(repr(float(x)) for x in row) for row in table]
    write_atomic(path, "\n".join(lines) + "\n", force=force)
    write_json(side, meta, force=force)


DEFAULT_UNITS = {"t": "s", "d": "m", "kappa": "1/m", "tau_length": "N", "tau_curvature": "N m^2"}
