"""`jaxsoft simulate CONFIG.toml [--out DIR] [--force]`: one rollout from a TOML file,
written as a log (CSV + JSON sidecar, the format `jaxsoft identify` reads) and PNG plots.

The config layout is `SCHEMA` (printed by `jaxsoft simulate --help-config`; see
`examples/*.toml`): optional `params_file` (Params fields from `jaxsoft identify`),
`[model]`, `[params]` (override the params_file), `[initial]`, `[inputs]` (none, signals,
table, computed_torque), `[run]` and optional `[experiment]` (`jaxsoft.planning`: also write
an experiment log of markers, a pose and raw actuator inputs, and its true parameters).
Relative paths are relative to the config file.
"""

from __future__ import annotations

import json
import sys
import tomllib
from pathlib import Path

from jaxsoft.commands._common import common_arguments
from jaxsoft.config import (
    MODEL,
    PARAMS,
    Joint,
    model_from_table,
    n_sections_of,
    params_from_table,
    q0_lengths_positive,
    signal_from_table,
    signal_variants,
    whole_steps,
)
from jaxsoft.interrupts import stop_if_signalled
from jaxsoft.outputs import check_output_folder
from jaxsoft.planning import EXPERIMENT, plan_from_table, simulate_plan, write_plan
from jaxsoft.schema import Choice, ConfigError, Each, Number, Table, Tagged, Text, Vector, check, read_toml

LOG_NAME = "trajectory.csv"
_POSITIVE = Number(low=0, open_low=True)
_JOINT = Joint("joint driven", required=True)
_SIGNALS = Tagged(
    "one input signal on one joint (jaxsoft.control); signals on one joint add up",
    tag="type",
    variants={
        name: Table(keys={"joint": _JOINT} | table.keys, checks=table.checks)
        for name, table in signal_variants("N or N m^2").items()
    },
)


def _target_or_desired(values, where, ctx):
    if ("target" in values) == ("desired" in values):
        raise ConfigError(
            f"{where}: computed_torque needs target = [...] or desired = {{offset, amplitude, period}} (one of them)"
        )


SCHEMA = Table(
    "a `jaxsoft simulate` config (relative paths are relative to the config file)",
    keys={
        "params_file": Text("Params fields from a JSON or TOML file (jaxsoft identify's params.json)"),
        "model": MODEL,
        "params": PARAMS,
        "initial": Table(
            "initial state",
            keys={
                "q0": Vector("initial lengths and curvatures (default: rest lengths, straight)", "m and 1/m",
                             size="2N"),
                "qd0": Vector("initial rates", "m/s and 1/(m s)", size="2N", default=0.0),
            },
            checks=(q0_lengths_positive,),
        ),
        "inputs": Tagged(
            "the generalized forces tau (N on lengths, N m^2 on curvatures)",
            tag="kind",
            default="none",
            variants={
                "none": Table(),
                "signals": Table(keys={"signals": Each("[[inputs.signals]] tables", item=_SIGNALS, required=True)}),
                "table": Table(keys={
                    "file": Text("CSV with columns t, tau1..tau2N", required=True),
                    "interpolation": Choice("between rows", choices=("linear", "zoh"), default="linear"),
                }),
                "computed_torque": Table(
                    keys={
                        "kp": Vector("proportional gain", "1/s^2", size="2N", default=100.0),
                        "kv": Vector("derivative gain", "1/s", size="2N", default=1.0),
                        "target": Vector("set point q_d", "m and 1/m", size="2N", scalar=False),
                        "desired": Table(
                            "q_d = offset + amplitude sin(2 pi t / period + phase), per joint",
                            keys={
                                "offset": Vector("offset", "m and 1/m", size="2N", required=True),
                                "amplitude": Vector("amplitude", "m and 1/m", size="2N", default=0.0),
                                "phase": Vector("phase", "rad", size="2N", default=0.0),
                                "period": Vector("period", "s", size="2N", range=_POSITIVE, required=True),
                            },
                        ),
                    },
                    checks=(_target_or_desired,),
                ),
            },
        ),
        "run": Table(
            "the rollout",
            required=True,
            keys={
                "dt": Number("time step", "s", low=0, open_low=True, required=True),
                "t1": Number("duration", "s", low=0, open_low=True, required=True),
                "save_every": Number("save every n-th step", low=1, integer=True, default=1),
                "solver": Choice("integrator", choices=("rk4", "semi_implicit_euler"), default="rk4"),
                "dtype": Choice("float type (float64 turns on jax_enable_x64)", choices=("float64", "float32"),
                                default="float64"),
            },
            checks=(whole_steps,),
        ),
        "experiment": EXPERIMENT,
    },
)  # fmt: skip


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
    common_arguments(parser, SCHEMA)
    parser.set_defaults(run=run, interrupted=interrupted)


def interrupted(args):
    """What an interrupt leaves: nothing (outputs are written at the end, atomically)."""
    return "nothing written (outputs are written only at the end); rerun the same command to start again"


def read_params_file(path):
    """Params fields from a JSON or TOML file (`jaxsoft identify`'s params.json); other keys ignored."""
    from jaxsoft.params import _FIELDS

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such params_file")
    text = path.read_text()
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as error:
        raise ConfigError(f"{path}: cannot parse: {error}") from None
    values = {name: data[name] for name in _FIELDS if isinstance(data, dict) and name in data}
    if not values:
        raise ConfigError(f"{path}: no Params fields ({', '.join(_FIELDS)}) found")
    return values


def _signals(specs, n_sections):
    from jaxsoft import control

    parts = [
        control.on_joint(signal_from_table(spec, skip=("joint",)), spec["joint"], 2 * n_sections)
        for spec in specs
    ]
    return control.add(*parts)


def _table(table, base, n_sections):
    import numpy as np

    from jaxsoft.inputs import InputTable

    path = base / table["file"]
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such input table ([inputs] file)")
    names = ["t"] + [f"tau{i}" for i in range(1, 2 * n_sections + 1)]
    try:
        data = np.genfromtxt(path, delimiter=",", names=True)
    except ValueError as error:
        raise ConfigError(f"{path}: cannot read the CSV: {error}") from None
    missing = [name for name in names if name not in (data.dtype.names or ())]
    if missing:
        raise ConfigError(f"{path}: missing columns {missing}")
    t = np.atleast_1d(data["t"])
    tau = np.stack([np.atleast_1d(data[name]) for name in names[1:]], axis=1)
    if t.size < 2 or np.any(np.diff(t) <= 0) or not np.all(np.isfinite(tau)):
        raise ConfigError(f"{path}: need >= 2 rows, strictly increasing t and finite tau")
    return InputTable(t, tau, table["interpolation"])


def _desired(table):
    import jax.numpy as jnp

    if "target" in table:
        target = table["target"]
        return lambda t: jnp.asarray(target, jnp.result_type(t, float)) + 0 * t
    spec = table["desired"]
    offset, amplitude, phase, period = (spec[k] for k in ("offset", "amplitude", "phase", "period"))

    def desired(t):
        return offset + amplitude * jnp.sin(2 * jnp.pi * t / period + phase)

    return desired


def _inputs(table, base, model, params):
    from jaxsoft.control import ComputedTorque

    kind = table["kind"]
    if kind == "signals":
        return _signals(table["signals"], model.n_sections), None
    if kind == "table":
        return _table(table, base, model.n_sections), None
    if kind == "computed_torque":
        desired = _desired(table)
        return ComputedTorque(model, params, desired, Kp=table["kp"], Kv=table["kv"]), desired
    return None, None


def load_config(path):
    """Parse and validate a simulate config (`SCHEMA`) before any work: a dict with `model`,
    `params`, `q0`, `qd0`, `inputs`, `desired` (or None), `run` (`dt`, `t1`, `save_every`,
    `solver`), `dtype` and `experiment` (a `jaxsoft.planning.ExperimentPlan`, or None). Problems raise `ConfigError` naming the file, table and key."""
    import jax
    import numpy as np

    path = Path(path)
    raw = read_toml(path)
    n_sections = n_sections_of(raw, path)
    config = check(raw, SCHEMA, path, {"N": n_sections})
    model = model_from_table(config["model"])
    run = config["run"]
    dtype = run.pop("dtype")
    jax.config.update("jax_enable_x64", dtype == "float64")
    file_values = {}
    if "params_file" in config:
        file_values = read_params_file(path.parent / config["params_file"])
    try:
        params = params_from_table(config["params"], n_sections, file_values).astype(dtype)
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}") from None
    initial = config["initial"]
    q0 = initial.get("q0", np.concatenate([np.asarray(params.rest_length), np.zeros(n_sections)]))
    inputs, desired = _inputs(config["inputs"], path.parent, model, params)
    experiment = None
    if "experiment" in config:
        if config["experiment"].get("inputs") and config["inputs"]["kind"] != "none":
            raise ConfigError(
                f"{path}: [inputs] kind = {config['inputs']['kind']!r} and [[experiment.inputs]] both drive the "
                "arm: give generalized forces ([inputs]) or actuators ([[experiment.inputs]]), not both"
            )
        experiment = plan_from_table(config["experiment"], model, params, path, dt=run["dt"], t1=run["t1"])
    return {
        "model": model, "model_kind": config["model"]["kind"], "params": params, "q0": q0.astype(dtype),
        "qd0": initial["qd0"].astype(dtype), "inputs": inputs, "desired": desired, "run": run, "dtype": dtype,
        "experiment": experiment,
    }  # fmt: skip


def _progress(stream, t1, quiet=False):
    """`report(fraction)` after each chunk: a `simulate: 5.0% ...` line (none when `quiet`),
    first raising a signal that Python swallowed since (`stop_if_signalled`), so an
    interrupted rollout stops at the next chunk instead of running to the end."""

    def report(fraction):
        stop_if_signalled()
        if quiet:
            return
        stream.write(f"\rsimulate: {100 * fraction:5.1f}% (t = {fraction * t1:.4g} of {t1:.4g} s)")
        if fraction >= 1:
            stream.write("\n")
        stream.flush()

    return report


def run(args) -> int:
    import numpy as np

    from jaxsoft import io, plot
    from jaxsoft.commands.hints import dt_hint
    from jaxsoft.control import tracking_error
    from jaxsoft.integrate import NONFINITE, simulate_in_chunks
    from jaxsoft.params import _FIELDS

    config_path = Path(args.config)
    out = Path(args.out) if args.out else config_path.parent / f"{config_path.stem}_simulate"
    spec = load_config(config_path)
    model, params, runargs = spec["model"], spec["params"], spec["run"]
    outputs = [LOG_NAME, io.sidecar_path(LOG_NAME).name]
    outputs += [f"{name}.png" for name in plot.plot_names(spec["desired"] is not None)]
    plan = spec["experiment"]
    check_output_folder(out, outputs + (plan.outputs if plan else []), force=args.force)

    n_steps = round(runargs["t1"] / runargs["dt"])
    args.progress(f"simulate: {n_steps} {runargs['solver']} steps of {runargs['dt']:g} s (compiling first)")
    progress = _progress(sys.stderr, runargs["t1"], args.quiet)
    if plan is None:
        traj = simulate_in_chunks(
            model, params, spec["q0"], spec["qd0"], spec["inputs"], **runargs, progress=progress
        )
    else:
        traj, t_obs, y_obs = simulate_plan(
            model, params, plan, spec["q0"], spec["qd0"], **runargs, inputs=spec["inputs"], progress=progress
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
    if plan is not None and traj.ok:
        metadata["experiment"] = plan.outputs[0]  # the log of what the set-up records of this rollout
    io.write_log(out / LOG_NAME, traj.t, traj.q, traj.tau, qd=traj.qd, metadata=metadata, force=args.force)
    errors = None if spec["desired"] is None else tracking_error(spec["desired"], traj)[0]
    plot.write_simulation_plots(out, model, traj, errors=errors, force=args.force)
    print(f"simulate: wrote {out / LOG_NAME} (+ .json) and {len(outputs) - 2} plots in {out}")
    if plan is not None and traj.ok:
        write_plan(out, plan, t_obs, y_obs, params, force=args.force)
        print(f"simulate: wrote the experiment log {out / plan.outputs[0]} ({', '.join(plan.outputs[1:])})")
    elif plan is not None:
        print(f"simulate: experiment log {plan.outputs[0]} not written: the rollout failed", file=sys.stderr)
    if traj.ok:
        return 0
    hint = dt_hint(model, params, spec["q0"], runargs["dt"], int(traj.status.code) == NONFINITE)
    print(f"simulate: rollout {traj.message()}{hint} (samples after the failure are NaN)", file=sys.stderr)
    return 1
