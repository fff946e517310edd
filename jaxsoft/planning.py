"""Planned experiments: the `[experiment]` table of a `jaxsoft simulate` job, the rollout
it asks for and the experiment log (`jaxsoft.experiment`'s format) it writes.

    plan = plan_from_table(table, model, params, path, dt=..., t1=...)
    traj, t, y = simulate_plan(model, params, plan, q0, qd0, dt=..., t1=..., save_every=...)
    write_plan(folder, plan, t, y, params)

The table speaks the sidecar's vocabulary (`section_lengths_m`, `markers`, `pose`,
`marker_noise_m`, `angle_noise_rad`, `inputs` with `unit`, `actuator`, `gain`, `offset`,
`lag_s`), plus what a sidecar does not hold: each input's program (`signals`, as in
`[inputs]`, sampled at `input_rate_hz`, clipped to `min`/`max`) or the raw inputs' CSV
`inputs_file`, the `observation_rate_hz`, the noise `seed`, the tracker's `calibration`,
simulated `occlusion`s (`fraction` of the samples of each marker or pose missing, NaN,
in gaps of `mean_gap_s`; `jaxsoft.synthetic.Occlusion`, drawn from `seed`) and the log's
`format`: "csv" (`<name>.csv` and `<name>_inputs.csv`) or "npz" (`<name>.npz`, both
streams). The sidecar written is that description without those keys, and without the
channels' gain, offset and lag unless `channels_in_sidecar` (by default they are what a
fit is to find); the true values go to `<name>_true_params.json`.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft import control
from jaxsoft.actuation import Actuation
from jaxsoft.config import signal_from_table, signal_variants
from jaxsoft.experiment import (
    INPUT_UNITS,
    _check_times,
    _check_uniform,
    _columns,
    _read_table,
    actuators_from_meta,
    input_scale,
    observation_noise,
    sensors_from_meta,
    write_experiment,
)
from jaxsoft.integrate import Trajectory, simulate_in_chunks
from jaxsoft.io import LogError, write_json
from jaxsoft.models.pcc import PCC
from jaxsoft.observe import Calibration, observation_names
from jaxsoft.schema import (
    Choice,
    ConfigError,
    Each,
    Flag,
    Number,
    Pair,
    Table,
    Tagged,
    Text,
    Vector,
)
from jaxsoft.synthetic import Occlusion, observe_states

_SECTION = Number("section, counted from the base", low=1, integer=True)
_CHANNEL_KEYS = ("gain", "offset", "lag_s")
MAX_INPUT_SAMPLES = 10**8  # 0.8 GB per channel: a t1 or a rate typed wrong


def _on_arm(where, key, sections, ctx):
    """Table check helper: every section in `sections` (the value of `key`) is one the arm has."""
    n = (ctx or {}).get("N")
    for i in sections:
        if n is not None and i > n:
            raise ConfigError(
                f"{where} {key}: section {i}, but the arm has {n} sections ([model] n_sections)"
            )


def _marker_place(values, where, ctx):
    by_arc, by_label = "arc_length_m" in values, ("section" in values, "fraction" in values)
    if by_arc == any(by_label) or (any(by_label) and not all(by_label)):
        raise ConfigError(
            f"{where}: a marker needs arc_length_m, or section and fraction (not both); got {sorted(values)}"
        )
    _on_arm(where, "section", [values.get("section", 1)], ctx)


def _chamber_sections(values, where, ctx):
    first, last = values["sections"]
    _on_arm(where, "sections", [first, last], ctx)
    if first > last:
        raise ConfigError(f"{where} sections: first section {first} after the last {last}")


def _input_checks(values, where, ctx):
    if "min" in values and "max" in values and values["min"] > values["max"]:
        raise ConfigError(f"{where}: min ({values['min']}) above max ({values['max']})")
    kind, unit = values["actuator"]["kind"], values["unit"]
    if (kind == "tendon") != (unit == "N"):
        raise ConfigError(
            f"{where} unit: a {kind} takes {'a tension, N' if kind == 'tendon' else 'a pressure, Pa, kPa or bar'}, got {unit!r}"
        )


_MARKER = Table(
    "a marker: arc_length_m (at section_lengths_m) or section and fraction",
    keys={
        "arc_length_m": Number("arc length from the base, measured at section_lengths_m", "m", low=0),
        "section": _SECTION,
        "fraction": Number("label in its section (0 base end, 1 tip end)", low=0, high=1),
        "offset_m": Vector("offset [along, normal] in the backbone frame", "m", size=2, scalar=False),
    },
    checks=(_marker_place,),
)
_POSE = Table(
    "one material point's pose (x, z, theta), columns <name>_x, <name>_z, <name>_theta",
    keys={
        "section": dataclasses.replace(_SECTION, required=True),
        "fraction": Number("label in its section", low=0, high=1, default=1.0),
        "name": Text("column prefix", default="tip"),
    },
    checks=(lambda v, where, ctx: _on_arm(where, "section", [v["section"]], ctx),),
)
_ACTUATOR = Tagged(
    "what the input drives (jaxsoft.actuation)",
    tag="kind",
    required=True,
    variants={
        "tendon": Table(
            keys={
                "offset_m": Number("offset from the backbone along the normal", "m", required=True),
                "last_section": dataclasses.replace(_SECTION, doc="last section it runs through", required=True),
            },
            checks=(lambda v, where, ctx: _on_arm(where, "last_section", [v["last_section"]], ctx),),
        ),
        "chamber": Table(
            keys={
                "offset_m": Number("offset from the backbone along the normal", "m", required=True),
                "area_m2": Number("effective area", "m^2", low=0, open_low=True, required=True),
                "sections": Pair("sections it spans", first=_SECTION, second=_SECTION, names=("first", "last"),
                                 required=True),
            },
            checks=(_chamber_sections,),
        ),
    },
)  # fmt: skip
_INPUT = Table(
    "one raw input channel u_j (column u1, u2, ... in this order)",
    keys={
        "unit": Choice("unit of the raw input and of its signals", choices=tuple(INPUT_UNITS), required=True),
        "actuator": _ACTUATOR,
        "gain": Number("channel gain: effective = gain raw + offset (SI)", default=1.0),
        "offset": Number("channel offset, SI (N or Pa)", default=0.0),
        "lag_s": Number("first-order lag time constant (0: none)", "s", low=0, default=0.0),
        "min": Number("clip the raw input from below (a tendon cannot push)", "the input's unit"),
        "max": Number("clip the raw input from above", "the input's unit"),
        "signals": Each(
            "the raw input's program (they add up; a constant is a step at t_step = 0)",
            item=Tagged("one signal of the program (jaxsoft.control; signals add up, a constant is a step at t_step = 0)",
                       tag="type", variants=signal_variants("the input's unit")),
        ),
    },
    checks=(_input_checks,),
)  # fmt: skip


def _experiment_checks(values, where, ctx):
    name = values["name"]
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name) or name == "trajectory":
        raise ConfigError(
            f"{where} name: a file stem of letters, digits, _ . - (not 'trajectory'), got {name!r}"
        )
    if "markers" not in values and "pose" not in values:
        raise ConfigError(f"{where}: give markers ([[experiment.markers]]) and/or a pose ([experiment.pose])")
    if "pose" in values and "markers" in values and re.fullmatch(r"m\d+", values["pose"]["name"]):
        raise ConfigError(f"{where} pose name: {values['pose']['name']!r} is a marker's column prefix")
    if "angle_noise_rad" in values and "pose" not in values:
        raise ConfigError(
            f"{where} angle_noise_rad: only a pose has an angle, and there is no [experiment.pose]"
        )
    inputs = values.get("inputs", [])
    programs = [j for j, entry in enumerate(inputs, start=1) if "signals" in entry]
    if "inputs_file" in values:
        if not inputs:
            raise ConfigError(f"{where} inputs_file: describe its columns u1..uK by [[experiment.inputs]]")
        if programs:
            raise ConfigError(f"{where} inputs #{programs[0]} signals: the inputs come from inputs_file")
        if "input_rate_hz" in values:
            raise ConfigError(f"{where} input_rate_hz: the rate of inputs_file is its column t")
    elif inputs:
        if len(programs) < len(inputs):
            j = next(j for j in range(1, len(inputs) + 1) if j not in programs)
            raise ConfigError(f"{where} inputs #{j}: missing signals (its program), or give inputs_file")
        if "input_rate_hz" not in values:
            raise ConfigError(f"{where}: missing input_rate_hz (the rate the raw inputs are sampled at)")
    elif "input_rate_hz" in values:
        raise ConfigError(f"{where} input_rate_hz: there are no [[experiment.inputs]]")


EXPERIMENT = Table(
    "write an experiment log too (markers, pose, raw inputs; docs/experiments.md)",
    keys={
        "name": Text("file stem: <name>.csv, <name>_inputs.csv (or <name>.npz), <name>.json, "
                     "<name>_true_params.json", default="experiment"),
        "format": Choice("the log's files: csv (<name>.csv, <name>_inputs.csv) or npz (<name>.npz, both streams)",
                         choices=("csv", "npz"), default="csv"),
        "description": Text("the sidecar's description"),
        "section_lengths_m": Vector("section lengths the arc lengths are measured at (default: rest_length)", "m",
                                    size="N", scalar=False, range=Number(low=0, open_low=True)),
        "observation_rate_hz": Number("marker and pose rate", "Hz", low=0, open_low=True, required=True),
        "marker_noise_m": Number("Gaussian noise on marker and pose positions", "m", low=0, default=0.0),
        "angle_noise_rad": Number("noise on pose angles (default marker_noise_m)", "rad", low=0, open_low=True),
        "seed": Number("seed of the noise and the occlusions", low=0, integer=True, default=0),
        "input_rate_hz": Number("rate of the raw inputs' samples (with signals)", "Hz", low=0, open_low=True),
        "inputs_file": Text("CSV t, u1..uK of the raw inputs in their units, uniform, from t = 0 to t1 or beyond"),
        "channels_in_sidecar": Flag("write gain, offset, lag_s into the sidecar (known); else only the truth",
                                    default=False),
        "calibration": Table(
            "pose of the arm's base in the tracker frame and the observation delay (jaxsoft.observe)",
            keys={
                "base_m": Vector("base point in tracker coordinates", "m", size=2, default=0.0),
                "angle_rad": Number("arm frame's rotation in the tracker frame", "rad", default=0.0),
                "delay_s": Number("observations lag the inputs by", "s", low=0, default=0.0),
            },
        ),
        "occlusion": Table(
            "simulated occlusions (jaxsoft.synthetic.Occlusion): marker and pose samples missing (NaN), each "
            "marker's x, z (a pose's x, z, theta) together",
            keys={
                "fraction": Number("probability that a marker's (or the pose's) sample is missing", low=0, high=1,
                                   open_high=True, required=True),
                "mean_gap_s": Number("mean length of a gap of consecutive missing frames, at least one frame "
                                     "(default: frames independent)", "s", low=0, open_low=True),
            },
        ),
        "markers": Each("[[experiment.markers]] tables", item=_MARKER),
        "pose": _POSE,
        "inputs": Each("[[experiment.inputs]] tables, one per raw input column", item=_INPUT),
    },
    checks=(_experiment_checks,),
)  # fmt: skip


@dataclasses.dataclass(frozen=True)
class ExperimentPlan:
    """What to record of a rollout and how it is driven (from `plan_from_table`).

    `meta` the sidecar to write; `sensors` its `Markers` / `Pose`; `actuators`, `channels`
    the inputs' routing and true channels (None without inputs); `t_u` `(T,)` s and `u`
    `(T, K)` the raw inputs in the sidecar's units every `dt_u` s (None without inputs),
    `scale` `(K,)` to SI; `obs_dt` s; `noise_std` `(K_obs,)` m and rad; `seed`;
    `calibration`; `truth` the true channel and calibration values for the truth file;
    `occlusion` an `Occlusion` or None; `format` "csv" or "npz".
    """

    name: str
    meta: dict
    sensors: tuple
    actuators: tuple | None
    channels: object
    t_u: np.ndarray | None
    u: np.ndarray | None
    dt_u: float | None
    scale: np.ndarray | None
    obs_dt: float
    noise_std: np.ndarray
    seed: int
    calibration: Calibration
    truth: dict
    occlusion: Occlusion | None
    format: str

    @property
    def outputs(self):
        """File names `write_plan` writes."""
        names = [f"{self.name}.{self.format}", f"{self.name}.json", f"{self.name}_true_params.json"]
        return names + ([f"{self.name}_inputs.csv"] if self.u is not None and self.format == "csv" else [])


def _plain(value):
    """A checked config value as JSON-ready lists, floats and ints."""
    if isinstance(value, dict):
        return {key: _plain(v) for key, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in (value.tolist() if isinstance(value, np.ndarray) else value)]
    return value


def plan_from_table(table, model, params, path, *, dt, t1):
    """An `ExperimentPlan` from a checked `EXPERIMENT` table of the job file `path` (named
    in errors, `ConfigError`; relative paths are relative to its folder) for a rollout of
    `t1` s in steps of `dt` s (the input step must be a whole number of them)."""
    path = Path(path)
    where = f"{path}: [experiment]"
    if not isinstance(model, PCC):
        raise ConfigError(f"{where}: markers and poses need a continuous backbone: [model] kind = 'pcc'")
    n = model.n_sections
    lengths = np.asarray(table.get("section_lengths_m", params.rest_length), float)
    for m, marker in enumerate(table.get("markers", []), start=1):
        if marker.get("arc_length_m", 0.0) > lengths.sum():
            raise ConfigError(
                f"{where} markers #{m} arc_length_m: {marker['arc_length_m']:g} m is beyond the arm "
                f"(0 to {lengths.sum():g} m at section_lengths_m {lengths.tolist()})"
            )
    obs_dt = 1.0 / table["observation_rate_hz"]
    if obs_dt > t1:
        raise ConfigError(
            f"{where} observation_rate_hz: a frame every {obs_dt:g} s gives fewer than 2 frames in t1 = {t1} s"
        )
    occlusion = None
    if "occlusion" in table:
        occlusion = Occlusion(table["occlusion"]["fraction"], table["occlusion"].get("mean_gap_s"))
        try:
            occlusion.gap_frames(obs_dt)
        except ValueError as error:
            raise ConfigError(f"{where} occlusion {error}") from None
    meta = {"n_sections": n, "description": table.get("description", f"simulated by jaxsoft simulate {path.name}"),
            "section_mass_kg": np.asarray(params.mass).tolist(), "gravity_m_s2": float(params.gravity),
            "section_lengths_m": lengths.tolist()}  # fmt: skip
    for key in ("markers", "pose"):
        if key in table:
            meta[key] = _plain(table[key])
    if table["marker_noise_m"] > 0:
        meta["marker_noise_m"] = table["marker_noise_m"]
    if "angle_noise_rad" in table:
        meta["angle_noise_rad"] = table["angle_noise_rad"]
    inputs = [_plain(entry) for entry in table.get("inputs", [])]
    known = [{key: entry[key] for key in ("unit", "actuator", *_CHANNEL_KEYS)} for entry in inputs]
    if inputs:
        meta["inputs"] = known if table["channels_in_sidecar"] else [
            {key: entry[key] for key in ("unit", "actuator")} for entry in inputs
        ]  # fmt: skip
    try:
        sensors = sensors_from_meta(meta, n, where)
        actuators, channels = actuators_from_meta({"inputs": known}, n, where) if inputs else (None, None)
    except LogError as error:
        raise ConfigError(str(error)) from None
    t_u, u, dt_u = _raw_inputs(table, inputs, path.parent, where, dt, t1)
    calibration = table["calibration"]
    truth = {}
    if inputs:
        truth = {"gain": np.asarray(channels.gain).tolist()}
        if np.any(np.asarray(channels.offset) != 0):
            truth["offset"] = np.asarray(channels.offset).tolist()
        truth["lag_s"] = np.asarray(channels.lag).tolist()
    if np.any(calibration["base_m"] != 0) or calibration["angle_rad"] or calibration["delay_s"]:
        truth["calibration"] = _plain(calibration)
    noise = observation_noise(
        {"marker_noise_m": table["marker_noise_m"]} | meta, observation_names(sensors, n)
    )
    return ExperimentPlan(
        name=table["name"], meta=meta, sensors=sensors, actuators=actuators, channels=channels, t_u=t_u, u=u, dt_u=dt_u,
        scale=input_scale(meta, where) if inputs else None, obs_dt=obs_dt, noise_std=noise, seed=table["seed"],
        calibration=Calibration(jnp.asarray(calibration["base_m"]), jnp.asarray(calibration["angle_rad"]),
                                jnp.asarray(calibration["delay_s"])),
        truth=truth, occlusion=occlusion, format=table["format"],
    )  # fmt: skip


def _raw_inputs(table, inputs, base, where, dt, t1):
    """`(t_u (T,), u (T, K), step s)`: raw inputs in their units from the signals or
    `inputs_file`, clipped."""
    if not inputs:
        return None, None, None
    if "inputs_file" in table:
        path = base / table["inputs_file"]
        if not path.is_file():
            raise FileNotFoundError(f"{where} inputs_file: {path} not found")
        rows = _read_table(path)
        t_u = _columns(path, rows, ["t"], nan_ok=False)[:, 0]
        u = _columns(path, rows, [f"u{j}" for j in range(1, len(inputs) + 1)], nan_ok=False)
        _check_times(path, "t", t_u)
        _check_uniform(path, t_u)
        step = (t_u[-1] - t_u[0]) / (t_u.shape[0] - 1)
        if abs(t_u[0]) > 1e-9 or t_u[-1] < t1 - 1e-9:
            raise ConfigError(
                f"{path}: column 't' runs from {t_u[0]:g} to {t_u[-1]:g} s; it must cover 0 to t1 = {t1:g} s"
            )
        keep = t_u <= t1 + 0.5 * step
        t_u, u, what = t_u[keep], u[keep], f"{where} inputs_file: its step"
    else:
        step = 1.0 / table["input_rate_hz"]
        count = int(np.floor(t1 / step + 1e-9)) + 1
        if count > MAX_INPUT_SAMPLES:
            raise ConfigError(
                f"{where} input_rate_hz: {count} samples in t1 = {t1:g} s (at most {MAX_INPUT_SAMPLES:g})"
            )
        t_u = np.arange(count) * step
        signals = [control.add(*(signal_from_table(s) for s in entry["signals"])) for entry in inputs]
        u = np.stack(
            [np.asarray(jax.jit(jax.vmap(signal))(jnp.asarray(t_u)), float) for signal in signals], axis=1
        )
        what = f"{where} input_rate_hz = {table['input_rate_hz']:g}: the input step"
    ratio = step / dt
    if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-6 * ratio:
        raise ConfigError(f"{what} {step:g} s must be a whole number of [run] dt = {dt:g} s steps")
    low = [entry.get("min", -np.inf) for entry in inputs]
    high = [entry.get("max", np.inf) for entry in inputs]
    return t_u, np.clip(u, low, high), step


def simulate_plan(
    model, params, plan, q0, qd0, *, dt, t1, save_every=1, solver="rk4", inputs=None, progress=None
):
    """Roll the arm out (`simulate_in_chunks`, every step kept) driven by the plan's raw
    inputs through its actuators and channels (or by `inputs`, generalized forces, when it
    has none) and record what its sensors see.

    **Returns:** `(traj, t, y)`: the `Trajectory` saved every `save_every` steps, and the
    observation times `(F,)` s and noisy observations `(F, K_obs)` (None, None if the
    rollout failed).
    """
    dtype = jnp.asarray(q0).dtype
    if plan.u is not None:
        inputs = Actuation.of(model.n_sections, plan.actuators, jnp.asarray(plan.u * plan.scale, dtype),
                              plan.dt_u, plan.channels, t0=plan.t_u[0])  # fmt: skip
    full = simulate_in_chunks(model, params, q0, qd0, inputs, dt=dt, t1=t1, solver=solver, progress=progress)
    traj = Trajectory(*(getattr(full, name)[::save_every] for name in ("t", "q", "qd", "tau")), full.status)
    if not bool(full.ok):
        return traj, None, None
    t, y, _ = observe_states(model, full.q, full.qd, dt, plan.sensors, obs_dt=plan.obs_dt, t1=t1,
                             noise_std=plan.noise_std, seed=plan.seed, calibration=plan.calibration,
                             occlusion=plan.occlusion)  # fmt: skip
    return traj, t, y


def true_params(params, plan):
    """The truth file's content: the `Params` fields (rayleigh and loss_time when not
    zero), then the channels' gain, offset (when not zero) and lag_s and a calibration
    other than the identity."""
    names = ["mass", "kb", "ke", "rest_length", "damping"]
    names += [name for name in ("rayleigh", "loss_time") if np.any(np.asarray(getattr(params, name)) != 0)]
    truth = {name: np.asarray(getattr(params, name)).tolist() for name in names}
    return truth | {"gravity": float(params.gravity)} | plan.truth


def write_plan(folder, plan, t, y, params, force=False):
    """Write the experiment log (`write_experiment`: `<name>.csv`, `_inputs.csv`, `.json`,
    or `<name>.npz`, `.json`) and `<name>_true_params.json` in `folder`; `FileExistsError`
    unless `force`. **Returns:** the paths written."""
    folder = Path(folder)
    meta = plan.meta | {"true_params": f"{plan.name}_true_params.json"}
    paths = write_experiment(folder / plan.outputs[0], t, y, meta, t_u=plan.t_u, u=plan.u, force=force)
    truth = folder / f"{plan.name}_true_params.json"
    write_json(truth, true_params(params, plan), force=force)
    return paths + [truth]
