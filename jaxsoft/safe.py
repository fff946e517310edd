"""Curvature functions that stay exact, with all derivatives, at zero.

Every backbone formula divides by the curvature somewhere; these three functions
carry the removable singularities (MODEL.md section 1). Below |u| = 1 each is a
truncated Maclaurin series (10 terms: exact to float64 rounding, and its derivatives
are those of a polynomial); above, the closed form, evaluated at a safe argument so
that the discarded branch never produces NaN gradients (the "double where").
"""

import math

import jax.numpy as jnp

_N_TERMS = 10


def _series(u2, offset):
    """sum_n (-1)^n u^(2n) / (2n + offset)!, by Horner in u^2."""
    acc = 0.0
    for n in reversed(range(_N_TERMS)):
        acc = (-1) ** n / math.factorial(2 * n + offset) + u2 * acc
    return acc


def _safe(u, exact, offset):
    small = jnp.abs(u) < 1.0
    u_safe = jnp.where(small, 1.0, u)
    return jnp.where(small, _series(u * u, offset), exact(u_safe))


def sinc(u):
    """sin(u) / u, 1 at u = 0."""
    return _safe(u, lambda v: jnp.sin(v) / v, 1)


def versinc(u):
    """(1 - cos u) / u^2, 1/2 at u = 0 (MODEL.md's f)."""
    return _safe(u, lambda v: (1.0 - jnp.cos(v)) / (v * v), 2)


def sinc3(u):
    """(u - sin u) / u^3, 1/6 at u = 0 (MODEL.md's h)."""
    return _safe(u, lambda v: (v - jnp.sin(v)) / (v * v * v), 3)
