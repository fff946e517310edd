"""Output error with multiple shooting: simulate each data segment from its own initial
state through the log's inputs and compare with the measured `q`.

A log is cut into segments of `L` samples; segment `s` is rolled out with RK4 from its
initial state `y0_s = [q, qd]` (taken from the smoothed data, optionally fitted) over
`L - 1` sample intervals, each split into `n_sub` RK4 sub-steps (a runtime count: a
stiffer estimate needs no new compile), with the inputs linearly interpolated between
samples (as `InputTable(interpolation="linear")`).
Segments are vmapped; Jacobians are forward mode (`jax.jacfwd`) through the rollout.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxsoft.identify.equation_error import smoothed_states
from jaxsoft.integrate import fastest_mode_and_rate, rk4_step


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Segments:
    """Stacked segments of one or more logs (all with the same sampling step).

    `tau` `(S, L, 2N)` inputs and `q` `(S, L, 2N)` measured joints at the samples;
    `weight` `(S, 2N)` 1/noise std; `y0` `(S, 4N)` initial states from the smoothed data;
    `dt` sampling step, s; `log_index`, `start` `(S,)`. The RK4 sub-step count is an
    argument of the rollout, not a shape, so one compiled program serves any count.
    """

    tau: jax.Array
    q: jax.Array
    weight: jax.Array
    y0: jax.Array
    dt: jax.Array
    log_index: tuple = dataclasses.field(metadata={"static": True})
    start: tuple = dataclasses.field(metadata={"static": True})

    @property
    def length(self) -> int:
        return self.q.shape[1]


# RK4 is stable for |lambda h| below about 2.8 (2.785 on the negative real axis).
STABLE_RATE_H = 2.0


def substeps(model, params, logs, omega_dt=0.5, n_probe=8):
    """RK4 sub-steps per sample interval so that `omega_max h <= omega_dt` (accuracy) and
    `rate_max h <= STABLE_RATE_H` (stability of heavily damped joints), with `omega_max`,
    `rate_max` from `jaxsoft.integrate.fastest_mode_and_rate` over a few states of the
    logs. Returns `(n_sub, omega_max)`."""
    omega = rate = 0.0
    for log in logs:
        for k in np.linspace(0, log.t.shape[0] - 1, n_probe).astype(int):
            o, r = _probe(model, params, jnp.asarray(log.q[k]))
            omega, rate = max(omega, float(o)), max(rate, float(r))
    if not (np.isfinite(omega) and np.isfinite(rate)):
        raise ValueError("the model's fastest mode is not finite at the logged states: check the parameters")
    dt = logs[0].dt
    return max(1, math.ceil(omega * dt / omega_dt), math.ceil(rate * dt / STABLE_RATE_H)), omega


_probe = jax.jit(fastest_mode_and_rate, static_argnums=0)  # one compile per model and dtype


def compile_ahead(ahead, model, free, free_states, method, theta, y0, seg, base, logs, window_s=0.05):
    """Start compiling, on `ahead` (a `CompileAhead`), what a fit calls: the probe of
    `substeps` (job `"probe"`), `normal_equations` (`"blocks"`) and the open loops of
    `logs` (`"open_loop"` + log length). Arguments as in the later calls (`theta` `(P,)`
    and `y0` `(S, 4N)` arrays, `seg` as spread over the devices); only their shapes,
    dtypes and shardings matter."""
    # Shapes only (no device placement), like the host arrays of the later calls; `seg`
    # and `y0` keep their sharding.
    abstract = functools.partial(jax.eval_shape, lambda *x: x)
    params, theta, base = abstract(free.unpack(theta, base), theta, base)
    # The longest compile first; the sub-step count is a runtime value, any one serves.
    ahead.submit(
        "blocks", normal_equations, model, free, free_states, method, theta, y0, seg, base, np.int32(1)
    )
    ahead.submit("probe", _probe, model, params, *abstract(np.zeros(seg.q.shape[-1])))
    for log in logs:
        arguments = abstract(*open_loop_arguments(log, 1, window_s))
        ahead.submit(f"open_loop{log.t.shape[0]}", open_loop, model, params, *arguments)


def make_segments(logs, length, noise_std, window_s=0.05, span=None):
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
    for i, log in enumerate(logs):
        q_s, qd_s, _ = smoothed_states(log.q, dt, window_s)
        lo, hi = (0, log.t.shape[0]) if span is None else span
        for k in range(lo, hi - length + 1, length):
            taus.append(log.tau[k : k + length])
            qs.append(log.q[k : k + length])
            weights.append(1.0 / noise_std[i])
            y0s.append(np.concatenate([q_s[k], qd_s[k]]))
            index.append(i)
            starts.append(k)
    if not qs:
        raise ValueError(f"the logs are shorter than one segment of {length} samples")
    return Segments(
        tau=jnp.asarray(np.stack(taus)),
        q=jnp.asarray(np.stack(qs)),
        weight=jnp.asarray(np.stack(weights)),
        y0=jnp.asarray(np.stack(y0s)),
        dt=jnp.asarray(dt),
        log_index=tuple(index),
        start=tuple(starts),
    )


def spread_over_devices(seg):
    """`(seg, place)`: `seg` padded to a multiple of the local device count with copies of
    its last segment (zero weight: no residual) and sharded along the segment axis, so
    `normal_equations` runs a share of the rollouts on every device; `place(y0)` does the
    same to initial states `(S, 4N)`. On one device, `seg` itself and `jnp.asarray`."""
    devices = jax.local_devices()
    n_segments = seg.q.shape[0]
    pad = -n_segments % len(devices)
    if len(devices) == 1:
        return seg, jnp.asarray
    sharding = NamedSharding(Mesh(np.array(devices), ("segments",)), PartitionSpec("segments"))

    def place(x, scale=1.0):
        x = jnp.asarray(x)
        return jax.device_put(jnp.concatenate([x, jnp.repeat(scale * x[-1:], pad, axis=0)]), sharding)

    padded = dataclasses.replace(
        seg, tau=place(seg.tau), q=place(seg.q), weight=place(seg.weight, 0.0), y0=place(seg.y0),
        log_index=seg.log_index + seg.log_index[-1:] * pad, start=seg.start + seg.start[-1:] * pad,
    )  # fmt: skip
    return padded, place


def unpadded(blocks, n_segments):
    """`normal_equations` blocks with the per-segment entries cut to the first `n_segments`."""
    return {k: v[:n_segments] if k in ("r", "Hty", "Hyy", "gy") else v for k, v in blocks.items()}


def rollout(model, params, y0, tau, dt, n_sub, batched=True):
    """Joint vectors `(L, 2N)` of one segment: RK4 from `y0` `(4N,)` through the inputs
    `tau` `(L, 2N)` (linear between samples `dt` apart), `n_sub` (an integer, traced or
    not) sub-steps per sample interval.

    `batched` (under vmap, over segments and Jacobian columns): the state is carried as
    a list of scalars, the layout of `simulate(..., batched=True)`. No reverse mode runs
    through it, so the RK4 stages are a scan (faster to compile)."""
    n_joints = 2 * model.n_sections
    n_sub = jnp.asarray(n_sub, jnp.int32)
    h = dt / n_sub.astype(tau.dtype)

    def interval(y, k):
        slope = (tau[k + 1] - tau[k]) / n_sub.astype(tau.dtype)  # change per sub-step

        def substep(i, y_):
            first = tau[k] + i.astype(tau.dtype) * slope
            return rk4_step(
                model, params, y_, 0.0, h, lambda t, q, qd: first + (t / h) * slope, scan_stages=True
            )

        y = jax.lax.fori_loop(0, n_sub, substep, y)
        return y, jnp.stack(y[:n_joints]) if batched else y[:n_joints]

    init = [y0[j] for j in range(2 * n_joints)] if batched else y0
    _, qs = jax.lax.scan(interval, init, jnp.arange(tau.shape[0] - 1))
    return jnp.concatenate([y0[None, :n_joints], qs])


def _segment_residual(model, free, theta, y0, tau, q, weight, dt, n_sub, base):
    params = free.unpack(theta, base)
    sim = rollout(model, params, y0, tau, dt, n_sub)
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
def normal_equations(model, free, free_states, method, theta, y0, seg, base, n_sub):
    """Weighted residuals and Gauss-Newton blocks of all segments, rolled out with `n_sub`
    RK4 sub-steps per sample (an int32 scalar); `method` `"jvp"` or `"fd"`.

    **Returns:** dict with `cost` (sum of squares, inf if a rollout failed), `r` `(S, R)`,
    `Htt` `(P, P)`, `gt` `(P,)`, and with `free_states`: `Hty` `(S, P, 4N)`, `Hyy`
    `(S, 4N, 4N)`, `gy` `(S, 4N)`.
    """
    P = theta.shape[0]

    def one(y, tau, q, w):
        def f(x):
            y_ = x[P:] if free_states else y
            return _segment_residual(model, free, x[:P], y_, tau, q, w, seg.dt, n_sub, base)

        x = jnp.concatenate([theta, y]) if free_states else theta
        return _value_and_jacobian(f, x, method)

    r, jac = jax.vmap(one)(y0, seg.tau, seg.q, seg.weight)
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
    return np.asarray(open_loop(model, params, *open_loop_arguments(log, n_sub, window_s)))


def open_loop_arguments(log, n_sub, window_s=0.05):
    """`(y0, tau, dt, n_sub)` of `open_loop` for a whole log."""
    seg = make_segments([log], log.t.shape[0], [np.ones(log.q.shape[1])], window_s)
    return seg.y0[0], seg.tau[0], seg.dt, np.int32(n_sub)


@functools.partial(jax.jit, static_argnums=0)
def open_loop(model, params, y0, tau, dt, n_sub):
    """`rollout` of one state (array layout), compiled once per log length."""
    return rollout(model, params, y0, tau, dt, n_sub, batched=False)
