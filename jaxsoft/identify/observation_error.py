"""Output error in observation space: a rollout through raw inputs, seen by the sensors.

The arm is rolled out by the engine (`jaxsoft.integrate.rollout`) from `y0 = [q, qd]`
through the raw inputs of an experiment (`jaxsoft.experiment.ExperimentLog`: `u` every
`dt_u` s) mapped by the actuators and channels (gain, offset, lag: `jaxsoft.actuation`),
then observed at the observation stream's own times after the calibration's delay
(`jaxsoft.observe.states_at`, `observe`) and compared with the recorded markers:
`r = (h(q(t_obs - delay)) - y) / std`, zero where a sample was not seen (NaN), all inf if
the rollout failed. Every argument except the static structure is differentiable, so
calibration and actuator parameters can be fitted next to `Params`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.actuation import Actuation, effective_inputs
from jaxsoft.inputs import SampledInputs
from jaxsoft.integrate import OK, rollout
from jaxsoft.observe import observe, states_at


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ObservedRun:
    """The data of one experiment for the fit.

    `u` `(T, K_u)` raw inputs (SI) every `dt_u` s from t = 0; `t_obs` `(F,)` s; `y`
    `(F, K)` observations (0 where not seen); `weight` `(F, K)` (1 / noise std, 0 where
    not seen); `sensors`, `actuators`: tuples of sensor and actuator pytrees.
    """

    u: jax.Array
    dt_u: jax.Array
    t_obs: jax.Array
    y: jax.Array
    weight: jax.Array
    sensors: tuple
    actuators: tuple

    @classmethod
    def of(cls, log, actuators, noise_std=None):
        """From an `ExperimentLog`; `noise_std` `(K,)` (default: the sidecar's, else 1)."""
        std = log.noise_std if noise_std is None else np.asarray(noise_std, float)
        std = np.ones(log.y.shape[1]) if std is None else std
        seen = np.isfinite(log.y)
        dt_u = float((log.t_u[-1] - log.t_u[0]) / (log.t_u.shape[0] - 1))
        return cls(
            jnp.asarray(log.u), jnp.asarray(dt_u), jnp.asarray(log.t - log.t_u[0]),
            jnp.asarray(np.where(seen, log.y, 0.0)), jnp.asarray(np.where(seen, 1.0 / std[None, :], 0.0)),
            tuple(log.sensors), tuple(actuators),
        )  # fmt: skip

    def noise_std(self):
        """`(K,)` the noise std per coordinate behind `weight` (1 for a coordinate never seen)."""
        largest = np.asarray(self.weight).max(axis=0)
        return 1.0 / np.where(largest > 0, largest, 1.0)


def observed(model, params, channels, calibration, y0, run, n_sub):
    """Observations `(F, K)` of the rollout from `y0` `(4N,)` through `run`'s inputs (no
    noise), with `n_sub` RK4 sub-steps per input sample; and the rollout's `Status`."""
    u = effective_inputs(run.u, run.dt_u, channels)
    return observed_through(model, params, calibration, y0, u, run.dt_u, run.t_obs, run, n_sub)


# `observed` as one compiled program (one per model): op by op, a long rollout is slow.
observed_program = jax.jit(observed, static_argnums=0)


def observed_through(model, params, calibration, y0, u, dt_u, t_obs, run, n_sub, batched=False):
    """Observations `(F, K)` at times `t_obs` `(F,)` s of the rollout from `y0` `(4N,)`
    through effective inputs `u` `(L, K_u)` (after gain, offset and lag) sampled every
    `dt_u` s from t = 0, driving `run.actuators`, seen by `run.sensors` after the
    calibration's delay; and the rollout's `Status`. `batched`: the layout for `jax.vmap`
    of forward-mode rollouts (scanned RK4 stages, as the Gauss-Newton blocks)."""
    n = model.n_sections
    actuation = Actuation(SampledInputs(u, dt_u, jnp.zeros((), u.dtype)), run.actuators, n)
    ys, status = rollout(model, params, y0, actuation, dt=dt_u, n_saves=u.shape[0] - 1, n_sub=n_sub,
                         batched=batched, scan_stages=batched)  # fmt: skip
    delay = jnp.zeros((), u.dtype) if calibration is None else calibration.delay
    q = states_at(t_obs - delay, 0.0, dt_u, ys[:, : 2 * n], ys[:, 2 * n :])
    return jax.vmap(lambda q_: observe(model, q_, run.sensors, calibration))(q), status


def observation_residuals(model, params, channels, calibration, y0, run, n_sub):
    """Weighted residuals `(F K,)` of `observed` against `run.y`; all inf if the rollout
    failed (non-finite, diverged, or a length <= 0)."""
    h, status = observed(model, params, channels, calibration, y0, run, n_sub)
    r = ((h - run.y) * run.weight).reshape(-1)
    return jnp.where(status.code == OK, r, jnp.inf)
