"""Output error with multiple shooting: simulate each data segment from its own initial
state through the log's inputs and compare with the measured `q`.

A log is cut into segments of `L` samples; segment `s` is rolled out with RK4 from its
initial state `y0_s = [q, qd]` (taken from the smoothed data, optionally fitted) over
`L - 1` sample intervals, each split into `n_sub` RK4 sub-steps, with the inputs
linearly interpolated between samples (as `InputTable(interpolation="linear")`).
Segments are vmapped; Jacobians are forward mode (`jax.jacfwd`) through the rollout.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.identify.equation_error import smoothed_states
from jaxsoft.integrate import fastest_mode, rk4_step


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Segments:
    """Stacked segments of one or more logs (all with the same sampling step).

    `tau_half` `(S, 2 (L - 1) n_sub + 1, 2N)`: inputs at every half sub-step;
    `q` `(S, L, 2N)` measured; `weight` `(S, 2N)` 1/noise std; `y0` `(S, 4N)` initial
    states from the smoothed data; `h` sub-step, s; `log_index`, `start` `(S,)`.
    """

    tau_half: jax.Array
    q: jax.Array
    weight: jax.Array
    y0: jax.Array
    h: jax.Array
    log_index: tuple = dataclasses.field(metadata={"static": True})
    start: tuple = dataclasses.field(metadata={"static": True})

    @property
    def length(self) -> int:
        return self.q.shape[1]

    @property
    def n_sub(self) -> int:
        return (self.tau_half.shape[1] - 1) // (2 * (self.length - 1))


def substeps(model, params, logs, omega_dt=0.5, n_probe=8):
    """RK4 sub-steps per sample interval so that `omega_max h <= omega_dt`, with
    `omega_max` the fastest mode (`jaxsoft.integrate.fastest_mode`) over a few states
    of the logs. Returns `(n_sub, omega_max)`."""
    omega = 0.0
    for log in logs:
        for k in np.linspace(0, log.t.shape[0] - 1, n_probe).astype(int):
            omega = max(omega, float(_fastest_mode(model, params, jnp.asarray(log.q[k]))))
    if not np.isfinite(omega):
        raise ValueError("the model's fastest mode is not finite at the logged states: check the parameters")
    dt = logs[0].dt
    return max(1, math.ceil(omega * dt / omega_dt)), omega


_fastest_mode = jax.jit(fastest_mode, static_argnums=0)  # one compile per model and dtype


def make_segments(logs, length, n_sub, noise_std, window_s=0.05, span=None):
    """Cut `logs` into segments of `length` samples (the remainder at the end of each log
    is dropped). `noise_std`: list of `(2N,)` per log. `span`: optional `(start, stop)`
    sample range used in every log (for a held-out part)."""
    dt = logs[0].dt
    for log in logs:
        if abs(log.dt - dt) > 1e-9 * dt:
            raise ValueError(
                f"logs fitted jointly need one sampling step: {logs[0].source} has {dt} s, {log.source} {log.dt} s"
            )
    taus, qs, weights, y0s, index, starts = [], [], [], [], [], []
    fine = np.arange(2 * (length - 1) * n_sub + 1) / (2 * n_sub)  # in samples
    for i, log in enumerate(logs):
        q_s, qd_s, _ = smoothed_states(log.q, dt, window_s)
        lo, hi = (0, log.t.shape[0]) if span is None else span
        for k in range(lo, hi - length + 1, length):
            window = log.tau[k : k + length]
            taus.append(
                np.stack([np.interp(fine, np.arange(length), column) for column in window.T], axis=-1)
            )
            qs.append(log.q[k : k + length])
            weights.append(1.0 / noise_std[i])
            y0s.append(np.concatenate([q_s[k], qd_s[k]]))
            index.append(i)
            starts.append(k)
    if not qs:
        raise ValueError(f"the logs are shorter than one segment of {length} samples")
    return Segments(
        tau_half=jnp.asarray(np.stack(taus)),
        q=jnp.asarray(np.stack(qs)),
        weight=jnp.asarray(np.stack(weights)),
        y0=jnp.asarray(np.stack(y0s)),
        h=jnp.asarray(dt / n_sub),
        log_index=tuple(index),
        start=tuple(starts),
    )


def rollout(model, params, y0, tau_half, h, length, n_sub, batched=True):
    """Joint vectors `(length, 2N)` of one segment: RK4 from `y0` `(4N,)`.

    `batched` (under vmap, over segments and Jacobian columns): the state is carried as
    a list of scalars, the layout of `simulate(..., batched=True)`. No reverse mode runs
    through it, so the RK4 stages are a scan (faster to compile)."""
    n_joints = 2 * model.n_sections

    def substep(y, i):
        ta, tm, tb = tau_half[2 * i], tau_half[2 * i + 1], tau_half[2 * i + 2]

        def tau_fn(t, q, qd):  # exact at the RK4 stage times 0, h/2, h
            u = 2.0 * t / h
            return jnp.where(u <= 1.0, ta + u * (tm - ta), tm + (u - 1.0) * (tb - tm))

        return rk4_step(model, params, y, 0.0, h, tau_fn, scan_stages=True), None

    def interval(y, k):
        y, _ = jax.lax.scan(substep, y, k * n_sub + jnp.arange(n_sub))
        return y, jnp.stack(y[:n_joints]) if batched else y[:n_joints]

    init = [y0[j] for j in range(2 * n_joints)] if batched else y0
    _, qs = jax.lax.scan(interval, init, jnp.arange(length - 1))
    return jnp.concatenate([y0[None, :n_joints], qs])


def _segment_residual(model, free, theta, y0, tau_half, q, weight, h, base, n_sub):
    params = free.unpack(theta, base)
    sim = rollout(model, params, y0, tau_half, h, q.shape[0], n_sub)
    r = ((sim - q) * weight[None, :]).reshape(-1)
    # A failed rollout (non-finite, or a length <= 0) gives inf: the solver rejects the step.
    bad = ~jnp.all(jnp.isfinite(sim)) | jnp.any(sim[:, : model.n_sections] <= 0)
    return jnp.where(bad, jnp.inf, r)


FD_STEP = 1e-6  # forward differences: relative step (theta is log-space, so relative too)


def _value_and_jacobian(f, x, method):
    """`f(x)` and its Jacobian `(R, X)`: forward mode (`"jvp"`, exact) or forward
    differences (`"fd"`, about 1e-6 relative error), each one vmapped batch of rollouts
    (the primal included), so the rollout is compiled once."""
    basis = jnp.eye(x.shape[0], dtype=x.dtype)
    if method == "jvp":
        r, jac = jax.vmap(lambda v: jax.jvp(f, (x,), (v,)), out_axes=(None, 0))(basis)
        return r, jac.T
    step = FD_STEP * jnp.maximum(1.0, jnp.abs(x))
    points = jnp.concatenate([x[None, :], x[None, :] + basis * step[:, None]])
    values = jax.vmap(f)(points)
    return values[0], ((values[1:] - values[0][None, :]) / step[:, None]).T


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 3))
def normal_equations(model, free, free_states, method, theta, y0, seg, base):
    """Weighted residuals and Gauss-Newton blocks of all segments; `method` `"jvp"` or `"fd"`.

    **Returns:** dict with `cost` (sum of squares, inf if a rollout failed), `r` `(S, R)`,
    `Htt` `(P, P)`, `gt` `(P,)`, and with `free_states`: `Hty` `(S, P, 4N)`, `Hyy`
    `(S, 4N, 4N)`, `gy` `(S, 4N)`.
    """
    P = theta.shape[0]

    def one(y, tau, q, w):
        def f(x):
            y_ = x[P:] if free_states else y
            return _segment_residual(model, free, x[:P], y_, tau, q, w, seg.h, base, seg.n_sub)

        x = jnp.concatenate([theta, y]) if free_states else theta
        return _value_and_jacobian(f, x, method)

    r, jac = jax.vmap(one)(y0, seg.tau_half, seg.q, seg.weight)
    Jt = jac[..., :P]
    out = {
        "cost": jnp.sum(r**2),
        "r": r,
        "Htt": jnp.einsum("srp,srk->pk", Jt, Jt),
        "gt": jnp.einsum("srp,sr->p", Jt, r),
    }
    if free_states:
        Jy = jac[..., P:]
        out.update(
            Hty=jnp.einsum("srp,sry->spy", Jt, Jy),
            Hyy=jnp.einsum("srx,sry->sxy", Jy, Jy),
            gy=jnp.einsum("sry,sr->sy", Jy, r),
        )
    return out


def simulate_log(model, params, log, n_sub, window_s=0.05):
    """Open-loop prediction of a whole log from its smoothed initial state: `(T, 2N)`."""
    seg = make_segments([log], log.t.shape[0], n_sub, [np.ones(log.q.shape[1])], window_s)
    return np.asarray(_open_loop(model, params, seg.y0[0], seg.tau_half[0], seg.h, log.t.shape[0], n_sub))


@functools.partial(jax.jit, static_argnums=(0, 5, 6))
def _open_loop(model, params, y0, tau_half, h, length, n_sub):
    return rollout(model, params, y0, tau_half, h, length, n_sub, batched=False)
