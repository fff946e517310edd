"""The interface both models share, and the generic dynamics built on it."""

from __future__ import annotations

import dataclasses
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft import dynamics, linalg


class EnergyTerms(NamedTuple):
    """Potential energies, J: `gravity`, `bending`, `extension`."""

    gravity: jax.Array
    bending: jax.Array
    extension: jax.Array

    @property
    def total(self):
        return self.gravity + self.bending + self.extension


def gauss_legendre_unit(n):
    """Nodes and weights of n-point Gauss-Legendre quadrature on [0, 1]."""
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


@dataclasses.dataclass(frozen=True)
class ContinuumModel:
    """A planar N-section continuum arm, `q = [d_1..d_N, kappa_1..kappa_N]`.

    Static structure only (section count, quadrature order): the model is hashable,
    a pytree with no leaves, and safe to close over or pass through `jax.jit`.
    `n_nodes`: Gauss-Legendre nodes per section; `None` (default) takes
    `DEFAULT_NODES[dtype]`, the fewest whose quadrature error stays below that dtype's
    rounding. Subclasses define `node_positions`, `node_masses`, `energy_terms`,
    `generalized_gravity` and `elastic_forces`.
    """

    n_sections: int = 3
    n_nodes: int | None = None

    # Nodes per section by itemsize of the state's dtype: 8 float64, 4 float32 (and
    # narrower types).
    DEFAULT_NODES: ClassVar[dict] = {8: 8, 4: 8}

    def __post_init__(self):
        if int(self.n_sections) < 1:
            raise ValueError(f"n_sections must be >= 1, got {self.n_sections}")
        if self.n_nodes is not None and int(self.n_nodes) < 1:
            raise ValueError(f"n_nodes must be >= 1, got {self.n_nodes}")

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        jax.tree_util.register_pytree_node(
            cls, lambda m: ((), dataclasses.astuple(m)), lambda aux, _: cls(*aux)
        )

    # -- shared helpers ---------------------------------------------------------

    def split(self, q):
        """`(d, kappa)`, each shape `(N,)`."""
        return q[..., : self.n_sections], q[..., self.n_sections :]

    def node_count(self, dtype):
        """Quadrature nodes per section for states of `dtype`."""
        if self.n_nodes is not None:
            return int(self.n_nodes)
        return self.DEFAULT_NODES[8 if jnp.dtype(dtype).itemsize >= 8 else 4]

    def quadrature(self, dtype):
        """Gauss-Legendre labels `lam` and weights `w` on [0, 1], `(node_count(dtype),)`."""
        lam, w = gauss_legendre_unit(self.node_count(dtype))
        return jnp.asarray(lam, dtype), jnp.asarray(w, dtype)

    def check_params(self, params, *joint_vectors):
        """Raise `ValueError` unless `params` and each joint vector fit this model's N."""
        name = f"{type(self).__name__}(n_sections={self.n_sections})"
        if params.n_sections != self.n_sections:
            raise ValueError(f"{name} got Params for {params.n_sections} sections")
        for x in joint_vectors:
            if jnp.shape(x)[-1:] != (2 * self.n_sections,):
                raise ValueError(
                    f"{name} expects joint vectors of shape ({2 * self.n_sections},), got {jnp.shape(x)}"
                )

    # -- energies and forces ----------------------------------------------------

    def potential_energy(self, params, q):
        """Total potential energy, J."""
        self.check_params(params, q)
        return self.energy_terms(params, q).total

    def potential_forces(self, params, q):
        """`(G, B, E)` of the paper's eq. (28): gradients of the gravity, bending and
        extension energies, each shape `(2N,)`."""
        self.check_params(params, q)
        G = jax.grad(lambda q_: self.energy_terms(params, q_).gravity)(q)
        B, E = self.elastic_forces(params, q)
        return G, B, E

    def mass_matrix(self, params, q):
        """Generalized inertia `M(q)`, shape `(2N, 2N)`, symmetric positive definite."""
        self.check_params(params, q)
        J = jax.jacfwd(self.node_positions)(q)
        return dynamics.mass_matrix_from_nodes(self.node_masses(params, q), J)

    def kinetic_energy(self, params, q, qd):
        """`1/2 qd^T M(q) qd`, J."""
        self.check_params(params, q, qd)
        v = jax.jvp(self.node_positions, (q,), (qd,))[1]
        return 0.5 * jnp.sum(self.node_masses(params, q) * jnp.sum(v * v, axis=-1))

    def total_energy(self, params, q, qd):
        return self.kinetic_energy(params, q, qd) + self.potential_energy(params, q)

    def strain_stiffness(self, params, q):
        """Stiffness of each joint's own strain, shape `(2N,)`: the diagonal of the elastic
        energy's Hessian. A Kelvin-Voigt loss time `loss_time_j` adds a dashpot
        `loss_time_j * strain_stiffness_j` on joint j (docs/dissipation.md)."""
        self.check_params(params, q)

        def elastic(q_):
            terms = self.energy_terms(params, q_)
            return terms.bending + terms.extension

        return jnp.diag(jax.hessian(elastic)(q))

    def diagonal_damping(self, params, q):
        """The diagonal part of `D(q)`, shape `(2N,)`: `damping + loss_time * strain_stiffness`."""
        return params.damping + params.loss_time * self.strain_stiffness(params, q)

    def damping_matrix(self, params, q, M=None):
        """`D(q)` of the dissipation `1/2 qd^T D qd` (the sum of the three models), shape
        `(2N, 2N)`: `diag(damping + loss_time * strain_stiffness) + rayleigh M(q)`."""
        M = self.mass_matrix(params, q) if M is None else M
        return jnp.diag(self.diagonal_damping(params, q)) + params.rayleigh * M

    def damping_force(self, params, q, qd, M):
        """`D(q) qd` without forming `D`, shape `(2N,)` (`M` the mass matrix at `q`)."""
        return self.diagonal_damping(params, q) * qd + params.rayleigh * (M @ qd)

    def dissipated_power(self, params, q, qd):
        """`qd^T D(q) qd`, W: the power the dampers take out, never negative."""
        return qd @ self.damping_matrix(params, q) @ qd

    def dynamics_terms(self, params, q, qd):
        """`(M, N)` with `M qdd + N = tau`: `N = V qd + G + B + E + D(q) qd`."""
        self.check_params(params, q, qd)
        return dynamics.node_dynamics_terms(self, params, q, qd)

    def acceleration(self, params, q, qd, tau):
        """`qdd` solving `M qdd + V qd + G + B + E + D(q) qd = tau`, shape `(2N,)`."""
        self.check_params(params, tau)
        M, N = self.dynamics_terms(params, q, qd)
        return linalg.solve_spd(M, tau - N)

    def acceleration_parts(self, params, q, qd, tau):
        """`acceleration` with `q`, `qd`, `tau` given as lists of 2N scalars (one batch
        shape), returning a list: the layout of a batched integrator (`simulate(...,
        batched=True)`), in which XLA vectorises every operation across the batch. Models
        with a scalar-program form (PCC) override it; this default stacks and splits."""
        self.check_parts(params, q, qd, tau)
        qdd = self.acceleration(params, jnp.stack(q), jnp.stack(qd), jnp.stack(tau))
        return [qdd[j] for j in range(len(q))]

    def check_parts(self, params, *part_lists):
        """Raise `ValueError` unless each list holds 2N scalars (see `check_params`)."""
        self.check_params(params)
        for parts in part_lists:
            if len(parts) != 2 * self.n_sections or len({jnp.shape(x) for x in parts}) > 1:
                raise ValueError(
                    f"{type(self).__name__}(n_sections={self.n_sections}) expects lists of "
                    f"{2 * self.n_sections} scalars of one shape, got {len(parts)} of shapes {[jnp.shape(x) for x in parts]}"
                )

    def node_mass_gradient(self, params, q):
        """`d mu / dq`, or None where node masses do not depend on q."""
