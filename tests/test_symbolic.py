"""Both models against the independent sympy derivation in `symbolic_reference.py`.

Protects: the energies, their gradients (G, B, E), the mass matrix and the backbone of
`PCC` and `Paper2007` (float64, relative error <= 1e-10 at random states, including
negative and large curvatures), M symmetric positive definite, and exactness at and
near zero curvature (kappa = 0 and 1e-9, with first and second derivatives; the
smoothness of d qdd / dq through kappa = 0 is in `test_models.py`).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from random_arms import random_params
from symbolic_reference import reference

import jaxsoft

RTOL = 1e-10
MODELS = {"pcc": jaxsoft.PCC, "paper2007": jaxsoft.Paper2007}
# Large curvatures for PCC (|kappa d| up to ~5); Paper2007 uses the global arc length
# (sigma kappa up to ~1.5 kappa), so keep its curvatures moderate.
KAPPA_RANGE = {"pcc": 9.0, "paper2007": 3.5}
CASES = [("pcc", 1), ("pcc", 3), ("paper2007", 2), ("paper2007", 3)]


def assert_close(actual, expected, rtol=RTOL, what="", floor=0.0):
    """Entry-wise relative error <= rtol, with a floor of 1e-6 of the largest entry (so
    entries that are exactly zero, e.g. E's curvature part, are compared absolutely),
    or `floor` where that is larger (a vector that is zero as a whole)."""
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    assert actual.shape == expected.shape, what
    assert np.all(np.isfinite(actual)), f"{what}: non-finite {actual}"
    scale = np.maximum(np.abs(expected), max(1e-6 * np.max(np.abs(expected), initial=0.0), floor))
    err = np.max(np.abs(actual - expected) / scale)
    assert err <= rtol, f"{what}: relative error {err:.3g} > {rtol:g}\nactual   {actual}\nexpected {expected}"


def random_states(kind, n, count, seed):
    """`count` states: lengths 0.15..0.6 m, curvatures of both signs, one of them large."""
    rng = np.random.default_rng(seed)
    k = KAPPA_RANGE[kind]
    states = []
    for j in range(count):
        d = rng.uniform(0.15, 0.6, n)
        kappa = rng.uniform(-k, k, n)
        if j == 0:
            kappa[-1] = -k  # the largest negative curvature
        states.append(np.concatenate([d, kappa]))
    return states, random_params(rng, n)


@pytest.fixture(scope="module")
def compiled():
    """One jitted function per (model, N): `(energies (3,), forces (3, 2N), M, Hessian or None)`."""
    out = {}
    for kind, n in CASES:
        model = MODELS[kind](n_sections=n)

        def everything(p, q, m=model):
            # The Hessian (slow to compile) only where N = 3.
            hessian = jax.hessian(m.potential_energy, argnums=1)(p, q) if m.n_sections == 3 else None
            return (
                jnp.stack(m.energy_terms(p, q)),
                jnp.stack(m.potential_forces(p, q)),
                m.mass_matrix(p, q),
                hessian,
            )

        out[kind, n] = jax.jit(everything)
    return out


def check_against_sympy(fn, ref, q, params, what):
    energies, forces, M, hessian = fn(params, jnp.asarray(q))
    assert_close(energies, ref.energies(q, params), what=f"{what}: energies (gravity, bending, extension)")
    expected = ref.forces(q, params)
    for name, a, e in zip("GBE", forces, expected):
        # B of a straight PCC arm is zero as a whole: compare it on the scale of all forces.
        assert_close(a, e, what=f"{what}: {name}", floor=1e-9 * np.max(np.abs(expected)))
    assert_close(M, ref.mass_matrix(q, params), what=f"{what}: M")
    if hessian is not None:
        assert_close(hessian, ref.hessian(q, params), what=f"{what}: Hessian of the potential")


@pytest.mark.parametrize("kind,n", CASES)
def test_energies_forces_mass_matrix_match_sympy(compiled, kind, n):
    states, params = random_states(kind, n, count=3, seed=n)
    for q in states:
        check_against_sympy(compiled[kind, n], reference(kind, n), q, params, f"{kind} N={n} at {q}")


def test_reference_quadrature_converged():
    """The reference's 20-node label quadrature agrees with 40 nodes (guards the reference)."""
    ref = reference("pcc", 2)
    states, params = random_states("pcc", 2, count=1, seed=5)
    q = states[0]
    np.testing.assert_allclose(ref.mass_matrix(q, params), ref.mass_matrix(q, params, nodes=40), rtol=1e-14)


@pytest.mark.parametrize("kind", list(MODELS))
def test_mass_matrix_symmetric_positive_definite(compiled, kind):
    evaluate = compiled[kind, 3]
    _, params = random_states(kind, 3, count=1, seed=0)
    k = KAPPA_RANGE[kind]

    @settings(max_examples=40, deadline=None)
    @given(
        st.lists(st.floats(0.05, 1.0), min_size=3, max_size=3),
        st.lists(st.floats(-k, k), min_size=3, max_size=3),
    )
    def check(d, kappa):
        M = np.asarray(evaluate(params, jnp.asarray(d + kappa, float))[2])
        assert np.all(np.isfinite(M))
        np.testing.assert_allclose(M, M.T, rtol=1e-14, atol=1e-14 * np.max(np.abs(M)))
        np.linalg.cholesky(M)  # raises LinAlgError unless positive definite
        assert np.min(np.linalg.eigvalsh(M)) > 1e-10 * np.max(np.abs(M))

    check()


# -- zero and tiny curvature ------------------------------------------------------

ZERO_STATES = {
    "all zero": [0.35, 0.30, 0.40, 0.0, 0.0, 0.0],
    "mixed zero": [0.35, 0.30, 0.40, 0.0, 1.3, 0.0],
    "all 1e-9": [0.35, 0.30, 0.40, 1e-9, -1e-9, 1e-9],
    "mixed 1e-9": [0.35, 0.30, 0.40, -1e-9, 0.0, 2.0],
}


@pytest.mark.parametrize("state", list(ZERO_STATES))
@pytest.mark.parametrize("kind", list(MODELS))
def test_zero_curvature_matches_sympy_limit(compiled, kind, state):
    """Energies, forces, M and the potential's Hessian at kappa = 0 (and 1e-9) equal the
    sympy closed forms' limit (evaluated at 160 digits)."""
    q = np.asarray(ZERO_STATES[state])
    _, params = random_states(kind, 3, count=1, seed=3)
    check_against_sympy(compiled[kind, 3], reference(kind, 3), q, params, f"{kind} {state}")


@pytest.mark.parametrize("kind,n", [("pcc", 2), ("paper2007", 3)])
def test_mass_matrix_gradient_at_zero_matches_sympy_limit(kind, n):
    """dM/dq (which drives the Coriolis terms) at kappa = 0 and 1e-9 against sympy."""
    model, ref = MODELS[kind](n_sections=n), reference(kind, n)
    mass_grad = jax.jit(jax.jacfwd(model.mass_matrix, argnums=1))
    _, params = random_states(kind, n, count=1, seed=4)
    for kappa in (0.0, 1e-9):
        q = np.concatenate([np.linspace(0.3, 0.4, n), np.full(n, kappa)])
        assert_close(
            mass_grad(params, jnp.asarray(q)),
            ref.mass_matrix_gradient(q, params),
            what=f"{kind} dM/dq at kappa={kappa}",
        )


# -- backbone ---------------------------------------------------------------------


@pytest.mark.parametrize("kind,n", CASES)
def test_backbone_matches_symbolic_positions(kind, n):
    """`backbone(q, s)` at points inside every section equals the symbolic position at
    the matching material label (arc-length fraction `(s_{i-1} + lam d_i) / d`)."""
    model, ref = MODELS[kind](n_sections=n), reference(kind, n)
    states, _ = random_states(kind, n, count=2, seed=20 + n)
    labels = (0.0, 0.1, 0.5, 0.9)
    for q in states:
        d = q[:n]
        starts = np.concatenate([[0.0], np.cumsum(d)[:-1]])
        # a label 0 belongs to the previous section's end in PCC (the same point) but
        # not in Paper2007 (whose backbone jumps): keep only the base there.
        keep = [(i, lam) for i in range(n) for lam in labels if lam > 0 or i == 0 or kind == "pcc"]
        s = np.array([(starts[i] + lam * d[i]) / d.sum() for i, lam in keep])
        expected = np.array([ref.positions(q, i, lam) for i, lam in keep])
        actual = jax.jit(model.backbone)(jnp.asarray(q), jnp.asarray(s))
        assert_close(actual, expected, what=f"{kind} N={n} backbone at {q}")
    np.testing.assert_array_equal(np.asarray(model.backbone(jnp.asarray(states[0]), 0.0)), [0.0, 0.0])
