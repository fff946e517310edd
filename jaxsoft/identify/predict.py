"""Open-loop prediction of logs from fitted parameters (`jaxsoft predict`)."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.identify import output_error
from jaxsoft.identify.gauss_newton import damped_gauss_newton
from jaxsoft.identify.metrics import Trace, prediction_entry
from jaxsoft.identify.problem import as_logs, model_for, noise_levels
from jaxsoft.identify.smoothing import smoothed_states

INITIAL_STATES = ("log", "rest", "fit")


@dataclasses.dataclass(frozen=True)
class Prediction:
    """One predicted log: `entry` (JSON-ready metrics, see `metrics.prediction_entry`),
    `trace` (a `Trace` for plots), `initial_state` `(4N,)` used."""

    entry: dict
    trace: Trace
    initial_state: np.ndarray


def predict(params, logs, *, model=None, initial="fit", noise_std=None, window_s=0.05, omega_dt=0.5,
            fit_window_s=0.2, kind="prediction"):  # fmt: skip
    """Predict `logs` (`Log`s or paths) open loop with `params` through their inputs.

    **Arguments:**
    - `initial`: the initial state: `"fit"` (default: q and qd fitted, parameters frozen,
      to the first `fit_window_s` seconds by Gauss-Newton), `"log"` (Savitzky-Golay
      smoothed q and qd at the first sample, as `fit`'s own open loops start: its velocity
      estimate at the log's edge can be far off) or `"rest"` (the first measured q, zero
      velocity: for a log that starts at rest).
    - `noise_std`, `window_s`: as for `fit` (the noise level scales the metrics).
    - `omega_dt`: RK4 sub-steps as in `fit` (`output_error.substeps`).

    **Returns:** a list of `Prediction`, one per log.
    """
    if initial not in INITIAL_STATES:
        raise ValueError(f"initial must be one of {INITIAL_STATES}, got {initial!r}")
    logs = as_logs(logs)
    model = model_for(logs, model)
    model.check_params(params)
    n_sub, _ = output_error.substeps(model, params, logs, omega_dt)
    return [
        predict_one(model, params, log, sigma, n_sub, initial, kind, window_s, fit_window_s)
        for log, sigma in zip(logs, noise_levels(logs, noise_std, window_s))
    ]


def predict_one(model, params, log, noise_std, n_sub, initial="fit", kind="prediction", window_s=0.05,
                fit_window_s=0.2):  # fmt: skip
    """The `Prediction` of one log with `n_sub` RK4 sub-steps per sample (see `predict`)."""
    y0 = initial_state(model, params, log, initial, noise_std, n_sub, window_s, fit_window_s)
    simulated, status = output_error.open_loop(
        model, params, jnp.asarray(y0), jnp.asarray(log.tau), jnp.asarray(log.dt), np.int32(n_sub)
    )
    simulated = np.asarray(simulated)
    entry = prediction_entry(kind, log, simulated, noise_std, status) | {"initial": initial}
    return Prediction(entry, Trace(kind, log.source, log.t, log.q, simulated, noise_std), y0)


def initial_state(model, params, log, initial, noise_std, n_sub, window_s=0.05, fit_window_s=0.2):
    """The initial state `(4N,)` of a prediction of `log` (see `predict`)."""
    if initial == "rest":
        return np.concatenate([log.q[0], np.zeros_like(log.q[0])])
    if initial == "log":
        q, qd, _ = smoothed_states(log.q, log.dt, window_s)
        return np.concatenate([q[0], qd[0]])
    return np.asarray(
        fit_state(model, params, *fit_state_arguments(log, noise_std, n_sub, window_s, fit_window_s))
    )


def fit_state_arguments(log, noise_std, n_sub, window_s=0.05, fit_window_s=0.2):
    """`(y0, tau, q, weight, dt, n_sub)` of `fit_state` for the first `fit_window_s` of `log`,
    from its smoothed first sample."""
    q, qd, _ = smoothed_states(log.q, log.dt, window_s)
    length = max(4, min(round(fit_window_s / log.dt) + 1, log.t.shape[0]))
    return (
        jnp.asarray(np.concatenate([q[0], qd[0]])), jnp.asarray(log.tau[:length]), jnp.asarray(log.q[:length]),
        jnp.asarray(1.0 / np.asarray(noise_std, float)), jnp.asarray(log.dt), np.int32(n_sub),
    )  # fmt: skip


@functools.partial(jax.jit, static_argnums=0)
def fit_state(model, params, y0, tau, q, weight, dt, n_sub, iterations=10):
    """One segment's initial state fitted by Gauss-Newton, parameters frozen."""

    def residual(y):  # the batched layout: twice as fast as the array layout on the bundled rod
        return output_error.weighted_residuals(model, params, y, tau, q, weight, dt, n_sub, batched=True)

    return damped_gauss_newton(residual, y0, iterations)
