"""Modal analysis of the arm linearised at a state: natural frequencies and decay rates,
which set stable RK4 steps (`jaxsoft.identify` sub-steps, `jaxsoft simulate`'s hints)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def stiffness_matrix(model, params, q):
    """Hessian of the potential energy at `q`, shape `(2N, 2N)` (forward over forward mode,
    which compiles faster than `jax.hessian`'s forward over reverse)."""
    return jax.jacfwd(jax.jacfwd(lambda q_: model.potential_energy(params, q_)))(q)


def fastest_mode(model, params, q):
    """Largest natural angular frequency (rad/s) of the arm linearised at `q`
    (from `M^{-1} K`, damping ignored)."""
    return _natural_frequencies(
        jnp.linalg.solve(model.mass_matrix(params, q), stiffness_matrix(model, params, q))
    )[-1]


def _natural_frequencies(MK):
    return jnp.sort(jnp.sqrt(jnp.abs(jnp.linalg.eigvals(MK))))


def natural_frequencies_and_rate(model, params, q):
    """`(omegas, rate)` at `q`: the natural angular frequencies (rad/s, `(2N,)`, ascending;
    `M^{-1} K`, damping ignored), and the largest |eigenvalue| (1/s) of the dynamics
    linearised at rest there with damping, `x' = [[0, I], [-M^-1 K, -M^-1 D]] x`. Without
    damping `rate` is the fastest frequency; a heavily damped light joint makes it larger,
    and RK4 is stable for every `rate dt` below 2.61 (the narrowest direction of its stability
    region; 2.785 on the negative real axis), beyond it only in some directions."""
    n = q.shape[0]
    M = model.mass_matrix(params, q)
    K = stiffness_matrix(model, params, q)
    D = model.damping_matrix(params, q, M).astype(q.dtype)
    MK, MD = jnp.split(jnp.linalg.solve(M, jnp.concatenate([K, D], axis=1)), 2, axis=1)
    A = jnp.block([[jnp.zeros((n, n), q.dtype), jnp.eye(n, dtype=q.dtype)], [-MK, -MD]])
    return _natural_frequencies(MK), jnp.max(jnp.abs(jnp.linalg.eigvals(A)))


def fastest_mode_and_rate(model, params, q):
    """`(omega, rate)` at `q`: `fastest_mode` and the rate of `natural_frequencies_and_rate`."""
    omegas, rate = natural_frequencies_and_rate(model, params, q)
    return omegas[-1], rate
