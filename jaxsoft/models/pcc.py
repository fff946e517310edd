"""`PCC`: the physically consistent piecewise-constant-curvature arm (MODEL.md section 2)."""

from __future__ import annotations

import dataclasses
import operator
from typing import ClassVar

import jax
import jax.numpy as jnp

from jaxsoft.kinematics import stored
from jaxsoft.linalg import solve_spd_unrolled
from jaxsoft.models.base import ContinuumModel, EnergyTerms, gauss_legendre_unit
from jaxsoft.models.pcc_dynamics import inertia_and_forces, section_terms
from jaxsoft.safe import sinc, sinc3, versinc


def _exclusive_cumsum(x):
    """Sums of the previous sections, `(0, x_1, x_1 + x_2, ...)`; a loop, since N is small."""
    out, acc = [], jnp.zeros_like(x[..., 0])
    for i in range(x.shape[-1]):
        out.append(acc)
        acc = acc + x[..., i]
    return jnp.stack(out, axis=-1)


@dataclasses.dataclass(frozen=True)
class PCC(ContinuumModel):
    """Piecewise-constant-curvature arm with a continuous tangent angle.

    Section i has uniform mass `m_i` over its current length, bending energy
    `1/2 kb_i kappa_i^2 d_i` (kb in N m^2), extension energy `1/2 ke_i (d_i - d*_i)^2`,
    and gravity from the true backbone heights.

    Quadrature: 8 nodes per section in float64, 6 in float32. For bends up to pi per
    section 6 nodes are within 3e-9 of the exact moments (1e-6 at 2 pi), below float32's
    own rounding of the acceleration (about 1e-5 relative; MODEL.md section 1).
    """

    DEFAULT_NODES: ClassVar[dict] = {8: 8, 4: 6}

    def section_frames(self, q):
        """Start angle, start point and local chord of every section.

        **Returns:** `theta0` `(N,)` rad; `x0`, `z0` `(N,)` m, the section start points.
        """
        d, kappa = self.split(q)
        bend = kappa * d
        theta0 = _exclusive_cumsum(bend)
        c, s = jnp.cos(theta0), jnp.sin(theta0)
        along, across = d * sinc(bend), d * bend * versinc(bend)
        x0 = _exclusive_cumsum(c * along - s * across)
        z0 = _exclusive_cumsum(s * along + c * across)
        return theta0, x0, z0

    def _points(self, q, section, lam):
        """Positions `(..., 2)` of the points at labels `lam` in sections `section`."""
        d, kappa = self.split(q)
        theta0, x0, z0 = self.section_frames(q)
        ell = d[section] * lam
        u = kappa[section] * ell
        along, across = ell * sinc(u), ell * u * versinc(u)
        c, s = jnp.cos(theta0[section]), jnp.sin(theta0[section])
        x = x0[section] + c * along - s * across
        z = z0[section] + s * along + c * across
        return jnp.stack([x, z], axis=-1)

    def node_positions(self, q):
        """Positions of the `N * n_nodes` quadrature nodes, shape `(N * n_nodes, 2)`, m."""
        lam, _ = self.quadrature(q.dtype)
        section = jnp.repeat(jnp.arange(self.n_sections), lam.shape[0])
        return self._points(q, section, jnp.tile(lam, self.n_sections))

    def node_masses(self, params, q):
        _, w = self.quadrature(q.dtype)
        return (params.mass[:, None] * w[None, :]).reshape(-1)

    def backbone(self, q, s):
        """Backbone points at arc-length fractions `s` in [0, 1] of the total length.

        **Returns:** shape `s.shape + (2,)`, `[x, z]` in m.
        """
        d, _ = self.split(q)
        s = jnp.asarray(s, q.dtype)
        ends = jnp.cumsum(d) / jnp.sum(d)
        section = jnp.clip(jnp.searchsorted(ends, s, side="left"), 0, self.n_sections - 1)
        starts = ends - d / jnp.sum(d)
        lam = (s - starts[section]) / (d[section] / jnp.sum(d))
        return self._points(q, section, lam)

    def energy_terms(self, params, q):
        """Gravity, bending and extension energies, J (MODEL.md section 2)."""
        self.check_params(params, q)
        d, kappa = self.split(q)
        bend = kappa * d
        theta0, _, z0 = self.section_frames(q)
        mean_height = z0 + d * (jnp.sin(theta0) * versinc(bend) + jnp.cos(theta0) * bend * sinc3(bend))
        gravity = params.gravity * jnp.sum(params.mass * mean_height)
        bending = 0.5 * jnp.sum(params.kb * kappa**2 * d)
        extension = 0.5 * jnp.sum(params.ke * (d - params.rest_length) ** 2)
        return EnergyTerms(gravity, bending, extension)

    def _elastic_parts(self, params, q):
        """`(B, E)` as lists of 2N scalars, for `q` a sequence of 2N scalars."""
        n = self.n_sections
        d, kappa = q[:n], q[n:]
        kb, ke, rest = params.kb, params.ke, params.rest_length
        B = [0.5 * kb[i] * kappa[i] ** 2 for i in range(n)] + [kb[i] * kappa[i] * d[i] for i in range(n)]
        E = [ke[i] * (d[i] - rest[i]) for i in range(n)] + [jnp.zeros_like(kappa[i]) for i in range(n)]
        return B, E

    def _strain_parts(self, params, d):
        """`strain_stiffness` as a list of 2N scalars: `ke_i` for lengths, `kb_i d_i` for curvatures."""
        n = self.n_sections
        return [params.ke[i] + jnp.zeros_like(d[i]) for i in range(n)] + [params.kb[i] * d[i] for i in range(n)]

    def strain_stiffness(self, params, q):
        """`[ke, kb d]`, shape `(2N,)`: the closed form of the elastic Hessian's diagonal."""
        self.check_params(params, q)
        return jnp.stack(self._strain_parts(params, [q[i] for i in range(self.n_sections)]))

    def _diagonal_damping_parts(self, params, d):
        """`damping + loss_time * strain_stiffness` as a list of 2N scalars."""
        strain = self._strain_parts(params, d)
        return [params.damping[j] + params.loss_time[j] * strain[j] for j in range(2 * self.n_sections)]

    def elastic_forces(self, params, q):
        """`(B, E)`: closed-form gradients of the bending and extension energies."""
        B, E = self._elastic_parts(params, [q[j] for j in range(2 * self.n_sections)])
        return jnp.stack(B), jnp.stack(E)

    def generalized_gravity(self, params, q, mu, J):
        """`G = g sum_n mu_n dz_n/dq`: the quadrature of the closed-form gradient."""
        return params.gravity * jnp.einsum("n,ni->i", mu, J[:, 1, :])

    def _inertia_and_forces(self, params, q, qd, unroll):
        """`inertia_and_forces` on lists of 2N scalars; `unroll` as in `section_terms`."""
        n = self.n_sections
        lam, w = gauss_legendre_unit(self.node_count(q[0].dtype))
        d, kappa, dd, dkappa = q[:n], q[n:], qd[:n], qd[n:]
        if unroll:
            terms = [section_terms(d[i], kappa[i], dd[i], dkappa[i], lam, w, True) for i in range(n)]
        else:  # every section at once, along a section axis
            stacked = section_terms(*(jnp.stack(x) for x in (d, kappa, dd, dkappa)), lam, w, False)
            terms = [jax.tree_util.tree_map(operator.itemgetter(i), stacked) for i in range(n)]
        mass = [params.mass[i] for i in range(n)]
        return inertia_and_forces(d, kappa, dd, dkappa, terms, mass, params.gravity)

    def dynamics_terms(self, params, q, qd):
        """`(M, N)` with `M qdd + N = tau`, from closed-form per-section moments."""
        self.check_params(params, q, qd)
        n2 = 2 * self.n_sections
        M, force = self._inertia_and_forces(params, [q[i] for i in range(n2)], [qd[i] for i in range(n2)], False)
        B, E = self.elastic_forces(params, q)
        M = jnp.stack([jnp.stack(row) for row in M])
        return M, jnp.stack(force) + B + E + self.damping_force(params, q, qd, M)

    def acceleration_parts(self, params, q, qd, tau):
        """`acceleration` as a scalar program: lists of 2N scalars in, a list out (see
        `ContinuumModel.acceleration_parts`)."""
        self.check_parts(params, q, qd, tau)
        M, force = self._inertia_and_forces(params, q, qd, True)
        B, E = self._elastic_parts(params, q)
        D = self._diagonal_damping_parts(params, q[: self.n_sections])
        rhs = [tau[j] - force[j] - B[j] - E[j] - D[j] * qd[j] for j in range(len(q))]
        # Rayleigh damping: M^-1 (rayleigh M qd) is rayleigh qd.
        qdd = [a - params.rayleigh * v for a, v in zip(solve_spd_unrolled(M, rhs), qd)]
        return stored(qdd, q[0])
