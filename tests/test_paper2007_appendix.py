"""The paper's printed Appendix I against the exact gradients of its energies.

Protects the errata table of MODEL.md: exactly G4 (E3) and B4-B6 (E5) of the printed
entries disagree with `Paper2007().potential_forces`; every other entry (G2 read with
its brackets closed, E2) agrees to 1e-10. The printed bending energy (18) (E4) is not
the integral of (17), while the printed gravity (11) is the integral of (10).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from symbolic_reference import reference

import jaxsoft
from jaxsoft.models import paper2007_appendix as appendix

NAMES = [f"{group}{i}" for group in "GBE" for i in range(1, 7)]
ERRATA = {"G4", "B4", "B5", "B6"}  # MODEL.md: E3 (G4) and E5 (B4-B6)


def states(count=5, seed=0):
    """Random 3-section states with curvatures away from 0 (the printed forms divide by it)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        kappa = rng.uniform(0.3, 3.5, 3) * rng.choice([-1.0, 1.0], 3)
        out.append(jnp.asarray(np.concatenate([rng.uniform(0.2, 0.6, 3), kappa])))
    params = jaxsoft.Params(
        mass=rng.uniform(0.2, 1.0, 3),
        kb=rng.uniform(1e-3, 0.1, 3),
        ke=rng.uniform(1.0, 20.0, 3),
        rest_length=rng.uniform(0.2, 0.5, 3),
    )
    return out, params


def relative_errors(printed, exact):
    """Per entry `|printed - exact| / |exact|` (absolute where the exact entry is 0, E4-E6)."""
    scale = np.where(exact == 0.0, 1.0, np.abs(exact))
    return np.abs(printed - exact) / scale


@pytest.fixture(scope="module")
def both():
    model = jaxsoft.Paper2007()
    printed = jax.jit(lambda p, q: jnp.concatenate(appendix.printed_forces(p, q)))
    exact = jax.jit(lambda p, q: jnp.concatenate(model.potential_forces(p, q)))
    return printed, exact


def test_exactly_the_errata_entries_disagree(both):
    printed, exact = both
    qs, params = states()
    for q in qs:
        err = relative_errors(np.asarray(printed(params, q)), np.asarray(exact(params, q)))
        agree = {name for name, e in zip(NAMES, err) if e <= 1e-10}
        disagree = {name for name, e in zip(NAMES, err) if e > 1e-3}
        assert agree | disagree == set(NAMES), f"ambiguous entries at {q}: {dict(zip(NAMES, err))}"
        assert disagree == ERRATA, f"at {q}: printed entries that disagree: {sorted(disagree)}"


def test_errata_corrections_agree(both):
    """MODEL.md's corrected G4 (factor 1/d and cos) and B4-B6 (no pi) are exact."""
    _, exact = both
    qs, params = states(count=3, seed=1)
    m, g = float(np.sum(params.mass)), float(params.gravity)
    kb = np.asarray(params.kb)
    for q in qs:
        d1, d2, d3, k1, k2, k3 = np.asarray(q)
        d = d1 + d2 + d3
        G4 = -(2 * m * g / (d * k1**3)) * (np.sin(d1 * k1) - 0.5 * np.sin(2 * d1 * k1)) + (
            m * g * d1 / (d * k1**2)
        ) * (np.cos(d1 * k1) - np.cos(2 * d1 * k1))

        def cubic(s, k):
            return -0.5 * np.pi * s**2 + s**3 * k / 6

        B456 = [
            0.5 * kb[0] * cubic(d1, k1),
            0.5 * kb[1] * (cubic(d1 + d2, k2) - cubic(d1, k2)),
            0.5 * kb[2] * (cubic(d, k3) - cubic(d1 + d2, k3)),
        ]
        e = np.asarray(exact(params, q))
        np.testing.assert_allclose([G4, *B456], [e[3], e[9], e[10], e[11]], rtol=1e-10)


def test_printed_energies():
    """(11) is P_g of `Paper2007` and the sympy integral of (10); (18) is not the integral
    of (17) (E4), but its kappa-gradient is the printed B4-B6, while the printed B1-B3
    are the d-gradient of the true integral, not of (18): no single function has the
    printed B as its gradient."""
    model, ref = jaxsoft.Paper2007(), reference("paper2007", 3)
    qs, params = states(count=3, seed=2)
    for q in qs:
        terms = model.energy_terms(params, q)
        sym_gravity, sym_bending, _ = ref.energies(np.asarray(q), params)
        np.testing.assert_allclose(appendix.gravity_energy_eq11(params, q), terms.gravity, rtol=1e-12)
        np.testing.assert_allclose(appendix.gravity_energy_eq11(params, q), sym_gravity, rtol=1e-12)
        eq18 = float(appendix.bending_energy_eq18(params, q))
        np.testing.assert_allclose(terms.bending, sym_bending, rtol=1e-12)
        assert abs(eq18 - sym_bending) > 1e-3 * abs(sym_bending), f"(18) matches the integral of (17) at {q}"
        grad18 = np.asarray(jax.grad(appendix.bending_energy_eq18, argnums=1)(params, q))
        B = np.asarray(appendix.printed_forces(params, q)[1])
        np.testing.assert_allclose(B[3:], grad18[3:], rtol=1e-12)
        assert np.all(np.abs(B[:3] - grad18[:3]) > 1e-3 * np.abs(B[:3])), "B1-B3 fit (18)"
