"""`Paper2007`: the seed paper's model, as MODEL.md section 3 specifies it.

Every point of section i lies on an arc of curvature kappa_i that starts at the base
(eq. 4 as eqs. 7 and 10 use it), so the backbone jumps at section boundaries. Mass
`m = sum(params.mass)` is spread with line density `m / d` (eq. 2). Gravity is
eq. (11) as printed (erratum E1 kept: it defines the model); bending is eqs.
(16)-(17) integrated correctly (E4); forces are exact gradients (E3, E5 corrected).
Use `PCC` for real robots.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp

from jaxsoft.models.base import ContinuumModel, EnergyTerms
from jaxsoft.safe import sinc, sinc3, versinc


@dataclasses.dataclass(frozen=True)
class Paper2007(ContinuumModel):
    """The 2007 paper's planar extensible model (kb in N, i.e. J/m)."""

    DEFAULT_NODES: ClassVar[dict] = {8: 16, 4: 16}

    def boundaries(self, q):
        """Arc lengths of the section starts and ends, `(s_{i-1}, s_i)`, each `(N,)`, m."""
        d, _ = self.split(q)
        ends = jnp.cumsum(d)
        return ends - d, ends

    def _arc_points(self, sigma, kappa):
        u = sigma * kappa
        return jnp.stack([sigma * sinc(u), sigma * u * versinc(u)], axis=-1)

    def node_positions(self, q):
        """Positions of the `N * n_nodes` quadrature nodes, shape `(N * n_nodes, 2)`, m."""
        d, kappa = self.split(q)
        lam, _ = self.quadrature(q.dtype)
        starts, _ = self.boundaries(q)
        sigma = starts[:, None] + lam[None, :] * d[:, None]
        return self._arc_points(sigma, kappa[:, None]).reshape(-1, 2)

    def node_masses(self, params, q):
        d, _ = self.split(q)
        _, w = self.quadrature(q.dtype)
        share = jnp.sum(params.mass) * d / jnp.sum(d)
        return (share[:, None] * w[None, :]).reshape(-1)

    def node_mass_gradient(self, params, q):
        return jax.jacfwd(lambda q_: self.node_masses(params, q_))(q)

    def backbone(self, q, s):
        """Points at arc-length fractions `s` of the total length, shape `s.shape + (2,)`, m.

        Each point uses its own section's curvature on an arc from the base, so the
        curve jumps at section boundaries (this is the paper's model).
        """
        d, kappa = self.split(q)
        s = jnp.asarray(s, q.dtype)
        _, ends = self.boundaries(q)
        sigma = s * jnp.sum(d)
        section = jnp.clip(jnp.searchsorted(ends, sigma, side="left"), 0, self.n_sections - 1)
        return self._arc_points(sigma, kappa[section])

    def energy_terms(self, params, q):
        """Eq. (11) gravity, eq. (16)-(17) bending (integrated exactly), eq. (19) extension, J."""
        self.check_params(params, q)
        d, kappa = self.split(q)
        starts, ends = self.boundaries(q)
        total = jnp.sum(d)

        def gravity_antiderivative(sigma):
            # (1/kappa^2)[sin(sigma kappa) - sin(2 sigma kappa)/2], safe at kappa = 0.
            u = sigma * kappa
            return sigma**3 * kappa * (4.0 * sinc3(2.0 * u) - sinc3(u))

        def bending_antiderivative(sigma):
            return jnp.pi**2 * sigma - 0.5 * jnp.pi * sigma**2 * kappa + sigma**3 * kappa**2 / 12.0

        mg = jnp.sum(params.mass) * params.gravity
        gravity = mg / total * jnp.sum(gravity_antiderivative(ends) - gravity_antiderivative(starts))
        bending = 0.5 * jnp.sum(params.kb * (bending_antiderivative(ends) - bending_antiderivative(starts)))
        extension = 0.5 * jnp.sum(params.ke * (d - params.rest_length) ** 2)
        return EnergyTerms(gravity, bending, extension)

    def elastic_forces(self, params, q):
        """`(B, E)`: the exact gradients of the bending and extension energies."""
        d, kappa = self.split(q)
        B = jax.grad(lambda q_: self.energy_terms(params, q_).bending)(q)
        E = jnp.concatenate([params.ke * (d - params.rest_length), jnp.zeros_like(kappa)])
        return B, E

    def generalized_gravity(self, params, q, mu, J):
        return jax.grad(lambda q_: self.energy_terms(params, q_).gravity)(q)
