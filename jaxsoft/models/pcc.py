"""`PCC`: the physically consistent piecewise-constant-curvature arm (MODEL.md section 2)."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from jaxsoft.models.base import ContinuumModel, EnergyTerms
from jaxsoft.models.pcc_dynamics import inertia_and_forces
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
    """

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
        section = jnp.repeat(jnp.arange(self.n_sections), self.n_nodes)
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

    def elastic_forces(self, params, q):
        """`(B, E)`: closed-form gradients of the bending and extension energies."""
        d, kappa = self.split(q)
        B = jnp.concatenate([0.5 * params.kb * kappa**2, params.kb * kappa * d])
        E = jnp.concatenate([params.ke * (d - params.rest_length), jnp.zeros_like(kappa)])
        return B, E

    def generalized_gravity(self, params, q, mu, J):
        """`G = g sum_n mu_n dz_n/dq`: the quadrature of the closed-form gradient."""
        return params.gravity * jnp.einsum("n,ni->i", mu, J[:, 1, :])

    def dynamics_terms(self, params, q, qd):
        """`(M, N)` with `M qdd + N = tau`, from closed-form per-section moments."""
        self.check_params(params, q, qd)
        lam, w = self.quadrature(q.dtype)
        M, inertial_and_gravity = inertia_and_forces(q, qd, lam, w, params.mass, params.gravity)
        B, E = self.elastic_forces(params, q)
        return M, inertial_and_gravity + B + E + params.damping * qd
