"""Gauss-Newton blocks of the multiple-shooting problem: the residuals and their Jacobian
with respect to the log-parameters and each segment's initial state.

Segments are vmapped; each segment's Jacobian is one vmapped batch of rollouts (forward
differences, or forward mode `jax.jvp`), so the rollout is compiled once. With a robust
loss, residuals and Jacobian rows are scaled by `sqrt(rho'(r^2))` (iteratively
reweighted least squares): the blocks are then those of `problem.loss`.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.identify import shared_programs
from jaxsoft.identify.problem import robust_cost, robust_weight, segment_residuals

FD_STEP = 1e-6  # forward differences: relative step (theta is log-space, so relative too)
# `damped_gauss_newton` stops once a step changes the cost by less than this (relative): in
# float64 a converged fit of a segment's state stalls at about 1e-14 after 3-4 steps.
STALL_RTOL = 1e-10


def check_jacobian(method):
    """`ValueError` unless `method` is `"fd"` (forward differences) or `"jvp"` (forward mode)."""
    if method not in ("fd", "jvp"):
        raise ValueError(f"jacobian must be 'fd' or 'jvp', got {method!r}")


def precision_warnings():
    """`[warning]` when JAX computes in float32 (`jax_enable_x64` off), else `[]`: the
    forward-difference Jacobians then carry about 1e-4 relative error, so a fit can stop
    short of the minimum and its intervals are approximate (`jaxsoft identify` runs in
    float64)."""
    if jax.config.jax_enable_x64:
        return []
    warning = (
        "fitted in float32 (jax_enable_x64 is off): the minimum and intervals are approximate; call "
        "jax.config.update('jax_enable_x64', True) before the fit"
    )
    return [warning]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class NormalEquations:
    """Data part of the Gauss-Newton system at one point.

    `cost` (the data loss, inf if a rollout failed); `r` `(S, R)` weighted (robust-scaled)
    residuals; `Htt` `(P, P)`, `gt` `(P,)`; with free states `Hty` `(S, P, 4N)`, `Hyy`
    `(S, 4N, 4N)`, `gy` `(S, 4N)` (else None).
    """

    cost: jax.Array
    r: jax.Array
    Htt: jax.Array
    gt: jax.Array
    Hty: jax.Array | None = None
    Hyy: jax.Array | None = None
    gy: jax.Array | None = None

    def first(self, n_segments, n_params=None):
        """The blocks with the per-segment entries cut to the first `n_segments` (padding off)
        and the parameter entries to the first `n_params` (a shared layout's extra columns
        off), as numpy arrays (cut on the host: no small program to compile)."""
        cut = {
            name: np.asarray(getattr(self, name))[:n_segments]
            for name in ("r", "Hty", "Hyy", "gy")
            if getattr(self, name) is not None
        }
        if n_params is not None:
            cut |= {"Htt": np.asarray(self.Htt)[:n_params, :n_params], "gt": np.asarray(self.gt)[:n_params]}
            if self.Hty is not None:
                cut["Hty"] = cut["Hty"][:, :n_params]
        return dataclasses.replace(self, **cut)


def _value_and_jacobian(f, x, method, basis=None):
    """`f(x)` and its Jacobian `(R, D)` along the `D` rows of `basis` (unit vectors; default
    every coordinate of `x`): forward mode (`"jvp"`, exact) or forward differences (`"fd"`,
    about 1e-6 relative error), each one vmapped batch of rollouts (the primal included)."""
    along_coordinates = basis is None
    basis = jnp.eye(x.shape[0], dtype=x.dtype) if along_coordinates else basis
    if method == "jvp":
        r, jac = jax.vmap(lambda v: jax.jvp(f, (x,), (v,)), out_axes=(None, 0))(basis)
        return r, jac.T
    # Not below sqrt(eps): in float32 a 1e-6 step is a few ulps and the difference is noise.
    step = max(FD_STEP, float(np.sqrt(jnp.finfo(x.dtype).eps))) * jnp.maximum(1.0, jnp.abs(x))
    step = step if along_coordinates else basis @ step
    points = jnp.concatenate([x[None, :], x[None, :] + basis * step[:, None]])
    values = jax.vmap(f)(points)
    return values[0], ((values[1:] - values[0][None, :]) / step[:, None]).T


def _directions(problem, n_x, dtype):
    """The rows of the blocks' Jacobian basis: None (every coordinate) without a shared
    layout, else its parameter `columns` and then the segment state's coordinates."""
    if problem.layout is None:
        return None
    eye = jnp.eye(n_x, dtype=dtype)
    return jnp.concatenate([eye[problem.layout.columns], eye[problem.free.size :]])


@functools.partial(jax.jit, static_argnums=(1,))
def normal_equations(problem, method, log_params, states, n_sub):
    """`NormalEquations` of `problem` at `(log_params (P,), states (S, 4N))` with `n_sub`
    RK4 sub-steps per sample (an int32 scalar, runtime: `problem.n_sub` is not used, so
    one compiled program serves any count); `method` `"fd"` or `"jvp"`. With a shared
    layout (`problem.layout`), the parameter blocks are those of its `columns` `(K,)`."""
    P = log_params.shape[0]
    seg = problem.segments

    def one(y, tau, q, w):
        def f(x):
            y_ = x[P:] if problem.free_states else y
            return segment_residuals(problem, x[:P], y_, tau, q, w, n_sub)

        x = jnp.concatenate([log_params, y]) if problem.free_states else log_params
        return _value_and_jacobian(f, x, method, _directions(problem, x.shape[0], x.dtype))

    r, jac = jax.vmap(one)(states, seg.tau, seg.q, seg.weight)
    K = P if problem.layout is None else problem.layout.columns.shape[0]
    return blocks_of(r, jac, K, problem.free_states, problem.robust, problem.robust_scale)


def blocks_of(r, jac, P, free_states, robust=None, robust_scale=1.0):
    """`NormalEquations` of per-segment residuals `r` `(S, R)` and their Jacobians `jac`
    `(S, R, P [+ 4N])` (the `P` shared unknowns first, then the segment's own state when
    `free_states`), scaled for the `robust` loss."""
    s = r**2
    scale = jnp.sqrt(robust_weight(s, robust, robust_scale))
    cost = jnp.sum(robust_cost(s, robust, robust_scale))
    r, jac = r * scale, jac * scale[..., None]
    Jt = jac[..., :P]
    out = NormalEquations(
        cost=cost,
        r=r,
        Htt=jnp.einsum("srp,srk->pk", Jt, Jt),
        gt=jnp.einsum("srp,sr->p", Jt, r),
    )
    if not free_states:
        return out
    Jy = jac[..., P:]
    return dataclasses.replace(
        out,
        Hty=jnp.einsum("srp,sry->spy", Jt, Jy),
        Hyy=jnp.einsum("srx,sry->sxy", Jy, Jy),
        gy=jnp.einsum("sry,sr->sy", Jy, r),
    )


@jax.jit
def data_cost(problem, log_params, states, n_sub):
    """The data loss `sum rho(r^2)` of `problem` at `(log_params (P,), states (S, 4N))`
    (inf if a rollout fails), from forward rollouts only: `NormalEquations.cost` for about
    one Jacobian column's work, to screen a Levenberg-Marquardt trial before its blocks."""
    seg = problem.segments

    def one(y, tau, q, w):
        return segment_residuals(problem, log_params, y, tau, q, w, n_sub)

    r = jax.vmap(one)(states, seg.tau, seg.q, seg.weight)
    return jnp.sum(robust_cost(r**2, problem.robust, problem.robust_scale))


def evaluator(problem, spread, place, method, substeps=None):
    """`blocks(log_params, states) -> NormalEquations` (numpy in, device out) of `problem`,
    evaluated on `spread` (the problem with its segments padded and sharded over the
    devices, `segments.spread_over_devices`, perhaps laid out for shared programs,
    `shared_programs.lay_out`) with `substeps(log_params)` RK4 sub-steps per sample
    (default: `problem.n_sub`; a runtime value, so every count shares one program)."""
    check_jacobian(method)
    count = _counter(problem, substeps)
    on_devices = dataclasses.replace(spread, n_sub=1)  # the count is a runtime argument
    lift = shared_programs.lifter(spread, problem.free.size)

    def blocks(log_params, states):
        n_sub = jnp.int32(count(log_params))
        out = normal_equations(on_devices, method, lift(log_params), place(states), n_sub)
        return out.first(problem.segments.count, problem.free.size)

    return blocks


def cost_evaluator(problem, spread, place, substeps=None):
    """`cost(log_params, states) -> float`: `data_cost` of `problem` (numpy in), evaluated
    like `evaluator`'s blocks (padded segments carry no weight)."""
    count = _counter(problem, substeps)
    on_devices = dataclasses.replace(spread, n_sub=1)
    lift = shared_programs.lifter(spread, problem.free.size)

    def cost(log_params, states):
        n_sub = jnp.int32(count(log_params))
        return float(data_cost(on_devices, lift(log_params), place(states), n_sub))

    return cost


def _counter(problem, substeps):
    return (lambda log_params: problem.n_sub) if substeps is None else substeps


def damped_gauss_newton(residual, y0, iterations):
    """Up to `iterations` Gauss-Newton steps on `y` `(Y,)` for `residual(y)`, with a tiny
    Levenberg damping and forward-difference Jacobians (one vmapped batch of `Y + 1`
    evaluations per step: one copy of the rollout in the program, which compiles about as
    fast as a plain rollout). Stops early once a step changes `|r|^2` by less than
    `STALL_RTOL` (relative; at least 10 eps of the dtype), or a rollout fails (stepping on
    from the best point would only repeat the failed step). Not reverse-differentiable (a
    while loop): hold its inputs with `jax.lax.stop_gradient` under `jax.grad`.
    **Returns:** the best point seen (lowest `|r|^2`)."""
    rtol = max(STALL_RTOL, 10.0 * float(jnp.finfo(y0.dtype).eps))

    def step(carry):
        y, best, best_cost, previous, evaluations, _ = carry
        r, jac = _value_and_jacobian(residual, y, "fd")
        cost = jnp.sum(r**2)
        better = cost < best_cost  # NaN (a failed rollout) is never better
        best, best_cost = jnp.where(better, y, best), jnp.where(better, cost, best_cost)
        H = jac.T @ jac
        H = H + 1e-9 * jnp.trace(H) / H.shape[0] * jnp.eye(H.shape[0], dtype=H.dtype)
        y_new = y - jnp.linalg.solve(H, jac.T @ r)
        stalled = ~jnp.isfinite(cost) | (jnp.abs(previous - cost) <= rtol * cost)
        y_new = jnp.where(jnp.all(jnp.isfinite(y_new)), y_new, best)
        return y_new, best, best_cost, cost, evaluations + 1, stalled

    def going(carry):  # the last step's point is not evaluated: one evaluation more than steps
        *_, evaluations, stalled = carry
        return (evaluations <= iterations) & ~stalled

    inf = jnp.asarray(jnp.inf, y0.dtype)
    start = (y0, y0, inf, inf, jnp.int32(0), jnp.asarray(False))
    return jax.lax.while_loop(going, step, start)[1]


def refit_states(problem, log_params, states, iterations=3):
    """Each segment's initial state `(S, 4N)` refitted from `states` by
    `damped_gauss_newton` with the parameters held at `log_params`."""
    seg = problem.segments

    def one(y, tau, q, w):
        return damped_gauss_newton(
            lambda y_: segment_residuals(problem, log_params, y_, tau, q, w, problem.n_sub, batched=False),
            y,
            iterations,
        )

    return jax.vmap(one)(states, seg.tau, seg.q, seg.weight)
