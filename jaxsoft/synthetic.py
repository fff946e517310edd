"""Synthetic experiments: what a tracker would record of a simulated, actuated arm.

    t_obs, y, q_obs = observe_rollout(model, params, actuators, u, dt_u, sensors, obs_dt=1/120, t1=10.0,
                                      noise_std=1e-3)

The arm is driven by raw inputs `u` `(T, K)` sampled every `dt_u` s through the actuators
and channels (`jaxsoft.actuation.Actuation`), integrated with `n_sub` RK4 steps per input
sample, and observed every `obs_dt` s (the states between steps by Hermite interpolation,
`jaxsoft.observe.states_at`, after the calibration's delay) with Gaussian noise.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.actuation import Actuation
from jaxsoft.integrate import simulate
from jaxsoft.observe import observe, states_at


def observe_rollout(
    model,
    params,
    actuators,
    u,
    dt_u,
    sensors,
    *,
    obs_dt,
    t1,
    noise_std=0.0,
    seed=0,
    channels=None,
    calibration=None,
    q0=None,
    n_sub=1,
):
    """Simulated observations of an actuated arm.

    **Arguments:** `u` `(T, K)` raw inputs every `dt_u` s (SI: N, Pa); `sensors` a tuple
    of `Markers` / `Pose`; `obs_dt` s between observations over `[0, t1]`; `noise_std` m
    (and rad for angles), scalar or `(K_obs,)`; `seed` of the noise; `q0` `(2N,)`
    (default: the rest lengths, straight), started at rest.

    **Returns:** `(t_obs (F,), y (F, K_obs) noisy, q_obs (F, 2N) true)`; raises
    `ValueError` if the rollout fails (its status says when and why).
    """
    n = model.n_sections
    u = jnp.asarray(u)
    q0 = jnp.concatenate([params.rest_length, jnp.zeros(n)]) if q0 is None else jnp.asarray(q0)
    actuation = Actuation.of(n, actuators, u, dt_u, channels)
    h = dt_u / int(n_sub)
    steps = round(t1 / h)
    traj = simulate(
        model, params, q0.astype(u.dtype), jnp.zeros(2 * n, u.dtype), actuation, dt=h, t1=steps * h
    )
    if int(traj.status.code) != 0:
        raise ValueError(
            f"observe_rollout: the rollout failed at t = {float(traj.status.time):.4g} s "
            f"(status {int(traj.status.code)}): check the inputs' size and n_sub"
        )
    return observe_states(
        model, traj.q, traj.qd, h, sensors, obs_dt=obs_dt, t1=t1, noise_std=noise_std, seed=seed,
        calibration=calibration,
    )  # fmt: skip


def observe_states(model, q, qd, h, sensors, *, obs_dt, t1, noise_std=0.0, seed=0, calibration=None):
    """What a tracker records of states `q`, `qd` `(L, 2N)` saved every `h` s from 0 (a
    rollout's): the sensors every `obs_dt` s over `[0, t1]`, the states between samples by
    Hermite interpolation after the calibration's delay, plus Gaussian noise `noise_std`
    (scalar or `(K_obs,)`, m and rad) drawn from `numpy.random.default_rng(seed)`.

    **Returns:** `(t_obs (F,), y (F, K_obs) noisy, q_obs (F, 2N) true)`.
    """
    t_obs = np.arange(int(np.floor(t1 / obs_dt + 1e-9)) + 1) * obs_dt
    delay = 0.0 if calibration is None else calibration.delay
    q_obs, clean = _observed(model, sensors, calibration, jnp.asarray(t_obs) - delay, h, q, qd)
    noise = np.random.default_rng(seed).normal(size=clean.shape) * np.broadcast_to(noise_std, clean.shape[1:])
    return t_obs, np.asarray(clean) + noise, np.asarray(q_obs)


@functools.partial(jax.jit, static_argnames="model")
def _observed(model, sensors, calibration, t, h, q, qd):
    """`(q_obs, clean)` at times `t`: one compiled program (not one per operation)."""
    q_obs = states_at(t, 0.0, h, q, qd)
    return q_obs, jax.vmap(lambda q: observe(model, q, sensors, calibration))(q_obs)
