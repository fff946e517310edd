"""Constant-curvature arc functions, exact with all derivatives at zero curvature.

An arc of curvature kappa and length l, started at the origin along +x, ends at
`g(kappa, l) = l c(kappa l)` (complex notation, x + i z) with

    c(u) = (exp(iu) - 1) / (iu) = sinc(u) + i u versinc(u).

`arc_functions(u)` returns `cos u`, `sin u` and the real and imaginary parts of
c, c' and c'' in one pass: below |u| = 1 from the Maclaurin series (exact to rounding; polynomials, so autodiff through them is exact too), above from the
closed forms in `r = 1/u` (the series length follows the dtype):

    c   = -i (E - 1) r
    c'  = E r + i (E - 1) r^2
    c'' = i E r - 2 E r^2 - 2 i (E - 1) r^3,      E = exp(iu).

All transcendental work (one sine, one cosine, one reciprocal per point) happens
here, which keeps the XLA graph of the dynamics small.
"""

import math
from typing import NamedTuple

import jax.numpy as jnp

# Terms of c's series (iu)^n / (n+1)!, n < order, that reach rounding for |u| < 1.
_ORDER = {8: 18, 4: 11, 2: 8}  # by itemsize: float64, float32, float16/bfloat16


class ArcFunctions(NamedTuple):
    cos: object
    sin: object
    c_re: object
    c_im: object
    dc_re: object
    dc_im: object
    ddc_re: object
    ddc_im: object


def _series_coefficients(derivative, order):
    """Real coefficients (by power of u) of the real and imaginary parts of c^(derivative)."""
    re, im = {}, {}
    for n in range(derivative, order + derivative):
        coefficient = math.perm(n, derivative) / math.factorial(n + 1)
        power = n - derivative
        quarter = n % 4  # i^n = 1, i, -1, -i
        if quarter in (0, 2):
            re[power] = coefficient * (1 if quarter == 0 else -1)
        else:
            im[power] = coefficient * (1 if quarter == 1 else -1)
    return re, im


def _horner(coefficients, u, u2):
    """sum_p a_p u^p for powers of one parity, evaluated in u^2."""
    powers = sorted(coefficients)
    odd = powers[0] % 2
    acc = 0.0
    for p in reversed(powers):
        acc = coefficients[p] + u2 * acc
    return u * acc if odd else acc


_SERIES = {size: [_series_coefficients(k, order) for k in range(3)] for size, order in _ORDER.items()}


def _arc_values(u, store=lambda x: x):
    """cos, sin and the six parts of c, c', c'' at `u`; `store` wraps cos and sin."""
    small = jnp.abs(u) < 1.0
    cos, sin = store(jnp.cos(u)), store(jnp.sin(u))
    r = 1.0 / jnp.where(small, 1.0, u)
    r2 = r * r
    r3 = r2 * r
    cm1 = cos - 1.0
    exact = (
        sin * r,
        -cm1 * r,
        cos * r - sin * r2,
        sin * r + cm1 * r2,
        -sin * r - 2.0 * cos * r2 + 2.0 * sin * r3,
        cos * r - 2.0 * sin * r2 - 2.0 * cm1 * r3,
    )
    u2 = u * u
    coefficients = _SERIES[jnp.dtype(u.dtype).itemsize]
    series = [_horner(part, u, u2) for derivative in coefficients for part in derivative]
    return cos, sin, [jnp.where(small, s, e) for s, e in zip(series, exact)]


def arc_functions(u):
    """`cos u`, `sin u`, and c, c', c'' (real, imaginary parts) at `u`, any shape."""
    cos, sin, values = _arc_values(u)
    # Dividing by a runtime 1 (u * 0 is not folded for floats) makes XLA store these
    # values once: otherwise it re-evaluates both branches inside every consumer.
    values = jnp.stack(values) / (u * 0.0 + 1.0)[None]
    return ArcFunctions(cos, sin, *values)


def stored(values, like):
    """`values` divided by a runtime 1 shaped like `like`: XLA then computes each once and
    stores it, instead of re-evaluating it inside every consumer (see `arc_functions`)."""
    one = like * 0.0 + 1.0
    return [v / one for v in values]


def arc_function_parts(u):
    """`arc_functions` as separate arrays of `u`'s shape (no stacking): for scalar programs."""
    cos, sin, values = _arc_values(u, store=lambda x: stored([x], u)[0])
    return ArcFunctions(cos, sin, *stored(values, u))
