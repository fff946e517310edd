"""Open-loop prediction of experiment logs (markers or a pose, raw inputs) from fitted
parameters: `jaxsoft predict` on an experiment log.

The arm is rolled out from an initial state through the log's raw inputs (the channels'
gain, offset and lag, then the sidecar's actuators) and seen by its sensors after the
calibration's delay, as the observation fit sees it (`observation_error.observed`). The
channels and the calibration are the rig's: those of the fit that wrote `params.json`
when it holds them, else the sidecar's channels and no calibration.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.actuation import Channels
from jaxsoft.experiment import actuators_from_meta, invert_experiment, load_experiment
from jaxsoft.identify.gauss_newton import damped_gauss_newton
from jaxsoft.identify.metrics import Trace, prediction_entry
from jaxsoft.identify.observation_error import ObservedRun, observation_residuals, observed_program
from jaxsoft.identify.observation_segments import initial_states
from jaxsoft.identify.output_error import substeps_at
from jaxsoft.identify.predict import INITIAL_STATES, Prediction
from jaxsoft.models.pcc import PCC
from jaxsoft.observe import Calibration


def predict_experiment(params, log, *, model=None, channels=None, calibration=None, initial="fit",
                       noise_std=None, window_s=0.05, fit_window_s=0.2, omega_dt=0.5,
                       kind="prediction"):  # fmt: skip
    """Predict the experiment `log` (an `ExperimentLog` or its path) open loop with `params`.

    **Arguments:**
    - `channels`: a `Channels` or dict `{gain, offset, lag}` `(K_u,)` (default: the
      sidecar's); `calibration`: a `Calibration` (default: identity).
    - `initial`: `"fit"` (default: q and qd fitted to the first `fit_window_s` seconds of
      observations by Gauss-Newton, parameters frozen), `"log"` (the inverted joints,
      Savitzky-Golay smoothed and differentiated over `window_s`, at the first input
      sample) or `"rest"` (those joints, zero velocity: for a log that starts at rest).
    - `noise_std` `(K,)` (default: the sidecar's, else 1): scales RMSE / noise;
      `omega_dt`: RK4 sub-steps as in the fits (`output_error.substeps_at`).

    **Returns:** a `Prediction` (its `entry` also names the `coordinates`).
    **Raises:** `ValueError` for an unknown `initial`, a log without inputs, or channels of
    another length than the log's inputs.
    """
    if initial not in INITIAL_STATES:
        raise ValueError(f"initial must be one of {INITIAL_STATES}, got {initial!r}")
    log = load_experiment(log) if not hasattr(log, "sensors") else log
    where = log.meta.get("_sidecar", log.source)
    if log.u is None:
        raise ValueError(f"{where}: the experiment has no inputs (u1..uK) to drive the arm")
    model = PCC(log.n_sections) if model is None else model
    model.check_params(params)
    actuators, sidecar_channels = actuators_from_meta(log.meta, log.n_sections, where)
    channels = _channels(channels, sidecar_channels, log.u.shape[1], where)
    calibration = Calibration.identity() if calibration is None else calibration
    run = ObservedRun.of(log, actuators, noise_std)
    inversion, _ = invert_experiment(log, model)
    y0 = initial_states(inversion.determined_q(), run.t_obs, [0.0], window_s)[0]  # at the first input
    q0, qd0 = np.split(y0, 2)
    n_sub, _ = substeps_at(model, params, [q0], float(run.dt_u), omega_dt)
    if initial == "rest":
        y0 = np.concatenate([q0, np.zeros_like(qd0)])
    elif initial == "fit":
        window = _first_window(run, fit_window_s)
        y0 = np.asarray(
            _fit_state(model, params, channels, calibration, jnp.asarray(y0), window, np.int32(n_sub))
        )
    predicted, status = observed_program(
        model, params, channels, calibration, jnp.asarray(y0), run, np.int32(n_sub)
    )
    noise = run.noise_std()
    entry = observation_entry(kind, log, np.asarray(predicted), noise, status)
    entry |= {"initial": initial, "n_sub": int(n_sub)}
    trace = Trace(kind, log.source, log.t, log.y, np.asarray(predicted), noise, tuple(log.names))
    return Prediction(entry, trace, np.asarray(y0))


def rig_of(params_path):
    """`(channels, calibration)` stored in a fit's `params.json` (`jaxsoft identify` on an
    experiment log): a dict of the `Channels` fields and a `Calibration`, each None where
    the file has none (a joint-space fit's)."""
    data = json.loads(Path(params_path).read_text())
    channels = data.get("channels")
    stored = data.get("calibration")
    return channels, None if stored is None else Calibration.of(stored)


def observation_entry(kind, log, predicted, noise_std, status):
    """`metrics.prediction_entry` of observations `predicted` `(F, K)` against the
    experiment `log`'s, over the frames where every coordinate was seen, with the
    `coordinates`' names."""
    seen = np.all(np.isfinite(log.y), axis=1)
    frames = types.SimpleNamespace(q=log.y[seen], t=log.t[seen], source=log.source)
    entry = prediction_entry(kind, frames, predicted[seen], noise_std, status)
    return {"coordinates": list(log.names)} | entry


def _channels(given, sidecar, k_u, where):
    """The channels to drive the arm: `given` (a `Channels` or a dict of its fields, the
    rest from the sidecar) or the `sidecar`'s, checked against the log's `k_u` inputs."""
    if isinstance(given, dict):
        given = sidecar.updated(given)
    channels = sidecar if given is None else given
    for f in dataclasses.fields(Channels):
        size = np.asarray(getattr(channels, f.name)).shape
        if size != (k_u,):
            raise ValueError(
                f"{where}: the log has {k_u} inputs but the channels' {f.name} has shape {size}: "
                "were the parameters fitted on another rig?"
            )
    return channels


def _first_window(run, window_s):
    """`run` cut to its observations in the first `window_s` seconds (at least 4 frames)
    and the inputs that drive them."""
    t_obs = np.asarray(run.t_obs)
    frames = max(4, int(np.searchsorted(t_obs, window_s, side="right")))
    frames = min(frames, t_obs.size)
    dt_u = float(run.dt_u)
    samples = min(int(np.ceil(t_obs[frames - 1] / dt_u)) + 2, int(run.u.shape[0]))
    return dataclasses.replace(
        run, u=run.u[:samples], t_obs=run.t_obs[:frames], y=run.y[:frames], weight=run.weight[:frames]
    )


@functools.partial(jax.jit, static_argnums=0)
def _fit_state(model, params, channels, calibration, y0, run, n_sub, iterations=10):
    """The initial state `(4N,)` fitted to `run`'s observations, parameters frozen."""

    def residual(y):
        return observation_residuals(model, params, channels, calibration, y, run, n_sub)

    return damped_gauss_newton(residual, y0, iterations)
