"""The model interface both arms share (`models/base.py`): validation that names the problem,
quadrature, energies against closed forms, and the identities between its public methods
(`M qdd + N = tau`, `K = 1/2 qd^T M qd`).

Fast (no rollout), for the mutation run (issue 15, `benchmarks/mutation.py`).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsoft import PCC, Paper2007, Params
from jaxsoft.models import analysis

MODELS = [PCC, Paper2007]
TWO = Params(mass=[0.4, 0.3], kb=[2.0, 3.0], ke=[600.0, 500.0], rest_length=[0.35, 0.3],
             damping=[1.0, 2.0, 0.05, 0.07])  # fmt: skip
Q = jnp.asarray([0.36, 0.28, 1.5, -2.0])
QD = jnp.asarray([0.1, -0.2, 3.0, 1.0])
TAU = jnp.asarray([5.0, 4.0, 0.5, -0.3])


@pytest.mark.parametrize("kwargs, message", [({"n_sections": 0}, "n_sections must be >= 1, got 0"),
                                             ({"n_nodes": 0}, "n_nodes must be >= 1, got 0")])  # fmt: skip
def test_model_refuses_no_sections_or_no_nodes(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PCC(**kwargs)


@pytest.mark.parametrize("model", [PCC(2), Paper2007(2)])
def test_model_names_params_and_vectors_of_the_wrong_size(model):
    name = f"{type(model).__name__}\\(n_sections=2\\)"
    one = Params(mass=[0.4], kb=2.0, ke=600.0, rest_length=0.35, damping=[1.0, 0.05])
    with pytest.raises(ValueError, match=f"{name} got Params for 1 sections"):
        model.acceleration(one, Q, QD, TAU)
    with pytest.raises(ValueError, match=rf"{name} expects joint vectors of shape \(4,\), got \(3,\)"):
        model.acceleration(TWO, Q, QD, TAU[:3])
    with pytest.raises(ValueError, match=rf"{name} expects joint vectors of shape \(4,\), got \(5,\)"):
        model.potential_energy(TWO, jnp.ones(5))
    with pytest.raises(ValueError, match=f"{name} expects lists of 4 scalars of one shape, got 3"):
        model.acceleration_parts(TWO, list(Q), list(QD), list(TAU)[:3])
    with pytest.raises(ValueError, match="of one shape, got 4 of shapes"):
        model.acceleration_parts(TWO, list(Q), list(QD), [TAU[0], TAU[1], TAU[2], jnp.ones(2)])


def test_quadrature_nodes_per_dtype_and_override():
    assert PCC(2).node_count(jnp.float64) == 8 and PCC(2).node_count(jnp.float32) == 6
    assert PCC(2).node_count(jnp.float16) == 6
    assert Paper2007(2).node_count(jnp.float64) == 16 and PCC(2, n_nodes=3).node_count(jnp.float64) == 3
    lam, w = PCC(1, n_nodes=4).quadrature(jnp.float64)
    assert lam.dtype == jnp.float64 and lam.shape == (4,)
    assert np.all((0 < lam) & (lam < 1)) and np.all(np.diff(lam) > 0)
    for k in range(8):  # 4 Gauss-Legendre nodes integrate degree 7 exactly on [0, 1]
        assert float(jnp.sum(w * lam**k)) == pytest.approx(1.0 / (k + 1), rel=1e-13)
    assert PCC(1).quadrature(jnp.float32)[0].dtype == jnp.float32


def test_pcc_energies_match_their_closed_forms():
    """One section bent into an arc from the base along x: mean height (1 - sinc(kappa d)) / kappa."""
    one = Params(mass=[0.4], kb=2.0, ke=600.0, rest_length=0.3, damping=[1.0, 0.05], gravity=9.81)
    d, kappa = 0.36, 2.5
    terms = PCC(1).energy_terms(one, jnp.asarray([d, kappa]))
    mean_height = (1 - np.sin(kappa * d) / (kappa * d)) / kappa
    assert float(terms.gravity) == pytest.approx(9.81 * 0.4 * mean_height, rel=1e-12)
    assert float(terms.bending) == pytest.approx(0.5 * 2.0 * kappa**2 * d, rel=1e-12)
    assert float(terms.extension) == pytest.approx(0.5 * 600.0 * (d - 0.3) ** 2, rel=1e-12)
    assert float(terms.total) == pytest.approx(
        float(terms.gravity + terms.bending + terms.extension), rel=1e-14
    )
    straight = PCC(2).energy_terms(TWO, jnp.asarray([0.35, 0.3, 0.0, 0.0]))
    assert (
        float(straight.gravity) == 0.0 and float(straight.bending) == 0.0 and float(straight.extension) == 0.0
    )


def test_pcc_backbone_ends_at_the_base_and_the_tip():
    model = PCC(2)
    straight = jnp.asarray([0.35, 0.3, 0.0, 0.0])
    points = model.backbone(straight, jnp.asarray([0.0, 0.35 / 0.65, 1.0]))
    np.testing.assert_allclose(points, [[0.0, 0.0], [0.35, 0.0], [0.65, 0.0]], atol=1e-14)
    d, kappa = 0.36, 2.5  # one bent section: the tip of an arc
    tip = PCC(1).backbone(jnp.asarray([d, kappa]), jnp.asarray(1.0))
    np.testing.assert_allclose(tip, [np.sin(kappa * d) / kappa, (1 - np.cos(kappa * d)) / kappa], rtol=1e-12)


@pytest.mark.parametrize("kind", MODELS)
def test_model_methods_agree_with_each_other(kind):
    model = kind(2)

    @jax.jit  # one program: op-by-op dispatch of these is slower than their compile
    def methods(params, q, qd, tau):
        return (model.energy_terms(params, q), model.potential_energy(params, q), model.mass_matrix(params, q),
                model.kinetic_energy(params, q, qd), model.total_energy(params, q, qd),
                model.acceleration(params, q, qd, tau), model.dynamics_terms(params, q, qd),
                model.node_positions(q), model.node_masses(params, q))  # fmt: skip

    terms, potential, M, kinetic, total, qdd, (M_, N), nodes, masses = methods(TWO, Q, QD, TAU)
    assert float(potential) == pytest.approx(float(terms.total), rel=1e-14)
    np.testing.assert_allclose(M, M.T, rtol=1e-12, atol=1e-14)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    assert float(kinetic) == pytest.approx(0.5 * float(QD @ M @ QD), rel=1e-12)
    assert float(total) == pytest.approx(float(kinetic) + float(terms.total), rel=1e-12)
    np.testing.assert_allclose(M_, M, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(M_ @ qdd + N, TAU, rtol=1e-10, atol=1e-12)
    assert nodes.shape == (2 * model.node_count(Q.dtype), 2)
    assert float(jnp.sum(masses)) == pytest.approx(0.7, rel=1e-12)


@pytest.mark.parametrize("kind", MODELS)
def test_damping_and_inputs_enter_the_acceleration_linearly(kind):
    """`M qdd = tau - V qd - G - B - E - D qd`: one more unit of input on joint j, or of damping
    force, moves qdd by a column of M^-1."""
    model = kind(2)
    acceleration = jax.jit(model.acceleration)  # one compile: op by op, 5x slower
    M = np.asarray(jax.jit(model.mass_matrix)(TWO, Q))
    base = np.asarray(acceleration(TWO, Q, QD, TAU))
    kick = np.asarray(acceleration(TWO, Q, QD, TAU + jnp.asarray([0.0, 0.0, 1.0, 0.0])))
    np.testing.assert_allclose(kick - base, np.linalg.solve(M, [0.0, 0.0, 1.0, 0.0]), rtol=1e-9, atol=1e-12)
    damped = TWO.replace(damping=TWO.damping + jnp.asarray([0.5, 0.0, 0.0, 0.0]))
    slower = np.asarray(acceleration(damped, Q, QD, TAU))
    np.testing.assert_allclose(slower - base, np.linalg.solve(M, [-0.5 * 0.1, 0.0, 0.0, 0.0]), rtol=1e-9,
                               atol=1e-12)  # fmt: skip


def test_modal_analysis_is_the_linearised_dynamics_at_rest():
    """`models.analysis` against the Jacobian of the first-order dynamics at a state held by
    its static torque (so M^-1 K and M^-1 D are all that remain), and numpy's eigenvalues (to
    1e-5: at 3 nodes the Jacobian of the forces and the energy's Hessian differ at about 1e-6)."""
    model, q = PCC(2, n_nodes=3), Q

    @jax.jit
    def linearised(params):
        hold = sum(model.potential_forces(params, q))
        rhs = lambda y: jnp.concatenate([y[4:], model.acceleration(params, y[:4], y[4:], hold)])
        A = jax.jacfwd(rhs)(jnp.concatenate([q, jnp.zeros(4)]))
        M, K = model.mass_matrix(params, q), analysis.stiffness_matrix(model, params, q)
        omega, rate = analysis.fastest_mode_and_rate(model, params, q)
        return A, M, K, omega, rate, analysis.fastest_mode(model, params, q)

    for params in (TWO.replace(damping=0.0), TWO):
        A, M, K, omega, rate, alone = (np.asarray(x) for x in linearised(params))
        np.testing.assert_allclose(-A[4:, :4], np.linalg.solve(M, K), rtol=1e-5)  # K: the Hessian
        expected = np.sqrt(np.max(np.abs(np.linalg.eigvals(np.linalg.solve(M, K)))))
        np.testing.assert_allclose([omega, alone], [expected, expected], rtol=1e-10)
        np.testing.assert_allclose(rate, np.max(np.abs(np.linalg.eigvals(A))), rtol=1e-5)
    assert rate > omega  # damping moves the eigenvalues off the imaginary axis
