"""Experiment logs: what a real set-up records (markers, a pose, raw actuator inputs).

Files. CSV: an observation file with a time column `t` and one column per observed
coordinate, `m1_x, m1_z, ...` for the sidecar's markers and `<name>_x, <name>_z,
<name>_theta` for its pose (`tip` by default); the raw inputs `u1..uK` with their own `t`
either in the same file (one rate) or in the CSV named by the sidecar's `inputs_file`
(relative to the log, e.g. inputs at 500 Hz, markers at 120 Hz). NPZ: arrays `t_obs`,
`obs` `(F, K)` (columns in the CSV order) and optional `t_u`, `u` `(T, K_u)`.

Sidecar (JSON or TOML beside the log, as `jaxsoft.io`): `n_sections`, `section_mass_kg`,
`gravity_m_s2`, and

- `markers`: a list, each `{"arc_length_m": s}` (from the base, measured at the section
  lengths `section_lengths_m`) or `{"section": i, "fraction": lam}` (1-based section, label
  in [0, 1]), with an optional `"offset_m": [along, normal]` in the backbone frame;
- `pose`: optional `{"section": i, "fraction": lam, "name": "tip"}`;
- `section_lengths_m`: `(N,)` the arm's section lengths when the markers were placed
  (also the start of the kinematic inversion);
- `marker_noise_m`, `angle_noise_rad`: measurement noise (optional);
- `inputs`: one entry per input column, `{"unit": "N" | "Pa" | "kPa" | "bar", ...}` (the
  actuator the channel drives is described there too, see `jaxsoft.actuation`).

Marker and pose samples may be NaN (occlusion, an empty cell): masked, not refused.
Everything else is validated and raises `LogError` naming the file, column and sample:
times not finite or not increasing, inputs not uniformly sampled or not finite, a
marker beyond the arm or on a section it does not have, units not understood.
Inputs are converted to SI (N, Pa) on load. Files are only read.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from io import BytesIO
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxsoft.actuation import AxialForce, Chamber, Channels, Couple, Tendon, check_actuators
from jaxsoft.inversion import invert_markers, reprojection_rmse
from jaxsoft.io import SAMPLING_TOLERANCE, LogError, _read_sidecar, sidecar_path, write_atomic, write_json
from jaxsoft.models.pcc import PCC
from jaxsoft.observe import ARC_ROUNDING, Markers, Pose, observation_names

# Input units understood, with their factor to SI (N for forces and tensions, Pa for pressures).
INPUT_UNITS = {"N": 1.0, "Pa": 1.0, "kPa": 1e3, "bar": 1e5, "N m": 1.0}


@dataclasses.dataclass(frozen=True)
class ExperimentLog:
    """One recorded experiment, in SI units.

    `t` `(F,)` s observation times (increasing); `y` `(F, K)` observations in
    `observation_names(sensors)` order, m and rad, NaN where not seen; `sensors` the
    `Markers` / `Pose` the sidecar describes; `t_u` `(T,)` s, uniformly sampled, and `u`
    `(T, K_u)` the raw inputs in N or Pa (None when the log has none); `meta` the sidecar;
    `source` the observation file's path.
    """

    t: np.ndarray
    y: np.ndarray
    sensors: tuple
    t_u: np.ndarray | None
    u: np.ndarray | None
    meta: dict
    source: str

    @property
    def n_sections(self) -> int:
        return int(self.meta["n_sections"])

    @property
    def names(self):
        return observation_names(self.sensors, self.n_sections)

    @property
    def section_lengths(self):
        """`(N,)` m: the sidecar's `section_lengths_m`, or None."""
        value = self.meta.get("section_lengths_m")
        return None if value is None else np.asarray(value, float)

    @property
    def noise_std(self):
        """`(K,)` observation noise (m, rad) from the sidecar, or None."""
        return observation_noise(self.meta, self.names)


def observation_noise(meta, names):
    """`(K,)` noise std per observed column `names` from a sidecar's `marker_noise_m` and
    `angle_noise_rad` (default: the marker noise) for `_theta` columns; None without
    `marker_noise_m`."""
    position = meta.get("marker_noise_m")
    if position is None:
        return None
    angle = meta.get("angle_noise_rad", position)
    return np.array([angle if name.endswith("_theta") else position for name in names], float)


def load_experiment(path, sidecar=None):
    """Read and validate an experiment log (see the module docstring).

    **Returns:** an `ExperimentLog`. **Raises:** `LogError` naming the file, column and
    sample; `FileNotFoundError` if a file does not exist.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"log {path} not found")
    meta = _read_sidecar(path, sidecar)
    where = meta.get("_sidecar", str(path))
    if "n_sections" not in meta:
        raise LogError(f"{where}: an experiment log's sidecar must give n_sections")
    n = int(meta["n_sections"])
    sensors = sensors_from_meta(meta, n, where)
    names = observation_names(sensors, n)
    k_u = len(meta.get("inputs", []))
    scale = input_scale(meta, where)
    if k_u:
        actuators_from_meta(meta, n, where)
    input_names = [f"u{j}" for j in range(1, k_u + 1)]
    if path.suffix.lower() == ".npz":
        t, y, t_u, u = _read_npz(path, len(names), k_u)
    else:
        t, y, t_u, u = _read_csv_streams(path, meta, names, input_names)
    _check_times(path, "t", t)
    if not np.all(np.isfinite(y) | np.isnan(y)):
        row, col = np.argwhere(~(np.isfinite(y) | np.isnan(y)))[0]
        raise LogError(f"{path}: column {names[col]!r}, sample {row}: {y[row, col]} is infinite")
    if u is not None:
        inputs_source = meta.get("inputs_file", path)
        _check_times(inputs_source, "t", t_u)
        _check_uniform(inputs_source, t_u)
        bad = np.argwhere(~np.isfinite(u))
        if bad.size:
            row, col = bad[0]
            raise LogError(
                f"{inputs_source}: column {input_names[col]!r}, sample {row}: {u[row, col]} is not finite"
            )
        u = u * scale[None, :]
    return ExperimentLog(t=t, y=y, sensors=sensors, t_u=t_u, u=u, meta=meta, source=str(path))


def invert_experiment(log, model=None, chunks=None):
    """Joint vectors per frame of an experiment log (`jaxsoft.inversion.invert_markers`,
    started from the sidecar's `section_lengths_m`, straight), weighted by its noise.

    **Returns:** `(inversion, rmse)`: the `Inversion` and `reprojection_rmse` per point.
    """
    model = PCC(log.n_sections) if model is None else model
    if log.section_lengths is None:
        raise LogError(
            f"{log.meta.get('_sidecar', log.source)}: section_lengths_m is needed to start the inversion"
        )
    q0 = np.concatenate([log.section_lengths, np.zeros(log.n_sections)])
    options = {} if chunks is None else {"chunks": int(chunks)}
    try:
        result = invert_markers(model, log.y, log.sensors, q0, noise_std=log.noise_std, **options)
    except ValueError as error:
        raise LogError(f"{log.source}: {error}") from None
    return result, reprojection_rmse(result, log.sensors, log.n_sections)


def write_experiment(path, t, y, meta, t_u=None, u=None, force=False):
    """Write an experiment log: the observations at `path` and its JSON sidecar; a `path`
    ending in `.npz` holds both streams (`t_obs`, `obs`, `t_u`, `u`), a CSV the
    observations and, when the inputs have their own times, `<stem>_inputs.csv` the inputs
    (named in the sidecar).

    **Arguments:** `t` `(F,)` s, `y` `(F, K)` in the column order of the sidecar's sensors
    (NaN: not seen); `meta` the sidecar (`n_sections`, `markers`, `pose`, `inputs`, ...);
    `t_u` `(T,)`, `u` `(T, K_u)` raw inputs in the units `meta["inputs"]` gives; with
    `t_u` None they share `t`. Files are written atomically; `FileExistsError` unless `force`.

    **Returns:** the paths written.
    """
    path = Path(path)
    meta = dict(meta)
    n = int(meta["n_sections"])
    names = observation_names(sensors_from_meta(meta, n, str(path)), n)
    t, y = np.asarray(t, float), np.asarray(y, float)
    if y.shape != (t.shape[0], len(names)):
        raise ValueError(f"write_experiment: y must have shape ({t.shape[0]}, {len(names)}) for {names}")
    written = [path, sidecar_path(path)]
    if path.suffix.lower() == ".npz":
        streams = {"t_obs": t, "obs": y}
        if u is not None:
            streams |= {"t_u": t if t_u is None else np.asarray(t_u, float), "u": np.asarray(u, float)}
        buffer = BytesIO()
        np.savez(buffer, **streams)
        write_atomic(path, buffer.getvalue(), force=force)
    else:
        columns, header = [t[:, None], y], ["t", *names]
        if u is not None:
            u = np.asarray(u, float)
            input_names = [f"u{j}" for j in range(1, u.shape[1] + 1)]
            if t_u is None:
                columns.append(u)
                header += input_names
            else:
                inputs = path.with_name(f"{path.stem}_inputs.csv")
                meta["inputs_file"] = inputs.name
                table = np.concatenate([np.asarray(t_u, float)[:, None], u], 1)
                _write_csv(inputs, ["t", *input_names], table, force)
                written.append(inputs)
        _write_csv(path, header, np.concatenate(columns, axis=1), force)
    write_json(sidecar_path(path), meta, force=force)
    return written


def _write_csv(path, header, table, force):
    lines = [",".join(header)] + [",".join(repr(float(x)) for x in row) for row in table]
    write_atomic(path, "\n".join(lines) + "\n", force=force)


def sensors_from_meta(meta, n_sections, where):
    """The `Markers` (and `Pose`) a sidecar describes; `LogError` for a bad entry."""
    entries = meta.get("markers", [])
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise LogError(f"{where}: markers must be a list of tables, got {entries!r}")
    lengths = meta.get("section_lengths_m")
    if lengths is not None:
        lengths = np.asarray(lengths, float)
        if lengths.shape != (n_sections,) or not np.all(lengths > 0):
            raise LogError(f"{where}: section_lengths_m must be {n_sections} positive lengths, got {lengths}")
    section, fraction, offset = [], [], []
    for m, entry in enumerate(entries, start=1):
        offset.append(entry.get("offset_m", [0.0, 0.0]))
        if "arc_length_m" in entry:
            if lengths is None:
                raise LogError(f"{where}: marker m{m} gives arc_length_m, which needs section_lengths_m")
            arc = float(entry["arc_length_m"])
            if not 0.0 <= arc <= lengths.sum() * (1 + ARC_ROUNDING):  # the tip, whatever the sum's rounding
                raise LogError(
                    f"{where}: marker m{m} at arc length {arc:g} m is beyond the arm (0 to {lengths.sum():g} m)"
                )
            one = Markers.at_arc([arc], lengths)
            section.append(one.section[0])
            fraction.append(float(one.fraction[0]))
        elif "section" in entry and "fraction" in entry:
            section.append(int(entry["section"]) - 1)
            fraction.append(float(entry["fraction"]))
        else:
            raise LogError(f"{where}: marker m{m} needs arc_length_m, or section and fraction; got {entry}")
    sensors = []
    if entries:
        try:
            sensors.append(Markers.create(section, fraction, offset))
        except ValueError as error:
            raise LogError(f"{where}: {error}") from None
        for m, i in enumerate(section, start=1):
            if i >= n_sections:
                raise LogError(
                    f"{where}: marker m{m} is on section {i + 1}, but the arm has {n_sections} sections"
                )
    pose = meta.get("pose")
    if pose is not None:
        i = int(pose.get("section", n_sections))
        if not 1 <= i <= n_sections:
            raise LogError(f"{where}: pose is on section {i}, but the arm has {n_sections} sections")
        lam = float(pose.get("fraction", 1.0))
        if not 0.0 <= lam <= 1.0:
            raise LogError(f"{where}: pose fraction {lam} is outside [0, 1]")
        sensors.append(Pose(fraction=lam, section=i - 1, name=str(pose.get("name", "tip"))))
    if not sensors:
        raise LogError(f"{where}: the sidecar describes no markers and no pose (keys 'markers', 'pose')")
    return tuple(sensors)


def actuators_from_meta(meta, n_sections, where):
    """`(actuators, channels)` of the sidecar's `inputs` (one actuator per channel):
    `{"actuator": {"kind": "tendon", "offset_m": r, "last_section": i}}` or
    `{"actuator": {"kind": "chamber", "offset_m": r, "area_m2": A, "sections": [a, b]}}`,
    `{"actuator": {"kind": "axial", "sections": [a, b]}}` (a tension, N) or
    `{"actuator": {"kind": "couple", "sections": [a, b]}}` (a couple, N m)
    (sections 1-based), with optional `"gain"`, `"offset"` (in SI units of the actuator),
    `"lag_s"` per channel. `LogError` for a kind not understood, a missing key or a
    section the arm does not have."""
    actuators, gain, offset, lag = [], [], [], []
    for j, entry in enumerate(meta.get("inputs", []), start=1):
        spec = entry.get("actuator") if isinstance(entry, dict) else None
        if not isinstance(spec, dict):
            raise LogError(
                f"{where}: input u{j} names no actuator (a table with kind tendon, chamber, axial or couple)"
            )
        kind = spec.get("kind")
        try:
            if kind == "tendon":
                actuators.append(Tendon(jnp.asarray(float(spec["offset_m"])), int(spec["last_section"]) - 1))
            elif kind == "chamber":
                first, last = (int(i) - 1 for i in spec["sections"])
                actuators.append(
                    Chamber(
                        jnp.asarray(float(spec["offset_m"])), jnp.asarray(float(spec["area_m2"])), first, last
                    )
                )
            elif kind in ("axial", "couple"):
                first, last = (int(i) - 1 for i in spec["sections"])
                actuators.append((AxialForce if kind == "axial" else Couple)(first, last))
            else:
                raise LogError(
                    f"{where}: input u{j}: actuator kind {kind!r} not understood (tendon, chamber, axial, couple)"
                )
        except KeyError as error:
            raise LogError(f"{where}: input u{j}: the {kind} actuator needs {error.args[0]!r}") from None
        gain.append(float(entry.get("gain", 1.0)))
        offset.append(float(entry.get("offset", 0.0)))
        lag.append(float(entry.get("lag_s", 0.0)))
    try:
        check_actuators(actuators, n_sections)
    except ValueError as error:
        raise LogError(f"{where}: {str(error).replace('actuator ', 'input u', 1)}") from None
    if any(value < 0 for value in lag):
        raise LogError(f"{where}: lag_s must be >= 0, got {lag}")
    return tuple(actuators), Channels(jnp.asarray(gain), jnp.asarray(offset), jnp.asarray(lag))


def input_scale(meta, where):
    """`(K_u,)` factors from each input channel's unit to SI; `LogError` for a unit not understood."""
    scale = []
    for j, entry in enumerate(meta.get("inputs", []), start=1):
        unit = entry.get("unit") if isinstance(entry, dict) else None
        if unit not in INPUT_UNITS:
            raise LogError(
                f"{where}: input u{j}: unit {unit!r} not understood (use one of {', '.join(INPUT_UNITS)})"
            )
        scale.append(INPUT_UNITS[unit])
    return np.asarray(scale, float)


def _read_npz(path, k, k_u):
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: np.array(data[key], dtype=float) for key in data.files}
    except Exception as error:  # noqa: BLE001 (np.load raises zipfile, pickle, OS errors...)
        raise LogError(
            f"{path}: not a readable NPZ file of numbers ({type(error).__name__}: {error})"
        ) from None
    for key in ("t_obs", "obs") + (("t_u", "u") if k_u else ()):
        if key not in arrays:
            raise LogError(f"{path}: missing array {key!r} (found {sorted(arrays)})")
    t, y = arrays["t_obs"], arrays["obs"]
    if t.ndim != 1 or y.shape != (t.shape[0], k):
        raise LogError(f"{path}: expected t_obs (F,) and obs (F, {k}), got {t.shape} and {y.shape}")
    if not k_u:
        return t, y, None, None
    t_u, u = arrays["t_u"], arrays["u"]
    if t_u.ndim != 1 or u.shape != (t_u.shape[0], k_u):
        raise LogError(f"{path}: expected t_u (T,) and u (T, {k_u}), got {t_u.shape} and {u.shape}")
    return t, y, t_u, u


def _read_csv_streams(path, meta, names, input_names):
    """`(t, y, t_u, u)` from the observation CSV and, if named, the inputs CSV."""
    table = _read_table(path)
    t, y = _columns(path, table, ["t"], nan_ok=False)[:, 0], _columns(path, table, names, nan_ok=True)
    if not input_names:
        return t, y, None, None
    if "inputs_file" in meta:
        inputs_path = path.parent / str(meta["inputs_file"])
        if not inputs_path.is_file():
            raise FileNotFoundError(f"{meta['_sidecar']}: inputs_file {inputs_path} not found")
        inputs = _read_table(inputs_path)
        meta["inputs_file"] = str(inputs_path)
        return (
            t,
            y,
            _columns(inputs_path, inputs, ["t"], False)[:, 0],
            _columns(inputs_path, inputs, input_names, False),
        )
    return t, y, t, _columns(path, table, input_names, nan_ok=False)


def _read_table(path):
    """`(header index, rows)` of a CSV file, rows as `(line number, cells)`."""
    try:
        text = Path(path).read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as error:
        raise LogError(f"{path}: not a UTF-8 text file ({error})") from None
    rows = [
        (i, row)
        for i, row in enumerate(csv.reader(text.splitlines()), start=1)
        if any(c.strip() for c in row)
    ]
    if len(rows) < 2:
        raise LogError(f"{path}: expected a header row and samples")
    header = [name.strip() for name in rows[0][1]]
    index = {}
    for position, name in enumerate(header):
        if name in index:
            raise LogError(f"{path}: line {rows[0][0]}: column {name!r} appears twice")
        index[name] = position
    for number, row in rows[1:]:
        if len(row) != len(header):
            raise LogError(
                f"{path}: line {number}: {len(row)} fields, the header has {len(header)} (truncated row?)"
            )
    return index, rows


def _columns(path, table, names, nan_ok):
    """`(rows, len(names))` floats; an empty cell or NaN is allowed only where `nan_ok`."""
    index, rows = table
    missing = [name for name in names if name not in index]
    if missing:
        raise LogError(
            f"{path}: line {rows[0][0]}: missing column(s) {', '.join(missing)} (header: {', '.join(index)})"
        )
    out = np.empty((len(rows) - 1, len(names)))
    for r, (number, row) in enumerate(rows[1:]):
        for c, name in enumerate(names):
            cell = row[index[name]].strip()
            try:
                value = float(cell) if cell else math.nan
            except ValueError:
                raise LogError(f"{path}: line {number}, column {name!r}: {cell!r} is not a number") from None
            if not nan_ok and not math.isfinite(value):
                raise LogError(
                    f"{path}: line {number}, column {name!r}: {cell!r} is not finite (NaN, inf or empty)"
                )
            out[r, c] = value
    return out


def _check_times(path, name, t):
    bad = np.argwhere(~np.isfinite(t))
    if bad.size:
        raise LogError(f"{path}: column {name!r}, sample {bad[0, 0]}: {t[bad[0, 0]]} is not finite")
    if t.shape[0] < 2:
        raise LogError(f"{path}: column {name!r}: {t.shape[0]} sample(s), need at least 2")
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0)) + 1
        raise LogError(
            f"{path}: column {name!r}, sample {k}: time {t[k]} does not increase (previous {t[k - 1]})"
        )


def _check_uniform(path, t):
    steps = np.diff(t)
    median = float(np.median(steps))
    off = np.abs(steps - median) > SAMPLING_TOLERANCE * median
    if np.any(off):
        k = int(np.argmax(off)) + 1
        raise LogError(
            f"{path}: column 't', sample {k}: input step {steps[k - 1]:g} s differs from the median "
            f"{median:g} s by more than {SAMPLING_TOLERANCE:.1%} (inputs must be uniformly sampled)"
        )
