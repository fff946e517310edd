"""Output error: the model rolled out through a log's inputs and compared with its `q`.

A segment (or a whole log, for open-loop predictions) starts from its initial state
`y0 = [q, qd]` and is rolled out by the engine (`jaxsoft.integrate.rollout`) over its
sample intervals, each split into `n_sub` RK4 sub-steps (a runtime count: a stiffer
estimate needs no new compile), with the inputs linear between samples
(`jaxsoft.inputs.SampledInputs`). A failed rollout gives infinite residuals.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.identify.segments import make_segments
from jaxsoft.inputs import SampledInputs
from jaxsoft.integrate import OK, Status, rollout
from jaxsoft.models.analysis import natural_frequencies_and_rate

# RK4 is stable for |lambda h| below 2.61 in every direction of the left half plane (the
# narrowest, near 123 degrees from the positive real axis; 2.785 on the negative real axis,
# 2.83 on the imaginary one): 2 leaves a margin of 30 % for states the probes miss.
STABLE_RATE_H = 2.0
# With Kelvin-Voigt loss times, the modes above the Nyquist rate are integrated to
# `omega h <= ALIASED_OMEGA_FACTOR omega_dt` (see `substeps_at`).
ALIASED_OMEGA_FACTOR = 2.0
# No fit asks for more RK4 sub-steps per sample than this: beyond it, a clear error.
MAX_SUBSTEPS = 2000
# Open loops run in pieces of this many sample intervals: one compiled program for any length.
OPEN_LOOP_CHUNK = 100


def simulated_joints(model, params, y0, tau, dt, n_sub, batched=True, scan_stages=True):
    """Joint vectors `(L, 2N)` rolled out from `y0` `(4N,)` through the inputs `tau`
    `(L, 2N)` sampled every `dt` s, with `n_sub` sub-steps per sample interval; NaN from a
    failed step on. `batched`: the layout for `jax.vmap` (over segments and Jacobian
    columns); `scan_stages`: forward-only rollouts compile faster (see `rk4_step`).

    **Returns:** `(q, status)`."""
    ys, status = rollout(
        model, params, y0, SampledInputs(tau, dt), dt=dt, n_saves=tau.shape[0] - 1, n_sub=n_sub,
        batched=batched, scan_stages=scan_stages,
    )  # fmt: skip
    return ys[:, : 2 * model.n_sections], status


def weighted_residuals(model, params, y0, tau, q, weight, dt, n_sub, scan_stages=True, batched=True):
    """`(simulated - measured) * weight` of one segment, flattened `(L 2N,)`; all inf if
    the rollout failed (non-finite, diverged, or a length <= 0)."""
    sim, status = simulated_joints(model, params, y0, tau, dt, n_sub, batched, scan_stages)
    r = ((sim - q) * weight[None, :]).reshape(-1)
    return jnp.where(status.code == OK, r, jnp.inf)


def substeps(model, params, logs, omega_dt=0.5, n_probe=8):
    """RK4 sub-steps per sample interval of `logs`: `substeps_at` a few of their states.
    Returns `(n_sub, omega_max)`; raises `ValueError` above `MAX_SUBSTEPS`."""
    probes = [log.q[k] for log in logs for k in np.linspace(0, log.t.shape[0] - 1, n_probe).astype(int)]
    return substeps_at(model, params, probes, logs[0].dt, omega_dt)


def substeps_at(model, params, states, dt, omega_dt=0.5):
    """RK4 sub-steps per sample interval of `dt` s: `omega h <= omega_dt` for each natural
    frequency `omega` that samples every `dt` s resolve (up to the Nyquist rate `pi / dt`:
    a faster mode shows in them only aliased, so integrating it accurately fits nothing;
    the stiff axial modes of a soft arm are such); with Kelvin-Voigt loss times (they act
    most on the fastest modes, and are fitted through them), the faster modes too, to
    `omega h <= ALIASED_OMEGA_FACTOR omega_dt`; and for every mode stability,
    `rate_max h <= STABLE_RATE_H`. The frequencies and `rate_max` come from
    `jaxsoft.models.analysis.natural_frequencies_and_rate` at the joint vectors `states`
    (each `(2N,)`). Returns `(n_sub, omega_max)`, `omega_max` the fastest mode resolved or
    not; raises `ValueError` above `MAX_SUBSTEPS`.

    The looser bound on the aliased modes, measured on the Cosserat logs (rayleigh+material
    fits of chirp and decay, open loops of chirp, decay and steps, 2026-12-21): the open
    loop at `omega h <= 1` differs from one with 52 sub-steps by at most 0.003 noise stds
    (0.0002 at 0.5); the fits give kb within 0.02 % and chi^2/dof within 0.2 % of those at
    0.5, in 71-83 s instead of 104-106 s (7 and 10 sub-steps instead of 13)."""
    probes = [_probe(model, params, jnp.asarray(q)) for q in states]
    omegas, rates = (np.asarray(x) for x in zip(*probes))
    # Checked first: a NaN mode (a singular mass matrix) must not drop out of the comparisons.
    if not (np.all(np.isfinite(omegas)) and np.all(np.isfinite(rates))):
        raise ValueError("the model's fastest mode is not finite at the logged states: check the parameters")
    omega, rate = float(np.max(omegas)), float(np.max(rates))
    seen = omegas <= np.pi / dt
    resolved = float(np.max(omegas, initial=0.0, where=seen))
    kelvin_voigt = np.any(np.asarray(params.loss_time) > 0)
    aliased = float(np.max(omegas, initial=0.0, where=~seen)) if kelvin_voigt else 0.0
    n_sub = max(
        1, math.ceil(resolved * dt / omega_dt), math.ceil(aliased * dt / (ALIASED_OMEGA_FACTOR * omega_dt)),
        math.ceil(rate * dt / STABLE_RATE_H),
    )  # fmt: skip
    if n_sub > MAX_SUBSTEPS:
        raise ValueError(
            f"the arm's stiffest mode ({omega:.3g} rad/s, damped rate {rate:.3g} 1/s at the current "
            f"parameters) needs {n_sub} RK4 sub-steps per sample of {dt:g} s, above the cap of "
            f"{MAX_SUBSTEPS}: check the log's units (lengths in m, curvatures in 1/m, forces in N and "
            "N m) and the masses, give bounds or init on ke and damping, or fix ke"
        )
    return n_sub, omega


_probe = jax.jit(natural_frequencies_and_rate, static_argnums=0)  # one compile per model and dtype


def open_loop_arguments(log, n_sub, window_s=0.05):
    """`(y0, tau, dt, n_sub)` of `open_loop` for a whole log."""
    seg = make_segments([log], log.t.shape[0], [np.ones(log.q.shape[1])], window_s)
    return seg.y0[0], seg.tau[0], seg.dt, np.int32(n_sub)


def open_loop(model, params, y0, tau, dt, n_sub):
    """`simulated_joints` of one state `y0` `(4N,)` through a whole log's inputs `tau`
    `(T, 2N)` (array layout), outside jit: run as pieces of `OPEN_LOOP_CHUNK` sample
    intervals of one compiled program (`open_loop_chunk`), so that logs of every length
    share it. The same rollout as in one piece, to the rounding of the input times.

    **Returns:** `(q (T, 2N), Status)`, numpy; after a failure, q is NaN and the status is
    the first failure's."""
    y, pieces, statuses = jnp.asarray(y0), [], []
    for arguments in open_loop_pieces(tau, dt, n_sub):
        q, y, status = open_loop_chunk(model, params, y, *arguments)
        pieces.append(q)
        statuses.append(status)
    n_joints = 2 * model.n_sections
    q = np.concatenate([np.asarray(y0)[None, :n_joints]] + [np.asarray(piece) for piece in pieces])
    statuses = [Status(*(np.asarray(x) for x in status)) for status in statuses]
    failed = [status for status in statuses if int(status.code) != OK]
    return q[: np.shape(tau)[0]], failed[0] if failed else statuses[0]


def open_loop_pieces(tau, dt, n_sub):
    """The arguments `(tau_piece (C + 1, 2N), dt, n_sub, step0)` after the state of each
    `open_loop_chunk` call through `tau` `(T, 2N)` (padded with its last row to whole
    pieces), `C = OPEN_LOOP_CHUNK`; numpy, typed as the compiled program expects."""
    tau = np.asarray(tau)
    count = max(1, -(-(tau.shape[0] - 1) // OPEN_LOOP_CHUNK))
    padded = np.concatenate([tau, np.repeat(tau[-1:], count * OPEN_LOOP_CHUNK + 1 - tau.shape[0], axis=0)])
    dt, n_sub = np.asarray(dt, tau.dtype), np.int32(n_sub)
    starts = range(0, count * OPEN_LOOP_CHUNK, OPEN_LOOP_CHUNK)
    return [(padded[k : k + OPEN_LOOP_CHUNK + 1], dt, n_sub, np.int32(k)) for k in starts]


@functools.partial(jax.jit, static_argnums=0)
def open_loop_chunk(model, params, y0, tau, dt, n_sub, step0):
    """One piece of `open_loop`: from `y0` `(4N,)` at sample `step0` (its time `step0 dt`,
    the status counted from there) through `tau` `(C + 1, 2N)`. **Returns:** `(q (C, 2N)`
    at the samples after `y0`, the last state `(4N,)`, `Status)`."""
    start = step0.astype(tau.dtype) * dt
    ys, status = rollout(
        model, params, y0, SampledInputs(tau, dt, start), dt=dt, n_saves=tau.shape[0] - 1, n_sub=n_sub,
        step0=step0, scan_stages=True,
    )  # fmt: skip
    return ys[1:, : 2 * model.n_sections], ys[-1], status
