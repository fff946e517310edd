"""`jaxsoft simulate CONFIG.toml [--out DIR] [--force]`: one rollout from a TOML file,
written as a log (CSV + JSON sidecar, the format `jaxsoft identify` reads) and PNG plots.

Config layout (see `examples/*.toml`; relative paths are relative to the config file):

    params_file = "params.json"   optional: Params fields from `jaxsoft identify` (JSON or TOML)
    [model]    kind = "pcc" | "paper2007", n_sections = 3
    [params]   preset = "soft_arm" | "paper2007" (with total_mass, kg), and/or Params fields
               (mass, kb, ke, rest_length, damping, gravity); these override params_file
    [initial]  q0 (2N,) m and 1/m (default: rest lengths, zero curvature), qd0 (default 0)
    [inputs]   kind = "none" | "signals" | "table" | "computed_torque"
               signals: [[inputs.signals]] type = "sinusoid" | "step" | "multisine" | "chirp",
                        joint = 1..2N or "d1".."dN", "kappa1".."kappaN", and the signal's
                        arguments (see `jaxsoft.control`); signals on one joint add up
               table:   file = CSV with columns t, tau1..tau2N; interpolation = "linear" | "zoh"
               computed_torque: kp, kv (scalar or (2N,)), and target = (2N,) or
                        desired = { offset, amplitude, period, phase }: per joint
                        q_d = offset + amplitude sin(2 pi t / period + phase)
    [run]      dt (s), t1 (s), save_every = 1, solver = "rk4" | "semi_implicit_euler",
               dtype = "float64" | "float32"
"""

from __future__ import annotations

import json
import sys
import tomllib
from pathlib import Path

from jaxsoft.config import check_keys as _check_keys
from jaxsoft.config import model_from_table, params_from_table, read_toml
from jaxsoft.config import positive as _positive
from jaxsoft.config import vector as _vector

LOG_NAME = "trajectory.csv"
_TABLES = {"model", "params", "params_file", "initial", "inputs", "run"}
_SIGNAL_ARGS = {
    "sinusoid": ({"amplitude", "period"}, {"phase", "offset"}),
    "step": ({"amplitude"}, {"t_step", "offset"}),
    "multisine": ({"amplitudes", "frequencies"}, {"phases"}),
    "chirp": ({"amplitude", "f0", "f1", "duration"}, {"t_start"}),
}


def register(subparsers):
    parser = subparsers.add_parser(
        "simulate",
        help="one rollout from a TOML config: log CSV + sidecar and PNG plots",
        description="Simulate an arm from a config (see examples/*.toml); writes trajectory.csv, "
        "trajectory.json and PNG plots to the output folder.",
    )
    parser.add_argument("config", help="config file (TOML)")
    parser.add_argument("--out", help="output folder (default: <config stem>_simulate next to the config)")
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs")
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    parser.set_defaults(run=run)


def read_params_file(path):
    """Params fields from a JSON or TOML file (`jaxsoft identify`'s params.json); other keys ignored."""
    from jaxsoft.params import _FIELDS

    path = Path(path)
    text = path.read_text()
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as error:
        raise ValueError(f"{path}: cannot parse: {error}") from None
    values = {name: data[name] for name in _FIELDS if name in data}
    if not values:
        raise ValueError(f"{path}: no Params fields ({', '.join(_FIELDS)}) found")
    return values


def _joint(value, n_sections, where):
    names = [f"d{i}" for i in range(1, n_sections + 1)] + [f"kappa{i}" for i in range(1, n_sections + 1)]
    if isinstance(value, str) and value in names:
        return names.index(value)
    if isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= 2 * n_sections:
        return value - 1
    raise ValueError(f"{where}: joint must be 1..{2 * n_sections} or one of {names}, got {value!r}")


def _signals(specs, n_sections):
    from jaxsoft import control

    if not isinstance(specs, list) or not specs:
        raise ValueError("[inputs]: kind = 'signals' needs at least one [[inputs.signals]] entry")
    parts = []
    for i, spec in enumerate(specs):
        where = f"[[inputs.signals]] #{i + 1}"
        spec = dict(spec) if isinstance(spec, dict) else {}
        kind = spec.pop("type", None)
        if kind not in _SIGNAL_ARGS:
            raise ValueError(f"{where}: type must be one of {sorted(_SIGNAL_ARGS)}, got {kind!r}")
        joint = _joint(spec.pop("joint", None), n_sections, where)
        required, optional = _SIGNAL_ARGS[kind]
        _check_keys(spec, optional, where, required)
        parts.append(control.on_joint(getattr(control, kind)(**spec), joint, 2 * n_sections))
    return control.add(*parts)


def _table(table, base, n_sections):
    import numpy as np

    from jaxsoft.inputs import InputTable

    _check_keys(table, {"interpolation"}, "[inputs]", {"kind", "file"})
    path = base / table["file"]
    names = ["t"] + [f"tau{i}" for i in range(1, 2 * n_sections + 1)]
    try:
        data = np.genfromtxt(path, delimiter=",", names=True)
    except ValueError as error:
        raise ValueError(f"{path}: cannot read the CSV: {error}") from None
    missing = [name for name in names if name not in (data.dtype.names or ())]
    if missing:
        raise ValueError(f"{path}: missing columns {missing}")
    t = np.atleast_1d(data["t"])
    tau = np.stack([np.atleast_1d(data[name]) for name in names[1:]], axis=1)
    if t.size < 2 or np.any(np.diff(t) <= 0) or not np.all(np.isfinite(tau)):
        raise ValueError(f"{path}: need >= 2 rows, strictly increasing t and finite tau")
    return InputTable(t, tau, table.get("interpolation", "linear"))


def _desired(table, n_sections):
    import jax.numpy as jnp

    n = 2 * n_sections
    if "target" in table:
        target = _vector(table["target"], n, "[inputs] target")
        return lambda t: jnp.asarray(target, jnp.result_type(t, float)) + 0 * t
    spec = table.get("desired")
    if spec is None:
        raise ValueError(
            "[inputs]: computed_torque needs target = [...] or desired = {offset, amplitude, period}"
        )
    _check_keys(spec, {"amplitude", "phase"}, "[inputs] desired", {"offset", "period"})
    offset = _vector(spec["offset"], n, "[inputs] desired.offset")
    amplitude = _vector(spec.get("amplitude", 0.0), n, "[inputs] desired.amplitude")
    phase = _vector(spec.get("phase", 0.0), n, "[inputs] desired.phase")
    period = _vector(spec["period"], n, "[inputs] desired.period")
    if not (period > 0).all():
        raise ValueError("[inputs] desired.period must be positive")

    def desired(t):
        return offset + amplitude * jnp.sin(2 * jnp.pi * t / period + phase)

    return desired


def _inputs(table, base, model, params):
    from jaxsoft.control import ComputedTorque

    kind = table.get("kind", "none")
    n = model.n_sections
    if kind == "none":
        _check_keys(table, {"kind"}, "[inputs]")
        return None, None
    if kind == "signals":
        _check_keys(table, {"kind", "signals"}, "[inputs]")
        return _signals(table.get("signals"), n), None
    if kind == "table":
        return _table(table, base, n), None
    if kind == "computed_torque":
        _check_keys(table, {"kind", "kp", "kv", "target", "desired"}, "[inputs]")
        desired = _desired(table, n)
        gains = {
            k: _vector(table.get(k.lower(), d), 2 * n, f"[inputs] {k.lower()}")
            for k, d in (("Kp", 100.0), ("Kv", 1.0))
        }
        return ComputedTorque(model, params, desired, **gains), desired
    raise ValueError(f"[inputs]: kind must be 'none', 'signals', 'table' or 'computed_torque', got {kind!r}")


def load_config(path):
    """Parse and validate a simulate config: a dict with `model`, `params`, `q0`, `qd0`,
    `inputs`, `desired` (or None), `run` (`dt`, `t1`, `save_every`, `solver`) and `dtype`."""
    import jax
    import numpy as np

    path = Path(path)
    config = read_toml(path)
    _check_keys(config, _TABLES, str(path))
    model = model_from_table(config.get("model", {}))
    kind = config.get("model", {}).get("kind", "pcc")
    n_sections = model.n_sections

    run = dict(config.get("run", {}))
    _check_keys(run, {"save_every", "solver", "dtype"}, "[run]", {"dt", "t1"})
    dtype = run.pop("dtype", "float64")
    if dtype not in ("float32", "float64"):
        raise ValueError(f"[run]: dtype must be 'float32' or 'float64', got {dtype!r}")
    jax.config.update("jax_enable_x64", dtype == "float64")
    dt, t1 = _positive(run, "dt", "[run]"), _positive(run, "t1", "[run]")
    save_every = run.get("save_every", 1)
    if isinstance(save_every, bool) or not isinstance(save_every, int) or save_every < 1:
        raise ValueError(f"[run]: save_every must be a positive integer, got {save_every!r}")
    run_args = {"dt": dt, "t1": t1, "save_every": save_every, "solver": run.get("solver", "rk4")}

    file_values = {}
    if "params_file" in config:
        file_values = read_params_file(path.parent / config["params_file"])
    params = params_from_table(config.get("params", {}), n_sections, file_values).astype(dtype)

    initial = config.get("initial", {})
    _check_keys(initial, {"q0", "qd0"}, "[initial]")
    q0 = _vector(
        initial.get("q0", list(np.asarray(params.rest_length)) + [0.0] * n_sections),
        2 * n_sections,
        "[initial] q0",
    )
    if np.any(q0[:n_sections] <= 0):
        raise ValueError(f"[initial] q0: section lengths must be positive, got {q0[:n_sections].tolist()}")
    qd0 = _vector(initial.get("qd0", 0.0), 2 * n_sections, "[initial] qd0")
    inputs, desired = _inputs(dict(config.get("inputs", {})), path.parent, model, params)
    return {
        "model": model, "model_kind": kind, "params": params, "q0": q0.astype(dtype), "qd0": qd0.astype(dtype),
        "inputs": inputs, "desired": desired, "run": run_args, "dtype": dtype,
    }  # fmt: skip


def _progress(stream, t1):
    def report(fraction):
        stream.write(f"\rsimulate: {100 * fraction:5.1f}% (t = {fraction * t1:.4g} of {t1:.4g} s)")
        if fraction >= 1:
            stream.write("\n")
        stream.flush()

    return report


def run(args) -> int:
    import numpy as np

    from jaxsoft import io, plot
    from jaxsoft.control import tracking_error
    from jaxsoft.integrate import NONFINITE, simulate_in_chunks
    from jaxsoft.models.analysis import fastest_mode_and_rate
    from jaxsoft.params import _FIELDS

    config_path = Path(args.config)
    out = Path(args.out) if args.out else config_path.parent / f"{config_path.stem}_simulate"
    spec = load_config(config_path)
    model, params, runargs = spec["model"], spec["params"], spec["run"]
    outputs = [out / LOG_NAME, io.sidecar_path(out / LOG_NAME)]
    outputs += [out / f"{name}.png" for name in plot.plot_names(spec["desired"] is not None)]
    existing = [str(p) for p in outputs if p.exists()]
    if existing and not args.force:
        raise FileExistsError(f"{', '.join(existing)} exist (use --force to overwrite)")

    progress = None if args.quiet else _progress(sys.stderr, runargs["t1"])
    traj = simulate_in_chunks(
        model, params, spec["q0"], spec["qd0"], spec["inputs"], **runargs, progress=progress
    )
    status = {
        "code": int(traj.status.code), "step": int(traj.status.step),
        "time_s": None if traj.ok else float(traj.status.time), "message": traj.message(),
    }  # fmt: skip
    metadata = {
        "model": spec["model_kind"], "n_sections": model.n_sections,
        "section_mass_kg": np.asarray(params.mass).tolist(), "gravity_m_s2": float(params.gravity),
        "params": {name: np.asarray(getattr(params, name)).tolist() for name in _FIELDS},
        "dt": runargs["dt"], "t1": runargs["t1"], "save_every": runargs["save_every"], "solver": runargs["solver"],
        "dtype": spec["dtype"], "config": str(config_path), "status": status,
    }  # fmt: skip
    io.write_log(out / LOG_NAME, traj.t, traj.q, traj.tau, qd=traj.qd, metadata=metadata, force=args.force)
    errors = None if spec["desired"] is None else tracking_error(spec["desired"], traj)[0]
    plot.write_simulation_plots(out, model, traj, errors=errors, force=args.force)
    print(f"simulate: wrote {out / LOG_NAME} (+ .json) and {len(outputs) - 2} plots in {out}")
    if traj.ok:
        return 0
    omega = max(float(r) for r in fastest_mode_and_rate(model, params, spec["q0"]))
    hint = ""
    if runargs["dt"] * omega > 2.0 or int(traj.status.code) == NONFINITE:
        # RK4 is stable for omega dt below about 2.8; 0.5 keeps it accurate.
        hint = (
            f"; the fastest mode (or damping rate) at q0 is omega = {omega:.4g} 1/s, omega dt = {runargs['dt'] * omega:.3g}: "
            f"try a smaller dt (<= {0.5 / omega:.3g} s)"
        )
    print(f"simulate: rollout {traj.message()}{hint} (samples after the failure are NaN)", file=sys.stderr)
    return 1
