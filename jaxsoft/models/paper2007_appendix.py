"""The seed paper's Appendix I, encoded exactly as printed (3 sections, kappa != 0).

These are the paper's own entries of G(q), B(q), E(q) (eqs. 39-54) and its closed-form
energies (11) and (18), kept verbatim so that their disagreement with the exact
gradients is shown, not hidden (MODEL.md, errata E2-E5; `tests/test_paper2007_appendix.py`
asserts which entries disagree). The model itself, `Paper2007`, uses exact gradients.

Every function takes `params` (`Params` with 3 sections; the paper's total mass is
`m = sum(params.mass)`, `g = params.gravity`) and `q = [d1, d2, d3, k1, k2, k3]`, and
returns a scalar: J for the energies, N (or N m^2 for curvature entries) for forces.
They divide by the curvatures, as printed: not defined at kappa = 0, not for simulation.
"""

from __future__ import annotations

import jax.numpy as jnp

PI = jnp.pi


def _unpack(params, q):
    d1, d2, d3, k1, k2, k3 = (q[i] for i in range(6))
    return d1, d2, d3, k1, k2, k3, jnp.sum(params.mass), params.gravity


def _gravity_braces(d1, d2, d3, k1, k2, k3):
    """The curly-brace sum of eq. (11), repeated verbatim in G1-G3's second term."""
    return (
        (1 / k1**2) * (jnp.sin(d1 * k1) - 0.5 * jnp.sin(2 * d1 * k1))
        + (1 / k2**2)
        * (
            jnp.sin((d1 + d2) * k2)
            - 0.5 * jnp.sin(2 * (d1 + d2) * k2)
            - jnp.sin(d1 * k2)
            + 0.5 * jnp.sin(2 * d1 * k2)
        )
        + (1 / k3**2)
        * (
            jnp.sin((d1 + d2 + d3) * k3)
            - 0.5 * jnp.sin(2 * (d1 + d2 + d3) * k3)
            - jnp.sin((d1 + d2) * k3)
            + 0.5 * jnp.sin(2 * (d1 + d2) * k3)
        )
    )


# -- energies -----------------------------------------------------------------------


def gravity_energy_eq11(params, q):
    """P_g, eq. (11) as printed (the exact integral of the slice energy (10))."""
    d1, d2, d3, k1, k2, k3, m, g = _unpack(params, q)
    d = d1 + d2 + d3
    return m * g / d * _gravity_braces(d1, d2, d3, k1, k2, k3)


def bending_energy_eq18(params, q):
    """P_b, eq. (18) as printed, with its `(1/12) pi s^3 kappa^2` terms (erratum E4:
    the integral of (17) has `(1/12) s^3 kappa^2`)."""
    d1, d2, d3, k1, k2, k3, _, _ = _unpack(params, q)
    kb1, kb2, kb3 = params.kb[0], params.kb[1], params.kb[2]

    def bracket(s, k):
        return PI**2 * s - 0.5 * PI * s**2 * k + (1 / 12) * PI * s**3 * k**2

    return (
        0.5 * kb1 * bracket(d1, k1)
        + 0.5 * kb2 * (bracket(d1 + d2, k2) - bracket(d1, k2))
        + 0.5 * kb3 * (bracket(d1 + d2 + d3, k3) - bracket(d1 + d2, k3))
    )


# -- gravitational terms, eqs. (39)-(44) ----------------------------------------------


def G1(params, q):
    """G_1, eq. (39) as printed."""
    d1, d2, d3, k1, k2, k3, m, g = _unpack(params, q)
    d = d1 + d2 + d3
    first = (
        (1 / k1) * (jnp.cos(d1 * k1) - jnp.cos(2 * d1 * k1))
        + (1 / k2)
        * (jnp.cos((d1 + d2) * k2) - jnp.cos(2 * (d1 + d2) * k2) - jnp.cos(d1 * k2) + jnp.cos(2 * d1 * k2))
        + (1 / k3)
        * (
            jnp.cos((d1 + d2 + d3) * k3)
            - jnp.cos(2 * (d1 + d2 + d3) * k3)
            - jnp.cos((d1 + d2) * k3)
            + jnp.cos(2 * (d1 + d2) * k3)
        )
    )
    return m * g / d * first - m * g / d**2 * _gravity_braces(d1, d2, d3, k1, k2, k3)


def G2(params, q):
    """G_2, eq. (40), read as MODEL.md's erratum E2 says: the printed brackets do not
    close (a `]` after `-cos(2(d1+d2)k2)` and a `}` before `-mg/d^2` are missing); they
    are closed here, which is the only reading that parses."""
    d1, d2, d3, k1, k2, k3, m, g = _unpack(params, q)
    d = d1 + d2 + d3
    first = (1 / k2) * (jnp.cos((d1 + d2) * k2) - jnp.cos(2 * (d1 + d2) * k2)) + (1 / k3) * (
        jnp.cos((d1 + d2 + d3) * k3)
        - jnp.cos(2 * (d1 + d2 + d3) * k3)
        - jnp.cos((d1 + d2) * k3)
        + jnp.cos(2 * (d1 + d2) * k3)
    )
    return m * g / d * first - m * g / d**2 * _gravity_braces(d1, d2, d3, k1, k2, k3)


def G3(params, q):
    """G_3, eq. (41) as printed."""
    d1, d2, d3, k1, k2, k3, m, g = _unpack(params, q)
    d = d1 + d2 + d3
    first = (1 / k3) * (jnp.cos((d1 + d2 + d3) * k3) - jnp.cos(2 * (d1 + d2 + d3) * k3))
    return m * g / d * first - m * g / d**2 * _gravity_braces(d1, d2, d3, k1, k2, k3)


def G4(params, q):
    """G_4, eq. (42) as printed: its second term lacks the factor 1/d and has
    `sin(2 d1 k1)` for `cos(2 d1 k1)` (erratum E3)."""
    d1, d2, d3, k1, _, _, m, g = _unpack(params, q)
    d = d1 + d2 + d3
    return -(2 * m * g / (d * k1**3)) * (jnp.sin(d1 * k1) - 0.5 * jnp.sin(2 * d1 * k1)) + (
        m * g * d1 / k1**2
    ) * (jnp.cos(d1 * k1) - jnp.sin(2 * d1 * k1))


def G5(params, q):
    """G_5, eq. (43) as printed."""
    d1, d2, d3, _, k2, _, m, g = _unpack(params, q)
    d = d1 + d2 + d3
    return -(2 * m * g / (d * k2**3)) * (
        jnp.sin((d1 + d2) * k2)
        - 0.5 * jnp.sin(2 * (d1 + d2) * k2)
        - jnp.sin(d1 * k2)
        + 0.5 * jnp.sin(2 * d1 * k2)
    ) + (m * g / (d * k2**2)) * (
        (d1 + d2) * (jnp.cos((d1 + d2) * k2) - jnp.cos(2 * (d1 + d2) * k2))
        - d1 * (jnp.cos(d1 * k2) - jnp.cos(2 * d1 * k2))
    )


def G6(params, q):
    """G_6, eq. (44) as printed."""
    d1, d2, d3, _, _, k3, m, g = _unpack(params, q)
    d = d1 + d2 + d3
    return -(2 * m * g / (d * k3**3)) * (
        jnp.sin((d1 + d2 + d3) * k3)
        - 0.5 * jnp.sin(2 * (d1 + d2 + d3) * k3)
        - jnp.sin((d1 + d2) * k3)
        + 0.5 * jnp.sin(2 * (d1 + d2) * k3)
    ) + (m * g / (d * k3**2)) * (
        (d1 + d2 + d3) * (jnp.cos((d1 + d2 + d3) * k3) - jnp.cos(2 * (d1 + d2 + d3) * k3))
        - (d1 + d2) * (jnp.cos((d1 + d2) * k3) - jnp.cos(2 * (d1 + d2) * k3))
    )


# -- bending terms, eqs. (45)-(50) ----------------------------------------------------


def B1(params, q):
    """B_1, eq. (45) as printed."""
    d1, d2, d3, k1, k2, k3, _, _ = _unpack(params, q)
    kb1, kb2, kb3 = params.kb[0], params.kb[1], params.kb[2]
    return (
        0.5 * kb1 * (PI - 0.5 * d1 * k1) ** 2
        + 0.5 * kb2 * ((PI - 0.5 * (d1 + d2) * k2) ** 2 - (PI - 0.5 * d1 * k2) ** 2)
        + 0.5 * kb3 * ((PI - 0.5 * (d1 + d2 + d3) * k3) ** 2 - (PI - 0.5 * (d1 + d2) * k3) ** 2)
    )


def B2(params, q):
    """B_2, eq. (46) as printed."""
    d1, d2, d3, _, k2, k3, _, _ = _unpack(params, q)
    kb2, kb3 = params.kb[1], params.kb[2]
    return 0.5 * kb2 * (PI - 0.5 * (d1 + d2) * k2) ** 2 + 0.5 * kb3 * (
        (PI - 0.5 * (d1 + d2 + d3) * k3) ** 2 - (PI - 0.5 * (d1 + d2) * k3) ** 2
    )


def B3(params, q):
    """B_3, eq. (47) as printed."""
    d1, d2, d3, _, _, k3, _, _ = _unpack(params, q)
    return 0.5 * params.kb[2] * (PI - 0.5 * (d1 + d2 + d3) * k3) ** 2


def B4(params, q):
    """B_4, eq. (48) as printed: `(1/6) pi d1^3 k1` should be `(1/6) d1^3 k1` (erratum E5)."""
    d1, _, _, k1, _, _, _, _ = _unpack(params, q)
    return 0.5 * params.kb[0] * (-0.5 * PI * d1**2 + (1 / 6) * PI * d1**3 * k1)


def B5(params, q):
    """B_5, eq. (49) as printed (erratum E5: the spurious pi in the cubic terms)."""
    d1, d2, _, _, k2, _, _, _ = _unpack(params, q)
    return (
        0.5
        * params.kb[1]
        * (
            (-0.5 * PI * (d1 + d2) ** 2 + (1 / 6) * PI * (d1 + d2) ** 3 * k2)
            - (-0.5 * PI * d1**2 + (1 / 6) * PI * d1**3 * k2)
        )
    )


def B6(params, q):
    """B_6, eq. (50) as printed (erratum E5: the spurious pi in the cubic terms)."""
    d1, d2, d3, _, _, k3, _, _ = _unpack(params, q)
    return (
        0.5
        * params.kb[2]
        * (
            (-0.5 * PI * (d1 + d2 + d3) ** 2 + (1 / 6) * PI * (d1 + d2 + d3) ** 3 * k3)
            - (-0.5 * PI * (d1 + d2) ** 2 + (1 / 6) * PI * (d1 + d2) ** 3 * k3)
        )
    )


# -- extension terms, eqs. (51)-(54) --------------------------------------------------


def E1(params, q):
    """E_1, eq. (51) as printed."""
    return params.ke[0] * (q[0] - params.rest_length[0])


def E2(params, q):
    """E_2, eq. (52) as printed."""
    return params.ke[1] * (q[1] - params.rest_length[1])


def E3(params, q):
    """E_3, eq. (53) as printed."""
    return params.ke[2] * (q[2] - params.rest_length[2])


def E4(params, q):
    """E_4 = 0, eq. (54)."""
    return jnp.zeros_like(q[3])


def E5(params, q):
    """E_5 = 0, eq. (54)."""
    return jnp.zeros_like(q[4])


def E6(params, q):
    """E_6 = 0, eq. (54)."""
    return jnp.zeros_like(q[5])


G_ENTRIES = (G1, G2, G3, G4, G5, G6)
B_ENTRIES = (B1, B2, B3, B4, B5, B6)
E_ENTRIES = (E1, E2, E3, E4, E5, E6)


def printed_forces(params, q):
    """`(G, B, E)` as Appendix I prints them, each shape `(6,)`."""
    return tuple(jnp.stack([f(params, q) for f in entries]) for entries in (G_ENTRIES, B_ENTRIES, E_ENTRIES))
