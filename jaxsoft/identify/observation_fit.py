"""A fit in observation space: `Params` fields and channel gains and lags from markers.

    result = fit_observations(model, params, channels, calibration, y0, run, free=("kb", "gain", "lag"))

Levenberg-Marquardt on `observation_residuals` (one shooting from `y0`, e.g. the first
frame's `q` from `invert_markers`, at rest) over the logarithms of the free values
(positive by construction, relative steps), forward-mode Jacobians; 95 % intervals from
the Gauss-Newton covariance of the weighted residuals (noise stds known: no rescaling).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.identify.observation_error import observation_residuals

PARAM_FIELDS = ("kb", "ke", "rest_length", "damping")
CHANNEL_FIELDS = ("gain", "lag")


@dataclasses.dataclass(frozen=True)
class ObservationFit:
    """`params`, `channels` at the optimum; `values`, `std_errors` `{name: (n,)}` in SI;
    `cost` (sum of squared weighted residuals) and `iterations`."""

    params: object
    channels: object
    values: dict
    std_errors: dict
    cost: float
    iterations: int

    def interval95(self, name):
        """`(low, high)` of the 95 % interval of `name` (log-normal: exp(log value +- 1.96 sd_log))."""
        value, sd = self.values[name], self.std_errors[name] / self.values[name]
        return value * np.exp(-1.96 * sd), value * np.exp(1.96 * sd)


def fit_observations(model, params, channels, calibration, y0, run, *, free=("kb", "gain", "lag"), n_sub=1,
                     iterations=30, tolerance=1e-10):  # fmt: skip
    """Fit the `free` fields (of `PARAM_FIELDS` and `CHANNEL_FIELDS`) from their values in
    `params`, `channels`; the rest stay fixed. Raises `ValueError` for an unknown name or
    a start whose rollout fails. **Returns:** `ObservationFit`."""
    unknown = [name for name in free if name not in PARAM_FIELDS + CHANNEL_FIELDS]
    if unknown:
        raise ValueError(
            f"fit_observations: cannot fit {unknown}; choose from {PARAM_FIELDS + CHANNEL_FIELDS}"
        )
    start = {
        name: jnp.asarray(getattr(channels if name in CHANNEL_FIELDS else params, name)) for name in free
    }
    sizes = [start[name].size for name in free]

    def unpack(theta):
        values, at = {}, 0
        for name, size in zip(free, sizes):
            values[name] = jnp.exp(theta[at : at + size])
            at += size
        p = params.replace(**{k: v for k, v in values.items() if k in PARAM_FIELDS})
        c = dataclasses.replace(channels, **{k: v for k, v in values.items() if k in CHANNEL_FIELDS})
        return p, c

    def residuals(theta):
        p, c = unpack(theta)
        return observation_residuals(model, p, c, calibration, y0, run, n_sub)

    evaluate = jax.jit(lambda theta: (residuals(theta), jax.jacfwd(residuals)(theta)))
    cost_of = jax.jit(lambda theta: jnp.sum(residuals(theta) ** 2))
    theta = jnp.log(jnp.concatenate([start[name].reshape(-1) for name in free]))
    r, J = evaluate(theta)
    cost = float(jnp.sum(r**2))
    if not np.isfinite(cost):
        raise ValueError("fit_observations: the rollout fails at the start values: check them and n_sub")
    damping, done = 1e-3, 0
    for done in range(1, iterations + 1):
        A, g = J.T @ J, J.T @ r
        step = jnp.linalg.solve(A + damping * jnp.diag(jnp.diagonal(A)), g)
        trial = theta - step
        trial_cost = float(cost_of(trial))
        if trial_cost < cost:
            converged = cost - trial_cost <= tolerance * cost
            theta, cost, damping = trial, trial_cost, max(damping / 10, 1e-12)
            r, J = evaluate(theta)
            if converged:
                break
        else:
            damping *= 10
            if damping > 1e12:
                break
    sd_log = np.sqrt(np.diagonal(np.linalg.inv(np.asarray(J.T @ J))))
    p, c = unpack(theta)
    values, errors, at = {}, {}, 0
    for name, size in zip(free, sizes):
        values[name] = np.exp(np.asarray(theta[at : at + size]))
        errors[name] = values[name] * sd_log[at : at + size]
        at += size
    return ObservationFit(p, c, values, errors, cost, done)
