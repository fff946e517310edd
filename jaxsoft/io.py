"""Logs in and out: CSV (or NPZ) samples of `t, q, tau` with a JSON metadata sidecar.

CSV layout: a header row naming the columns `t, d1..dN, kappa1..kappaN, tau1..tau2N`
(optionally `dd1..ddN, dkappa1..dkappaN` for the joint rates), column order free, extra
columns ignored, one row per sample. All quantities in SI units: s, m, 1/m, N and N m^2.
The sidecar (`find_sidecar`) is the file given for the log (`sidecar=`, `--sidecar`, a job's
`sidecar` key), else the log's path with the suffix `.json`, else `.toml`: `n_sections`,
`section_mass_kg` (or `mass`), `gravity_m_s2` (or `gravity`), optional `units`,
`measurement_noise` (`{d_std_m, kappa_std_per_m}`, or `noise_std`: one value per joint)
and anything else (kept in `Log.meta`). NPZ logs hold arrays `t`, `q`, `tau`, optional `qd`.

Every problem with a log raises `LogError` (a `ValueError`) whose message names the
file and, where it applies, the line and column. Sampling must be uniform (every step
within 0.1 % of the median step, which allows rounded time stamps): non-uniform logs are
refused, not resampled, so that no fit silently uses interpolated measurements.
Units other than SI raise `LogError`, except the few listed in `_CONVERSIONS` (ms, mm,
cm, 1/mm, 1/cm), which are converted on load.
Input files are only read, never modified.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import tempfile
import tomllib
from pathlib import Path

import numpy as np

MIN_SAMPLES = 20
# Sample spacing may deviate from the median by this fraction (rounded time stamps).
SAMPLING_TOLERANCE = 1e-3


class LogError(ValueError):
    """A log or its sidecar cannot be used; the message names the file, line or column."""


@dataclasses.dataclass(frozen=True)
class Log:
    """One recorded trajectory, in SI units.

    `t` `(T,)` s, uniformly sampled; `q`, `tau` `(T, 2N)` (m, 1/m; N, N m^2); `qd`
    `(T, 2N)` or None; `meta`: the sidecar's content; `source`: the file's path.
    """

    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    qd: np.ndarray | None
    meta: dict
    source: str

    @property
    def n_sections(self) -> int:
        return self.q.shape[1] // 2

    @property
    def dt(self) -> float:
        return float((self.t[-1] - self.t[0]) / (self.t.shape[0] - 1))

    @property
    def mass(self):
        """Section masses `(N,)` kg from the sidecar, or None."""
        return _meta_array(self, ("section_mass_kg", "mass"), self.n_sections)

    @property
    def gravity(self):
        """Gravity m/s^2 from the sidecar, or None."""
        value = _first(self.meta, ("gravity_m_s2", "gravity"))
        return None if value is None else float(value)

    @property
    def noise_std(self):
        """Measurement noise standard deviation per joint `(2N,)` (m, 1/m), or None."""
        n = self.n_sections
        noise = self.meta.get("measurement_noise")
        if isinstance(noise, dict) and "d_std_m" in noise and "kappa_std_per_m" in noise:
            try:
                d_std, kappa_std = float(noise["d_std_m"]), float(noise["kappa_std_per_m"])
            except (TypeError, ValueError):
                raise LogError(
                    f"{self.meta.get('_sidecar', self.source)}: measurement_noise values must be numbers, got {noise}"
                ) from None
            return np.concatenate([np.full(n, d_std), np.full(n, kappa_std)])
        return _meta_array(self, ("noise_std",), 2 * n)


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


SIDECAR_FORMATS = {".json": "JSON", ".toml": "TOML"}


def find_sidecar(path, sidecar=None):
    """The metadata file of the log at `path`, by the lookup rule: `sidecar` if given (it
    must exist and end in `.json` or `.toml`), else `<path without suffix>.json` beside the
    log, else `.toml`, else None (no metadata).

    **Raises:** `FileNotFoundError` for a given `sidecar` that does not exist; `LogError`
    for one whose suffix is neither `.json` nor `.toml`.
    """
    if sidecar is None:
        found = [c for c in (Path(path).with_suffix(s) for s in SIDECAR_FORMATS) if c.is_file()]
        return found[0] if found else None
    sidecar = Path(sidecar)
    if sidecar.suffix.lower() not in SIDECAR_FORMATS:
        raise LogError(
            f"sidecar {sidecar} of {path}: the format is read from the suffix, .json or .toml "
            f"(got {sidecar.suffix or 'none'})"
        )
    if not sidecar.is_file():
        raise FileNotFoundError(f"sidecar {sidecar} not found (given for {path})")
    return sidecar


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
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path, obj, force=False):
    """Write `obj` as indented, strict JSON (NaN and infinities as null), atomically (see
    `write_atomic`)."""
    text = json.dumps(strict_json(obj), indent=2, allow_nan=False)
    write_atomic(path, text + "\n", force=force)


def strict_json(obj):
    """`obj` with arrays and numpy scalars as lists and numbers, non-finite floats as None."""
    if isinstance(obj, dict):
        return {key: strict_json(value) for key, value in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(value) for value in obj]
    if isinstance(obj, (np.generic, np.ndarray)) or hasattr(obj, "__array__"):
        return strict_json(np.asarray(obj).tolist()) if np.ndim(obj) else strict_json(np.asarray(obj).item())
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if obj is not None and not isinstance(obj, (str, int, float)):
        raise TypeError(f"cannot write {type(obj).__name__} to JSON")
    return obj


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


def _first(meta, keys):
    for key in keys:
        if key in meta:
            return meta[key]
    return None


def _meta_array(log, keys, size):
    value = _first(log.meta, keys)
    if value is None:
        return None
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise LogError(
            f"{log.meta.get('_sidecar', log.source)}: {keys[0]} must be numbers, got {value!r}"
        ) from None
    if array.ndim == 0:
        return np.full(size, float(array))
    if array.shape != (size,):
        raise LogError(
            f"{log.meta.get('_sidecar', log.source)}: {keys[0]} has shape {array.shape}, expected ({size},) for the "
            f"{log.n_sections} sections of {log.source}"
        )
    return array


def load_logs(paths, sidecar=None, sidecars=None):
    """`load_log` for each path; all logs must have the same number of sections.
    `sidecar`: one metadata file for every log; `sidecars`: one per path (None entries:
    the lookup rule of `find_sidecar`)."""
    paths = list(paths)
    if sidecars is None:
        sidecars = [sidecar] * len(paths)
    elif sidecar is not None or len(sidecars) != len(paths):
        raise ValueError(
            f"give sidecar or one sidecars entry per log ({len(paths)}), got {sidecar}, {sidecars}"
        )
    logs = [load_log(path, sidecar=side) for path, side in zip(paths, sidecars, strict=True)]
    if not logs:
        raise LogError("no log given")
    counts = {log.source: log.n_sections for log in logs}
    if len(set(counts.values())) > 1:
        raise LogError(f"logs disagree on the number of sections: {counts}")
    return logs


def load_log(path, sidecar=None):
    """Read and validate a CSV or NPZ log and its metadata sidecar.

    **Arguments:**
    - `path`: `.csv` (header row, see the module docstring) or `.npz`.
    - `sidecar`: metadata file (`.json` or `.toml`); default: the log's path with `.json`,
      else `.toml`, else none (then the section count comes from the columns); see
      `find_sidecar`.

    **Returns:** a `Log`. **Raises:** `LogError` naming the file, line or column;
    `FileNotFoundError` if `path` does not exist.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"log {path} not found")
    meta = _read_sidecar(path, sidecar)
    if path.suffix.lower() == ".npz":
        t, q, tau, qd = _read_npz(path)
    else:
        t, q, tau, qd = _read_csv(path, meta.get("n_sections"))
    log = Log(t=t, q=q, tau=tau, qd=qd, meta=meta, source=str(path))
    _validate(log)
    return log


def _read_sidecar(path, sidecar):
    sidecar = find_sidecar(path, sidecar)
    if sidecar is None:
        return {}
    try:
        raw = sidecar.read_bytes()
        if sidecar.suffix.lower() == ".toml":
            meta = tomllib.loads(raw.decode("utf-8"))
        else:
            meta = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, tomllib.TOMLDecodeError) as error:
        raise LogError(f"{sidecar}: not valid {SIDECAR_FORMATS[sidecar.suffix.lower()]}: {error}") from None
    if not isinstance(meta, dict):
        raise LogError(f"{sidecar}: expected an object of metadata keys, got {type(meta).__name__}")
    return _check_meta(meta, sidecar)


_SI_UNITS = {
    "t": ("s",),
    "d": ("m",),
    "kappa": ("1/m", "m^-1"),
    "tau_length": ("N",),
    "tau_curvature": ("N m^2", "N m2", "Nm^2"),
}
# Non-SI units converted on load: factor to SI.
_CONVERSIONS = {"t": {"ms": 1e-3}, "d": {"mm": 1e-3, "cm": 1e-2}, "kappa": {"1/mm": 1e3, "1/cm": 1e2}}


def _check_meta(meta, source):
    meta = dict(meta)
    if "n_sections" in meta:
        n = meta["n_sections"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise LogError(f"{source}: n_sections must be a positive integer, got {n!r}")
    for keys, size, what in (
        (("section_mass_kg", "mass"), None, "positive"),
        (("gravity_m_s2", "gravity"), 1, "finite"),
    ):
        value = _first(meta, keys)
        if value is None:
            continue
        try:
            array = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise LogError(
                f"{source}: {keys[0]} must be a number or a list of numbers, got {value!r}"
            ) from None
        if size == 1 and array.ndim != 0:
            raise LogError(f"{source}: {keys[0]} must be one number, got {value!r}")
        if not np.all(np.isfinite(array)) or (what == "positive" and np.any(array <= 0)):
            raise LogError(f"{source}: {keys[0]} must be {what}, got {value!r}")
        if size is None and "n_sections" in meta and array.ndim == 1 and array.shape[0] != meta["n_sections"]:
            raise LogError(
                f"{source}: {keys[0]} has {array.shape[0]} entries but n_sections = {meta['n_sections']}"
            )
    units = meta.get("units", {})
    if not isinstance(units, dict):
        raise LogError(f"{source}: units must be a table of quantity -> unit, got {units!r}")
    scale = {}
    for quantity, unit in units.items():
        accepted = _SI_UNITS.get(quantity)
        if accepted is None or unit in accepted:
            continue
        factor = _CONVERSIONS.get(quantity, {}).get(unit)
        if factor is None:
            raise LogError(
                f"{source}: unit {unit!r} for {quantity} is not supported: use {accepted[0]} "
                f"(or one of {sorted(_CONVERSIONS.get(quantity, {}))})"
            )
        scale[quantity] = factor
    meta["_unit_scale"] = scale
    meta["_sidecar"] = str(source)
    return meta


def _read_npz(path):
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: np.array(data[key]) for key in data.files}
    except Exception as error:  # noqa: BLE001 (np.load raises zipfile, pickle, OS errors...)
        raise LogError(f"{path}: not a readable NPZ file ({type(error).__name__}: {error})") from None
    for key in ("t", "q", "tau"):
        if key not in arrays:
            raise LogError(f"{path}: missing array {key!r} (found {sorted(arrays)})")
    out = []
    for key in ("t", "q", "tau", "qd"):
        if key not in arrays:
            out.append(None)
            continue
        array = arrays[key]
        if not np.issubdtype(array.dtype, np.number):
            raise LogError(f"{path}: array {key!r} is not numeric (dtype {array.dtype})")
        out.append(array.astype(float))
    t, q, tau, qd = out
    if t.ndim != 1:
        raise LogError(f"{path}: 't' must be one-dimensional, got shape {t.shape}")
    for key, array in (("q", q), ("tau", tau), ("qd", qd)):
        if array is None:
            continue
        if array.ndim != 2 or array.shape[0] != t.shape[0] or array.shape[1] % 2 or array.shape[1] == 0:
            raise LogError(f"{path}: {key!r} must have shape ({t.shape[0]}, 2N), got {array.shape}")
    if tau.shape != q.shape or (qd is not None and qd.shape != q.shape):
        raise LogError(f"{path}: 'tau' and 'qd' must have the shape of 'q' {q.shape}")
    _check_finite(path, {"t": t[:, None], "q": q, "tau": tau, **({"qd": qd} if qd is not None else {})})
    return t, q, tau, qd


def _check_finite(path, arrays):
    for key, array in arrays.items():
        bad = np.argwhere(~np.isfinite(array))
        if bad.size:
            row, col = bad[0]
            raise LogError(f"{path}: {key}[{row}, {col}] is {array[row, col]} (NaN or inf)")


def _read_csv(path, n_sections):
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as error:
        raise LogError(f"{path}: not a UTF-8 text file ({error})") from None
    rows = list(csv.reader(text.splitlines()))
    rows = [(number, row) for number, row in enumerate(rows, start=1) if any(cell.strip() for cell in row)]
    if not rows:
        raise LogError(f"{path}: empty file (expected a header row and samples)")
    header_line, header = rows[0]
    header = [name.strip() for name in header]
    index = {}
    for position, name in enumerate(header):
        if name in index:
            raise LogError(f"{path}: line {header_line}: column {name!r} appears twice")
        index[name] = position
    n = n_sections if n_sections is not None else _sections_from_header(path, index)
    wanted = column_names(n)
    missing = [name for name in wanted if name not in index]
    if missing:
        raise LogError(
            f"{path}: line {header_line}: missing column(s) {', '.join(missing)} for {n} sections "
            f"(header has: {', '.join(header)})"
        )
    for name in index:
        if (
            name.startswith(("d", "kappa", "tau"))
            and _is_joint_column(name)
            and _joint_number(name) > _limit(name, n)
        ):
            raise LogError(
                f"{path}: line {header_line}: column {name!r} exceeds the {n} sections of the sidecar"
            )
    rate_names = column_names(n, with_rates=True)[len(wanted) :]
    present = [name for name in rate_names if name in index]
    if present and len(present) != len(rate_names):
        missing = [name for name in rate_names if name not in index]
        raise LogError(f"{path}: line {header_line}: rate columns incomplete, missing {', '.join(missing)}")
    columns = wanted + (rate_names if present else [])
    if len(rows) < 2:
        raise LogError(f"{path}: no samples after the header")
    table = np.empty((len(rows) - 1, len(columns)))
    for r, (number, row) in enumerate(rows[1:]):
        if len(row) != len(header):
            raise LogError(
                f"{path}: line {number}: {len(row)} fields, the header has {len(header)} (truncated row?)"
            )
        for c, name in enumerate(columns):
            cell = row[index[name]].strip()
            try:
                value = float(cell)
            except ValueError:
                raise LogError(f"{path}: line {number}, column {name!r}: {cell!r} is not a number") from None
            if not math.isfinite(value):
                raise LogError(f"{path}: line {number}, column {name!r}: {cell!r} is not finite (NaN or inf)")
            table[r, c] = value
    t = table[:, 0]
    q = table[:, 1 : 2 * n + 1]
    tau = table[:, 2 * n + 1 : 4 * n + 1]
    qd = table[:, 4 * n + 1 :] if present else None
    return t, q, tau, qd


def _is_joint_column(name):
    for prefix in ("dkappa", "dd", "kappa", "tau", "d"):
        if name.startswith(prefix) and name[len(prefix) :].isdigit():
            return True
    return False


def _joint_number(name):
    return int("".join(ch for ch in name if ch.isdigit()))


def _limit(name, n):
    return 2 * n if name.startswith("tau") else n


def _sections_from_header(path, index):
    n = 0
    while f"d{n + 1}" in index:
        n += 1
    if n == 0:
        raise LogError(f"{path}: no length columns d1, d2, ... in the header (and no sidecar n_sections)")
    return n


def _validate(log):
    """Convert the freshly read arrays to SI in place, then check them (raises LogError)."""
    path, t, q = log.source, log.t, log.q
    n = log.n_sections
    declared = log.meta.get("n_sections")
    if declared is not None and declared != n:
        raise LogError(f"{path}: the sidecar says n_sections = {declared} but the log has {n} sections")
    scale = log.meta.get("_unit_scale", {})
    if scale:
        t *= scale.get("t", 1.0)
        q[:, :n] *= scale.get("d", 1.0)
        q[:, n:] *= scale.get("kappa", 1.0)
        if log.qd is not None:
            log.qd[:, :n] *= scale.get("d", 1.0) / scale.get("t", 1.0)
            log.qd[:, n:] *= scale.get("kappa", 1.0) / scale.get("t", 1.0)
    for value in (log.mass, log.noise_std):  # the properties raise LogError on a bad shape
        if value is not None and not np.all(np.isfinite(value) & (value >= 0)):
            raise LogError(f"{path}: sidecar masses and noise levels must be finite and >= 0, got {value}")
    if t.shape[0] < MIN_SAMPLES:
        raise LogError(f"{path}: only {t.shape[0]} samples: too short to fit (need at least {MIN_SAMPLES})")
    step = np.diff(t)
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        k = int(bad[0])
        kind = "repeated" if step[k] == 0 else "decreasing"
        raise LogError(
            f"{path}: time is {kind} at sample {k + 1} (t = {float(t[k])!r} then {float(t[k + 1])!r}): "
            "times must increase strictly"
        )
    median = float(np.median(step))
    off = np.flatnonzero(np.abs(step - median) > SAMPLING_TOLERANCE * median)
    if off.size:
        k = int(off[0])
        raise LogError(
            f"{path}: non-uniform sampling at sample {k + 1} (step {float(step[k])!r} s, median {median!r} s): "
            "resample the log to a uniform rate first (jaxsoft refuses to interpolate measurements)"
        )
    lengths = q[:, :n]
    bad = np.argwhere(lengths <= 0)
    if bad.size:
        row, col = bad[0]
        raise LogError(
            f"{path}: section length d{col + 1} = {float(lengths[row, col])!r} <= 0 at sample {row}"
        )
