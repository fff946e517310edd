"""Monte-Carlo run files (TOML) -> keyword arguments of `montecarlo`.

The layout is `SCHEMA` (printed by `jaxsoft montecarlo --help-config`; see
`examples/montecarlo_*.toml`): `[model]`, `[params]` (default: preset soft_arm),
`[distributions]` (per Params field `{ dist = "normal" | "lognormal" | "uniform" | "fixed", ... }`,
or `posterior = "params.json"`), `[initial]` (q0, qd0 and their distributions), `[inputs]`
(none, sinusoid, computed_torque), `[run]` (required) and `[plots]`.
Relative paths are relative to the run file's folder. `dtype = "float64"` turns on
`jax_enable_x64` (process-wide), as float64 rollouts need it.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft import control
from jaxsoft.config import (
    FIELDS,
    MODEL,
    NON_NEGATIVE,
    PARAMS,
    POSITIVE,
    Joint,
    model_from_table,
    n_sections_of,
    params_from_table,
    q0_lengths_positive,
    whole_steps,
)
from jaxsoft.mc.run import channel_names
from jaxsoft.mc.sampling import PerSample, Posterior, distribution
from jaxsoft.params import _FIELDS
from jaxsoft.schema import (
    Choice,
    ConfigError,
    Flag,
    Names,
    Number,
    Table,
    Tagged,
    Text,
    Vector,
    check,
    read_toml,
)


def _low_below_high(values, where, ctx):
    if np.any(np.asarray(values["low"]) >= np.asarray(values["high"])):
        raise ConfigError(
            f"{where}: uniform needs low < high, got low = {_list(values['low'])}, high = {_list(values['high'])}"
        )


def _list(value):
    return value.tolist() if hasattr(value, "tolist") else value


_ANY = Number()


def dist_spec(doc, size, unit="", centre=_ANY):
    """The spec of a distribution table `{ dist = ..., ... }` over values of `size` (`"N"`,
    `"2N"`, or None: one number); `centre`: the range of fixed values and means."""

    def value(what, entries=_ANY, **kw):
        if size is None:
            return Number(what, kw.pop("unit", unit), low=entries.low, open_low=entries.open_low, **kw)
        return Vector(what, kw.pop("unit", unit), size=size, range=entries, **kw)

    return Tagged(
        doc,
        tag="dist",
        variants={
            "fixed": Table(keys={"value": value("the value (default: the nominal value)", centre)}),
            "normal": Table(keys={"std": value("standard deviation", NON_NEGATIVE, required=True),
                                  "mean": value("mean (default: the nominal value)", centre)}),
            "lognormal": Table(keys={"sigma": value("standard deviation of the log (0.1: about 10 %)", POSITIVE,
                                                    unit="", required=True),
                                     "median": value("median (default: the nominal value)", POSITIVE)}),
            "uniform": Table(keys={"low": value("lower end", centre, required=True),
                                   "high": value("upper end", centre, required=True)},
                             checks=(_low_below_high,)),
        },
    )  # fmt: skip


def _amplitude_once(values, where, ctx):
    if ("amplitude" in values) == ("amplitude_dist" in values):
        raise ConfigError(f"{where}: sinusoid needs amplitude or amplitude_dist (one of them)")


def _run_checks(values, where, ctx):
    batch, chunk = values.get("batch_size"), values.get("chunk_size")
    if batch is not None and chunk is not None and chunk % batch:
        raise ConfigError(f"{where}: chunk_size ({chunk}) must be a multiple of batch_size ({batch})")
    whole_steps(values, where, ctx)


_STATE_UNIT = "m and 1/m"
SCHEMA = Table(
    "a `jaxsoft montecarlo` run file (relative paths are relative to the run file)",
    keys={
        "model": MODEL,
        "params": PARAMS,
        "distributions": Table(
            "sampled Params fields (the others stay nominal)",
            keys={"posterior": Text("params.json of `jaxsoft identify`: draw from its fitted covariance")}
            | {name: dist_spec(f"distribution of Params.{name}", *FIELDS[name]) for name in _FIELDS},
        ),
        "initial": Table(
            "initial state and its spread",
            keys={
                "q0": Vector("nominal initial lengths and curvatures (default: rest lengths, straight)", _STATE_UNIT,
                             size="2N"),
                "qd0": Vector("nominal initial rates (default 0)", "m/s and 1/(m s)", size="2N"),
                "q0_dist": dist_spec("distribution of q0 around the nominal", "2N", _STATE_UNIT),
                "qd0_dist": dist_spec("distribution of qd0 around the nominal", "2N", "m/s and 1/(m s)"),
            },
            checks=(q0_lengths_positive,),
        ),
        "inputs": Tagged(
            "the generalized forces tau",
            tag="kind",
            default="none",
            variants={
                "none": Table(),
                "sinusoid": Table(
                    keys={
                        "joint": Joint("joint driven (default: the last curvature)"),
                        "amplitude": Number("amplitude", "N or N m^2"),
                        "amplitude_dist": dist_spec("distribution of the amplitude, per sample", None, "N or N m^2"),
                        "period": Number("period", "s", low=0, open_low=True, required=True),
                        "phase": Number("phase", "rad", default=0.0),
                    },
                    checks=(_amplitude_once,),
                ),
                "computed_torque": Table(keys={
                    "target": Vector("set point q_d", _STATE_UNIT, size="2N", scalar=False, required=True),
                    "kp": Number("proportional gain", "1/s^2", default=100.0),
                    "kv": Number("derivative gain", "1/s", default=1.0),
                    "model_params": Choice("the controller's model: each sample's params or the nominal ones",
                                           choices=("sample", "nominal"), default="sample"),
                }),
            },
        ),
        "run": Table(
            "the rollouts (keyword arguments of jaxsoft.montecarlo)",
            required=True,
            keys={
                "n_samples": Number("number of rollouts (--samples)", low=1, integer=True, required=True),
                "seed": Number("random seed", low=0, integer=True),
                "dt": Number("time step", "s", low=0, open_low=True, required=True),
                "t1": Number("duration", "s", low=0, open_low=True, required=True),
                "save_every": Number("save every n-th step", low=1, integer=True),
                "dtype": Choice("float type (float64 turns on jax_enable_x64)", choices=("float32", "float64"),
                                default="float32"),
                "batch_size": Number("rollouts per device per call (default: from memory)", low=1, integer=True),
                "chunk_size": Number("samples per checkpoint, a multiple of batch_size", low=1, integer=True),
                "quantiles": Vector("quantile levels", scalar=False, range=Number(low=0, high=1)),
                "n_bins": Number("histogram bins per time and channel", low=1, integer=True),
                "store_trajectories": Flag("keep every rollout in trajectories/"),
            },
            checks=(_run_checks,),
        ),
        "plots": Table(keys={
            "histograms": Names("channels histogrammed at t1", choices=lambda ctx: channel_names(ctx["N"]),
                                what="channels", allow_empty=True),
        }),
    },
)  # fmt: skip


def _sinusoid_inputs(table, n_joints):
    joint = table.get("joint", n_joints - 1)
    period, phase = table["period"], table["phase"]
    if "amplitude_dist" in table:
        dist = distribution(table["amplitude_dist"])
        return PerSample(
            lambda key, p: control.on_joint(
                control.sinusoid(dist.sample(key, jnp.zeros((), p.kb.dtype), p.kb.dtype), period, phase),
                joint,
                n_joints,
            )
        )
    return control.on_joint(control.sinusoid(table["amplitude"], period, phase), joint, n_joints)


def _controller_inputs(table, model, base):
    target, kp, kv = table["target"], table["kp"], table["kv"]

    def build(params):
        q_d = jnp.asarray(target, params.kb.dtype)
        return control.ComputedTorque(model, params, lambda t: q_d, Kp=kp, Kv=kv)

    if table["model_params"] == "sample":
        return PerSample(lambda key, p: build(p))
    return PerSample(lambda key, p: build(base.astype(p.kb.dtype)))


def load(path):
    """Parse and check a run file (`SCHEMA`) before any work: `(model, base_params, kwargs
    for montecarlo, plot options)`. Problems raise `ConfigError` naming the file, table and key."""
    path = Path(path)
    raw = read_toml(path)
    raw.setdefault("params", {"preset": "soft_arm"})
    n = n_sections_of(raw, path)
    config = check(raw, SCHEMA, path, {"N": n})
    model = model_from_table(config["model"])
    try:
        base = params_from_table(config["params"], n)
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}") from None
    n_joints = 2 * n

    kwargs = dict(config["run"])
    if kwargs["dtype"] == "float64":
        jax.config.update("jax_enable_x64", True)
    if "quantiles" in kwargs:
        kwargs["quantiles"] = kwargs["quantiles"].tolist()

    # Distributions are built from the file's own values (as checked): resumable runs
    # compare them with the checkpoint's.
    dists = dict(raw.get("distributions", {}))
    posterior = dists.pop("posterior", None)
    param_dists = [{name: distribution(spec) for name, spec in dists.items()}]
    if posterior is not None:
        param_dists.insert(0, Posterior.load(path.parent / posterior, n))
    kwargs["param_dists"] = param_dists

    initial = raw.get("initial", {})
    for name in ("q0", "qd0"):
        if name in initial:
            kwargs[name] = np.asarray(initial[name], float)
        if f"{name}_dist" in initial:
            kwargs[f"{name}_dist"] = distribution(initial[f"{name}_dist"])

    inputs = config["inputs"]
    if inputs["kind"] == "sinusoid":
        kwargs["inputs"] = _sinusoid_inputs(inputs, n_joints)
    elif inputs["kind"] == "computed_torque":
        kwargs["inputs"] = _controller_inputs(inputs, model, base)
    return model, base, kwargs, config["plots"]
