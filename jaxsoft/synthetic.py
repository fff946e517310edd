"""Synthetic experiments: what a tracker would record of a simulated, actuated arm.

    t_obs, y, q_obs = observe_rollout(model, params, actuators, u, dt_u, sensors, obs_dt=1/120, t1=10.0,
                                      noise_std=1e-3)

The arm is driven by raw inputs `u` `(T, K)` sampled every `dt_u` s through the actuators
and channels (`jaxsoft.actuation.Actuation`), integrated with `n_sub` RK4 steps per input
sample, and observed every `obs_dt` s (the states between steps by Hermite interpolation,
`jaxsoft.observe.states_at`, after the calibration's delay) with Gaussian noise and,
optionally, occlusions (`Occlusion`: samples missing, NaN, in gaps of consecutive frames).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.actuation import Actuation
from jaxsoft.integrate import simulate
from jaxsoft.observe import Markers, observe, states_at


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


def observe_states(
    model, q, qd, h, sensors, *, obs_dt, t1, noise_std=0.0, seed=0, calibration=None, occlusion=None
):
    """What a tracker records of states `q`, `qd` `(L, 2N)` saved every `h` s from 0 (a
    rollout's): the sensors every `obs_dt` s over `[0, t1]`, the states between samples by
    Hermite interpolation after the calibration's delay, plus Gaussian noise `noise_std`
    (scalar or `(K_obs,)`, m and rad) drawn from `numpy.random.default_rng(seed)`, and NaN
    where an `Occlusion` hides a point (drawn from the same `seed`, its own stream: the
    noise of the samples seen is the same with or without it).

    **Returns:** `(t_obs (F,), y (F, K_obs) noisy, q_obs (F, 2N) true)`.
    """
    t_obs = np.arange(int(np.floor(t1 / obs_dt + 1e-9)) + 1) * obs_dt
    delay = 0.0 if calibration is None else calibration.delay
    q_obs, clean = _observed(model, sensors, calibration, jnp.asarray(t_obs) - delay, h, q, qd)
    noise = np.random.default_rng(seed).normal(size=clean.shape) * np.broadcast_to(noise_std, clean.shape[1:])
    y = np.asarray(clean) + noise
    if occlusion is not None:
        y[occlusion.mask(t_obs.shape[0], sensors, model.n_sections, obs_dt, seed)] = np.nan
    return t_obs, y, np.asarray(q_obs)


@dataclasses.dataclass(frozen=True)
class Occlusion:
    """Simulated occlusions: each tracked point (a marker's `x, z`, a pose's `x, z, theta`,
    hidden together) is missing at a frame with probability `fraction` in [0, 1), in gaps of
    consecutive frames `mean_gap_s` s long on average (None: frames independent, so gaps of
    `obs_dt / (1 - fraction)` s on average). Each point is a two-state Markov chain over the
    frames, started in its stationary state, so every frame has the same `fraction`."""

    fraction: float
    mean_gap_s: float | None = None

    def __post_init__(self):
        if not 0.0 <= self.fraction < 1.0:
            raise ValueError(f"Occlusion: fraction must be in [0, 1), got {self.fraction}")
        if self.mean_gap_s is not None and not self.mean_gap_s > 0:
            raise ValueError(f"Occlusion: mean_gap_s must be positive (s), got {self.mean_gap_s}")

    def gap_frames(self, obs_dt):
        """Mean gap in frames at a frame every `obs_dt` s; `ValueError` for a gap shorter
        than one frame or too short for the fraction (the chain would need to enter a gap
        with probability above 1: at least `fraction / (1 - fraction)` frames)."""
        f = self.fraction
        if self.mean_gap_s is None:
            return 1.0 / (1.0 - f)
        frames, shortest = self.mean_gap_s / obs_dt, max(1.0, f / (1.0 - f))
        if frames < shortest * (1 - 1e-9):
            raise ValueError(
                f"mean_gap_s: {self.mean_gap_s:g} s is {frames:g} frames (of {obs_dt:g} s); gaps must last at "
                f"least {shortest:g} frames ({shortest * obs_dt:g} s) on average for a fraction of {f:g}"
            )
        return frames

    def mask(self, n_frames, sensors, n_sections, obs_dt, seed):
        """`(F, K_obs)` bool, True where a sample is hidden, in `observation_names` order,
        drawn from `numpy.random.SeedSequence(seed, spawn_key=(1,))`."""
        exit_ = 1.0 / self.gap_frames(obs_dt)  # P(seen next | hidden)
        enter = self.fraction * exit_ / (1.0 - self.fraction)  # P(hidden next | seen): stationary fraction
        widths = []  # columns of each tracked point
        for sensor in sensors:
            widths += [2] * len(sensor.section) if isinstance(sensor, Markers) else [sensor.size(n_sections)]
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,)))
        draws = rng.random((n_frames, len(widths)))
        hidden = np.empty(draws.shape, bool)
        hidden[0] = draws[0] < self.fraction
        for k in range(1, n_frames):
            hidden[k] = draws[k] < np.where(hidden[k - 1], 1.0 - exit_, enter)
        return np.repeat(hidden, widths, axis=1)


@functools.partial(jax.jit, static_argnames="model")
def _observed(model, sensors, calibration, t, h, q, qd):
    """`(q_obs, clean)` at times `t`: one compiled program (not one per operation)."""
    q_obs = states_at(t, 0.0, h, q, qd)
    return q_obs, jax.vmap(lambda q: observe(model, q, sensors, calibration))(q_obs)
