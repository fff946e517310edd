"""Lagrangian dynamics of a continuum arm described by material quadrature nodes.

A model reduces its arm to `n` material points (Gauss-Legendre nodes at fixed
labels, MODEL.md section 1) with positions `p_n(q)` and masses `mu_n(q)`. Then
`K = 1/2 qd^T M qd` with `M = sum_n mu_n J_n^T J_n`, and the Christoffel
(centripetal-Coriolis) force is

    V qd = sum_n [ (grad mu_n . qd) J_n^T v_n + mu_n J_n^T a_n - 1/2 grad mu_n |v_n|^2 ],

with `v_n = J_n qd` and `a_n = Jdot_n qd` (the node acceleration at qdd = 0). For
constant masses this is Newton's law for the nodes. Everything is forward-mode
autodiff of one vectorised position function: no nested reverse mode, few XLA ops.

`node_dynamics_terms` and `node_acceleration` assemble this for any model, whatever
closed form it overrides `dynamics_terms` with; `acceleration_autodiff` differentiates
the Lagrangian directly: the test oracle.
"""

import jax
import jax.numpy as jnp

from jaxsoft import linalg


def node_jacobians(positions, q, qd):
    """Node Jacobians and accelerations at qdd = 0.

    **Arguments:**
    - `positions`: `q -> (n, 2)` node positions, m.
    - `q`, `qd`: joint vector and its rate, shape `(2N,)`.

    **Returns:** `J` shape `(n, 2, 2N)` and `a = Jdot qd` shape `(n, 2)`, m/s^2.
    """

    def velocity(q_):
        return jax.jvp(positions, (q_,), (qd,))[1]

    J = jax.jacfwd(positions)(q)
    a = jax.jvp(velocity, (q,), (qd,))[1]
    return J, a


def mass_matrix_from_nodes(mu, J):
    """`M = sum_n mu_n J_n^T J_n`, shape `(2N, 2N)`."""
    return jnp.einsum("n,nci,ncj->ij", mu, J, J)


def coriolis_from_nodes(mu, dmu, J, a, qd):
    """`V(q, qd) qd` from node data; `dmu` is `d mu / dq`, shape `(n, 2N)`, or None."""
    force = jnp.einsum("n,nci,nc->i", mu, J, a)
    if dmu is not None:
        v = jnp.einsum("nci,i->nc", J, qd)
        mudot = dmu @ qd
        force = force + jnp.einsum("n,nci,nc->i", mudot, J, v)
        force = force - 0.5 * jnp.einsum("ni,n->i", dmu, jnp.sum(v * v, axis=-1))
    return force


def node_dynamics_terms(model, params, q, qd):
    """`(M, N)` with `M qdd + N = tau` from the model's nodes: `N = V qd + G + B + E + D(q) qd`.

    **Arguments:** `q`, `qd` shape `(2N,)`. **Returns:** `M` `(2N, 2N)`, `N` `(2N,)`.
    """
    J, a = node_jacobians(model.node_positions, q, qd)
    mu = model.node_masses(params, q)
    M = mass_matrix_from_nodes(mu, J)
    B, E = model.elastic_forces(params, q)
    G = model.generalized_gravity(params, q, mu, J)
    V = coriolis_from_nodes(mu, model.node_mass_gradient(params, q), J, a, qd)
    return M, V + G + B + E + model.damping_force(params, q, qd, M)


def node_acceleration(model, params, q, qd, tau):
    """`qdd` by the generic node path (`node_dynamics_terms`), shape `(2N,)`: the reference
    that closed forms such as `PCC.dynamics_terms` replace."""
    model.check_params(params, q, qd, tau)
    M, N = node_dynamics_terms(model, params, q, qd)
    return linalg.solve_spd(M, tau - N)


def acceleration_autodiff(model, params, q, qd, tau):
    """qdd from the Euler-Lagrange equations of `L = K - P` by nested autodiff.

    Slow (thousands of XLA ops) but independent of the node formulas above: the
    reference that the fast `model.acceleration` is tested against.
    """

    def lagrangian(q_, qd_):
        return model.kinetic_energy(params, q_, qd_) - model.potential_energy(params, q_)

    def elastic(q_):
        terms = model.energy_terms(params, q_)
        return terms.bending + terms.extension

    dL_dq = jax.grad(lagrangian, 0)(q, qd)
    M = jax.hessian(lagrangian, 1)(q, qd)
    mixed = jax.jacfwd(jax.grad(lagrangian, 1), 0)(q, qd)
    # Dissipation from its definition: viscous, Kelvin-Voigt on the elastic Hessian, Rayleigh on M.
    material = params.loss_time * jnp.diag(jax.hessian(elastic)(q))
    rhs = tau - (params.damping + material) * qd - params.rayleigh * M @ qd + dL_dq - mixed @ qd
    return jnp.linalg.solve(M, rhs)
