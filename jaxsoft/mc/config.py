"""Monte-Carlo run files (TOML) -> keyword arguments of `montecarlo`.

Layout (every table optional except `[run]`; see `examples/montecarlo_*.toml`):

    [model]          kind = "pcc" | "paper2007", n_sections = 3
    [params]         preset = "soft_arm" | "paper2007" (total_mass), and/or Params fields
    [distributions]  field = { dist = "normal" | "lognormal" | "uniform" | "fixed", ... }
                     posterior = "params.json"  (fitted covariance, see `jaxsoft.mc.sampling`)
    [initial]        q0, qd0 (2N,); q0_dist, qd0_dist = { dist = ..., ... }
    [inputs]         kind = "none" | "sinusoid" | "computed_torque"
                     sinusoid: joint (1-based), amplitude (or amplitude_dist), period, phase
                     computed_torque: target (2N,), kp, kv, model_params = "sample" | "nominal"
    [run]            n_samples, seed, dt, t1, save_every, dtype = "float32" | "float64",
                     batch_size, chunk_size, quantiles, n_bins, store_trajectories
    [plots]          histograms = channel names (`d1`, `kappa3`, `tip_x`, ...) at t1

Relative paths are relative to the run file's folder. `dtype = "float64"` turns on
`jax_enable_x64` (process-wide), as float64 rollouts need it.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft import control
from jaxsoft.config import check_keys as _check_keys
from jaxsoft.config import model_from_table, params_from_table, read_toml
from jaxsoft.mc.run import channel_names
from jaxsoft.mc.sampling import PerSample, Posterior, distribution

_RUN_KEYS = {
    "n_samples", "seed", "dt", "t1", "save_every", "dtype", "batch_size", "chunk_size", "quantiles", "n_bins",
    "store_trajectories",
}  # fmt: skip
_TABLES = {"model", "params", "distributions", "initial", "inputs", "run", "plots"}


def _sinusoid_inputs(table, n_joints):
    _check_keys(table, {"kind", "joint", "amplitude", "amplitude_dist", "period", "phase"}, "[inputs]")
    joint = int(table.get("joint", n_joints)) - 1
    period, phase = float(table["period"]), float(table.get("phase", 0.0))
    if "amplitude_dist" in table:
        dist = distribution(table["amplitude_dist"])
        return PerSample(
            lambda key, p: control.on_joint(
                control.sinusoid(dist.sample(key, jnp.zeros((), p.kb.dtype), p.kb.dtype), period, phase),
                joint,
                n_joints,
            )
        )
    return control.on_joint(control.sinusoid(float(table["amplitude"]), period, phase), joint, n_joints)


def _controller_inputs(table, model, base):
    _check_keys(table, {"kind", "target", "kp", "kv", "model_params"}, "[inputs]")
    target = np.asarray(table["target"], float)
    if target.shape != (2 * model.n_sections,):
        raise ValueError(f"[inputs]: target must have {2 * model.n_sections} entries, got {target.shape}")
    kp, kv = float(table.get("kp", 100.0)), float(table.get("kv", 1.0))
    which = table.get("model_params", "sample")

    def build(params):
        q_d = jnp.asarray(target, params.kb.dtype)
        return control.ComputedTorque(model, params, lambda t: q_d, Kp=kp, Kv=kv)

    if which == "sample":
        return PerSample(lambda key, p: build(p))
    if which == "nominal":
        return PerSample(lambda key, p: build(base.astype(p.kb.dtype)))
    raise ValueError(f"[inputs]: model_params must be 'sample' or 'nominal', got {which!r}")


def load(path):
    """Parse a run file: `(model, base_params, kwargs for montecarlo, plot options)`."""
    path = Path(path)
    config = read_toml(path)
    _check_keys(config, _TABLES, str(path))
    if "run" not in config:
        raise ValueError(f"{path}: missing the [run] table (n_samples, dt, t1, ...)")
    model = model_from_table(config.get("model", {}))
    base = params_from_table(config.get("params", {"preset": "soft_arm"}), model.n_sections)
    n_joints = 2 * model.n_sections

    run = dict(config["run"])
    _check_keys(run, _RUN_KEYS, "[run]")
    dtype = run.pop("dtype", "float32")
    if dtype not in ("float32", "float64"):
        raise ValueError(f"[run]: dtype must be 'float32' or 'float64', got {dtype!r}")
    if dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    kwargs = run | {"dtype": dtype}

    dists = dict(config.get("distributions", {}))
    posterior = dists.pop("posterior", None)
    param_dists = [{name: distribution(spec) for name, spec in dists.items()}]
    if posterior is not None:
        param_dists.insert(0, Posterior.load(path.parent / posterior, model.n_sections))
    kwargs["param_dists"] = param_dists

    initial = dict(config.get("initial", {}))
    _check_keys(initial, {"q0", "qd0", "q0_dist", "qd0_dist"}, "[initial]")
    for name in ("q0", "qd0"):
        if name in initial:
            kwargs[name] = np.asarray(initial[name], float)
        if f"{name}_dist" in initial:
            kwargs[f"{name}_dist"] = distribution(initial[f"{name}_dist"])

    inputs = dict(config.get("inputs", {}))
    kind = inputs.get("kind", "none")
    if kind == "sinusoid":
        kwargs["inputs"] = _sinusoid_inputs(inputs, n_joints)
    elif kind == "computed_torque":
        kwargs["inputs"] = _controller_inputs(inputs, model, base)
    elif kind != "none":
        raise ValueError(f"[inputs]: kind must be 'none', 'sinusoid' or 'computed_torque', got {kind!r}")

    plots = dict(config.get("plots", {}))
    _check_keys(plots, {"histograms"}, "[plots]")
    unknown = sorted(set(plots.get("histograms", ())) - set(channel_names(model.n_sections)))
    if unknown:
        raise ValueError(
            f"[plots]: unknown channels {unknown} in histograms (choose from {channel_names(model.n_sections)})"
        )
    return model, base, kwargs, plots
