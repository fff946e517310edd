"""Fixed-step RK4 over `lax.scan`, with inputs, saving and failure reporting."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.inputs import as_input_function
from jaxsoft.kinematics import stored

OK, NONFINITE, NONPOSITIVE_LENGTH = 0, 1, 2
# No physical arm reaches 1e8 m, 1/m or their rates: a state beyond it has diverged.
DIVERGENCE_BOUND = 1e8
STATUS_MESSAGES = {
    OK: "ok",
    NONFINITE: (
        f"the state diverged (NaN, inf, or |q|, |qd| above {DIVERGENCE_BOUND:g} in SI units): "
        "the step is probably unstable, try a smaller dt"
    ),
    NONPOSITIVE_LENGTH: (
        "a section length reached zero or below: the arm collapsed (too soft, or too large a "
        "load), or the step is unstable (try a smaller dt)"
    ),
}


class Status(NamedTuple):
    """Why and when a rollout stopped: `code` (0 ok, 1 non-finite, 2 length <= 0),
    `step` (first failed RK4 step, -1 if none) and `time` (s, NaN if none)."""

    code: jax.Array
    step: jax.Array
    time: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Saved samples of a rollout: `t` `(T,)` s, `q`, `qd`, `tau` `(T, 2N)`, and `status`.

    After a failure, samples from the failed step on are NaN.
    """

    t: jax.Array
    q: jax.Array
    qd: jax.Array
    tau: jax.Array
    status: Status

    @property
    def ok(self):
        return self.status.code == OK

    def message(self) -> str:
        """A one-line, human-readable status (outside jit)."""
        return status_message(self.status)


def status_message(status) -> str:
    """`"ok"` or `"failed at t = ... s (step k): why"` for a `Status` (outside jit)."""
    code = int(status.code)
    if code == OK:
        return "ok"
    return f"failed at t = {float(status.time):.6g} s (step {int(status.step)}): {STATUS_MESSAGES[code]}"


def _rhs(model, params, tau_fn, n):
    """`f(t, y) = [qd, qdd]` for a packed state `y`: an array `(4N,)`, or a list of 4N
    scalars (the batched layout, `ContinuumModel.acceleration_parts`)."""

    def f(t_, y_):
        q, qd = y_[:n], y_[n:]
        if isinstance(y_, list):
            tau = tau_fn(t_, jnp.stack(q), jnp.stack(qd))
            # Stored (computed once): else XLA re-evaluates the input inside every consumer of
            # tau in the scalar program, which made a sinusoidal input cost 2.7x (issue 14).
            tau = stored([tau[j] for j in range(n)], q[0])
            return list(qd) + model.acceleration_parts(params, q, qd, tau)
        return jnp.concatenate([qd, model.acceleration(params, q, qd, tau_fn(t_, q, qd))])

    return f


def _axpy(a, x, y):
    """`y + a x` for arrays or lists of scalars."""
    return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)


# Classical RK4 as four identical stages: stage s evaluates f at t + c_s dt and
# y + c_s dt k_{s-1}, and adds b_s dt k_s to the result.
_RK4_C = (0.0, 0.5, 0.5, 1.0)
_RK4_B = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)


def rk4_step(model, params, y, t, dt, tau_fn, scan_stages=False):
    """One classical RK4 step of the packed state `y = [q, qd]`: an array `(4N,)`, or a
    list of 4N scalars (batched layout, see `simulate(..., batched=True)`).

    `scan_stages`: run the four stages as a `lax.scan`, so that the program holds one
    copy of the dynamics instead of four: what forward-only fits want (`jaxsoft.identify`).
    Measured with every rollout scanned (`benchmarks/results/simulate_scan_stages.json`
    against `simulate.json`, batch 1024 float32): compile 4.0 s instead of 12.5 s, run
    318k instead of 376k rollout-steps/s; reverse mode 21.6x the forward time instead
    of 6.7x."""
    f = _rhs(model, params, tau_fn, len(y) // 2)

    def stage(carry, c, b):
        k, total = carry  # k None: the first stage, at y itself
        k = f(t + c * dt, y if k is None else _axpy(c * dt, k, y))
        return k, _axpy(b * dt, k, total)

    if scan_stages:
        dtype = jnp.result_type(*jax.tree_util.tree_leaves(y))
        coefficients = (jnp.asarray(_RK4_C, dtype), jnp.asarray(_RK4_B, dtype))
        carry = (jax.tree_util.tree_map(jnp.zeros_like, y), y)
        carry, _ = jax.lax.scan(lambda carry_, cb: (stage(carry_, *cb), None), carry, coefficients)
    else:
        carry = (None, y)
        for c, b in zip(_RK4_C, _RK4_B):
            carry = stage(carry, c, b)
    return carry[1]


def semi_implicit_euler_step(model, params, y, t, dt, tau_fn):
    """One symplectic (semi-implicit) Euler step: `qd += dt qdd(q, qd)`, then `q += dt qd`.
    First order, one dynamics call per step; for quick, rough rollouts."""
    n = len(y) // 2
    qd = _axpy(dt, _rhs(model, params, tau_fn, n)(t, y)[n:], y[n:])
    q = _axpy(dt, qd, y[:n])
    return q + qd if isinstance(y, list) else jnp.concatenate([q, qd])


SOLVERS = {"rk4": rk4_step, "semi_implicit_euler": semi_implicit_euler_step}


def _step_count(dt, t1, save_every):
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")
    if not (np.isfinite(t1) and t1 >= 0):
        raise ValueError(f"t1 must be a non-negative number of seconds, got {t1}")
    if int(save_every) != save_every or save_every < 1:
        raise ValueError(f"save_every must be a positive integer, got {save_every}")
    n_steps = int(np.rint(t1 / dt))
    if abs(n_steps * dt - t1) > 1e-9 * max(1.0, abs(t1)):
        raise ValueError(f"t1 = {t1} is not a whole number of steps dt = {dt}")
    if n_steps % save_every:
        raise ValueError(
            f"the {n_steps} steps are not a whole number of save intervals save_every = {save_every}"
        )
    return n_steps, n_steps // int(save_every)


def simulate(
    model, params, q0, qd0, inputs=None, *, dt, t1, save_every=1, t0=0.0, step0=0, solver="rk4",
    batched=False,
):  # fmt: skip
    """Roll the arm out from `(q0, qd0)` over `[t0, t0 + t1]` with fixed-step RK4.

    **Arguments:**
    - `model`, `params`: a `PCC` or `Paper2007` and its `Params`.
    - `q0`, `qd0`: initial joint vector and rate, shape `(2N,)`; the dtype of `q0`
      sets the precision.
    - `inputs`: see `as_input_function` (None, `tau(t, q, qd)`, `InputTable`, array).
    - `dt`: step, s; `t1`: duration, s (a whole number of steps); `save_every`:
      steps between saved samples; `t0`: start time, s (may be traced); `step0`: steps
      already taken (an integer, may be traced): this call's step k is at
      `t0 + (step0 + k) dt` and `status.step` counts from `step0`, so a horizon cut into
      windows, each from the last state of the one before, is bitwise one rollout.
    - `solver`: `"rk4"` (classical, 4th order, default) or `"semi_implicit_euler"`.
    - `batched`: set True when the call runs under `jax.vmap` (as `montecarlo` and
      `identify` do). The state is then carried as 4N separate numbers and the dynamics
      run as a scalar program (`ContinuumModel.acceleration_parts`), in which every
      operation is elementwise over the batch and vectorised across rollouts: about 3x
      more rollout-steps/s for a PCC batch of 1024 in float32 (`benchmarks/`), but
      slower for one rollout and slower to compile. Same results to rounding.

    **Returns:** a `Trajectory` of `t1 / (dt save_every) + 1` samples, starting at t0.
    A non-finite state or a section length <= 0 stops the rollout: `status` says
    when and why, and later samples are NaN. jit-, vmap- and grad-compatible
    (`dt`, `t1`, `save_every` are static); reverse mode stores one state per step
    (`(4N + 2)` numbers, ~10 MB for 100 000 steps of 3 sections) and recomputes each
    step's internals (`jax.checkpoint`), instead of keeping every intermediate (~28 KiB
    per step).
    """
    model.check_params(params)
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {sorted(SOLVERS)}, got {solver!r}")
    _step_count(dt, t1, save_every)
    q0 = jnp.asarray(q0)
    dtype = q0.dtype if jnp.issubdtype(q0.dtype, jnp.floating) else jnp.result_type(float)
    q0 = q0.astype(dtype)
    qd0 = jnp.asarray(qd0, dtype)
    n_joints = 2 * model.n_sections
    if q0.shape != (n_joints,) or qd0.shape != (n_joints,):
        raise ValueError(f"q0 and qd0 must have shape ({n_joints},), got {q0.shape} and {qd0.shape}")
    t0 = jnp.asarray(t0, dtype)
    step0 = jnp.asarray(step0, jnp.int32)
    if inputs is not None and not callable(inputs):
        inputs = as_input_function(inputs, n_joints, dt, dtype, t0)
    static = {"dt": dt, "t1": t1, "save_every": int(save_every), "solver": solver, "batched": bool(batched)}
    arrays = (params, q0, qd0, t0, step0)
    if any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves((arrays, inputs))):
        return _rollout(model, *arrays, inputs, **static)
    # Called outside jit: compile once per (model, inputs structure, dt, t1, ...) and reuse.
    if all(isinstance(x, (jax.Array, np.ndarray)) for x in jax.tree_util.tree_leaves(inputs)):
        return _rollout_jit(model, *arrays, inputs, **static)
    return _rollout_jit_static_inputs(model, *arrays, inputs, **static)


def _packed(y):
    """The state as one array `(4N,)`."""
    return jnp.stack(y) if isinstance(y, list) else y


def rollout(
    model, params, y0, tau_fn, *, dt, n_saves, save_every=1, n_sub=1, t0=0.0, step0=0, solver="rk4",
    batched=False, scan_stages=False,
):  # fmt: skip
    """The rollout engine: every simulation in jaxsoft (`simulate`, `simulate_in_chunks`,
    the fit's segments and open-loop predictions, Monte-Carlo) steps through here.

    From the packed state `y0 = [q, qd]` `(4N,)` at time `t0 + step0 dt` (`step0`: steps
    already taken, an integer, may be traced), take `n_saves * save_every` steps of `dt` s, each split into `n_sub` sub-steps of the `solver` (a Python int, or a
    traced integer: one compiled program for any count, forward mode only), with
    generalized forces `tau_fn(t, q, qd)` (see `jaxsoft.inputs`).

    - `batched`: carry the state as 4N scalars (the layout for `jax.vmap`, see `simulate`);
    - `scan_stages`: RK4's stages as a scan (one copy of the dynamics: faster compile, for
      forward-only rollouts, see `rk4_step`).

    One failure policy: after every step the state must satisfy `|y| <= DIVERGENCE_BOUND`
    (which also rejects NaN and inf) and positive section lengths; the first step that
    does not sets `Status` (`code`, `step` counted from `step0`, `time` at its end) and every
    later state is NaN.
    Each step is checkpointed (`jax.checkpoint`): reverse mode stores one state per step.

    **Returns:** `(ys, status)`: the packed states `(n_saves + 1, 4N)` at
    `t0 + (step0 + i save_every) dt`.
    """
    solver_step = SOLVERS[solver]
    dtype = y0.dtype
    n = model.n_sections
    dt = jnp.asarray(dt, dtype)
    t0 = jnp.asarray(t0, dtype)
    step0 = jnp.asarray(step0, jnp.int32)
    static_sub = isinstance(n_sub, int)
    h = dt / n_sub if static_sub else dt / jnp.asarray(n_sub, jnp.int32).astype(dtype)
    options = {"scan_stages": True} if scan_stages else {}

    def substep(t_step, i, y):
        return solver_step(model, params, y, t_step + i.astype(dtype) * h, h, tau_fn, **options)

    @jax.checkpoint
    def step(carry, k):
        y, code, fail_step = carry
        t_step = t0 + (step0 + k).astype(dtype) * dt
        if static_sub and n_sub == 1:
            y_new = substep(t_step, jnp.asarray(0, jnp.int32), y)
        else:
            y_new = jax.lax.fori_loop(0, n_sub, lambda i, y_: substep(t_step, i, y_), y)
        packed = _packed(y_new)
        new_code = jnp.where(
            ~jnp.all(jnp.abs(packed) <= DIVERGENCE_BOUND),  # also catches NaN and inf
            NONFINITE,
            jnp.where(jnp.any(packed[:n] <= 0), NONPOSITIVE_LENGTH, OK),
        )
        failed_now = (code == OK) & (new_code != OK)
        code = jnp.where(code == OK, new_code, code)
        fail_step = jnp.where(failed_now, step0 + k, fail_step)
        y_new = jax.tree_util.tree_map(lambda v: jnp.where(code == OK, v, jnp.nan), y_new)
        return (y_new, code, fail_step), None

    def save_interval(carry, i):
        ks = i * save_every + jnp.arange(save_every, dtype=jnp.int32)
        carry, _ = jax.lax.scan(step, carry, ks)
        return carry, _packed(carry[0])

    y_init = [y0[j] for j in range(4 * n)] if batched else y0
    init = (y_init, jnp.asarray(OK, jnp.int32), jnp.asarray(-1, jnp.int32))
    (_, code, fail_step), ys = jax.lax.scan(save_interval, init, jnp.arange(n_saves, dtype=jnp.int32))
    fail_time = jnp.where(code == OK, jnp.nan, t0 + (fail_step + 1).astype(dtype) * dt)  # fail_step is global
    return jnp.concatenate([y0[None], ys]), Status(code, fail_step, fail_time)


def _rollout(model, params, q0, qd0, t0, step0, inputs, *, dt, t1, save_every, solver, batched=False):
    """`simulate` on checked arguments: the engine, then the saved samples as a `Trajectory`."""
    _, n_saves = _step_count(dt, t1, save_every)
    dtype = q0.dtype
    n_joints = 2 * model.n_sections
    tau_fn = as_input_function(inputs, n_joints, dt, dtype, t0)
    ys, status = rollout(
        model, params, jnp.concatenate([q0, qd0]), tau_fn, dt=dt, n_saves=n_saves,
        save_every=save_every, t0=t0, step0=step0, solver=solver, batched=batched,
    )  # fmt: skip
    dt_ = jnp.asarray(dt, dtype)
    t = t0 + step0.astype(dtype) * dt_ + jnp.arange(n_saves + 1, dtype=dtype) * (dt_ * save_every)
    q, qd = ys[:, :n_joints], ys[:, n_joints:]
    return Trajectory(t=t, q=q, qd=qd, tau=jax.vmap(tau_fn)(t, q, qd), status=status)


_STATIC = ("model", "dt", "t1", "save_every", "solver", "batched")
_rollout_jit = jax.jit(_rollout, static_argnames=_STATIC)
# Plain Python callables (signals, functions) are hashable: they key the cache themselves.
_rollout_jit_static_inputs = jax.jit(_rollout, static_argnames=(*_STATIC, "inputs"))


def simulate_in_chunks(
    model,
    params,
    q0,
    qd0,
    inputs=None,
    *,
    dt,
    t1,
    save_every=1,
    t0=0.0,
    solver="rk4",
    n_chunks=20,
    progress=None,
):
    """`simulate`, run as up to `n_chunks` equal pieces of one compiled chunk, outside jit.

    Same arguments and result as `simulate`; `progress(fraction)` (if given) is called
    after each chunk with the fraction of simulated time done. Stops at the first
    failed chunk (later samples NaN). The chunk count is the largest divisor of the
    number of saved intervals that is `<= n_chunks`.
    """
    n_steps, n_saves = _step_count(dt, t1, save_every)
    count = next(c for c in range(max(1, min(int(n_chunks), n_saves)), 0, -1) if n_saves % c == 0)
    chunk_steps = n_steps // count
    q0 = jnp.asarray(q0)
    dtype = q0.dtype if jnp.issubdtype(q0.dtype, jnp.floating) else jnp.result_type(float)
    tau_fn = as_input_function(inputs, 2 * model.n_sections, dt, dtype, t0)
    run = jax.jit(
        lambda q, qd, start: simulate(
            model,
            params,
            q,
            qd,
            tau_fn,
            dt=dt,
            t1=chunk_steps * dt,
            save_every=save_every,
            t0=start,
            solver=solver,
        )
    )
    pieces, q, qd = [], q0.astype(dtype), jnp.asarray(qd0, dtype)
    status = Status(jnp.asarray(OK, jnp.int32), jnp.asarray(-1, jnp.int32), jnp.asarray(jnp.nan, dtype))
    for i in range(count):
        piece = run(q, qd, jnp.asarray(t0 + i * chunk_steps * dt, dtype))
        pieces.append(piece)
        if progress is not None:
            progress((i + 1) / count)
        if not bool(piece.ok):
            code, step, time = piece.status
            status = Status(code, step + i * chunk_steps, time)
            break
        q, qd = piece.q[-1], piece.qd[-1]
    # Each chunk starts with the previous chunk's last sample: keep it once.
    fields = {
        name: jnp.concatenate([getattr(p, name)[min(i, 1) :] for i, p in enumerate(pieces)])
        for name in ("t", "q", "qd", "tau")
    }
    missing = n_saves + 1 - fields["t"].shape[0]
    if missing:
        fields["t"] = t0 + jnp.arange(n_saves + 1, dtype=dtype) * (dt * save_every)
        for name in ("q", "qd", "tau"):
            fields[name] = jnp.concatenate(
                [fields[name], jnp.full((missing, fields[name].shape[1]), jnp.nan, dtype)]
            )
    return Trajectory(status=status, **fields)
