"""An independent sympy derivation of both models, from /work/shared/MODEL.md only.

Nothing here imports jaxsoft: the geometry, the energies and the mass density are
written from the specification, the forces come from sympy differentiation, and the
mass matrix `M = sum_i integral rho_i J_i^T J_i dlambda` from a symbolic Jacobian
integrated over the material label with mpmath Gauss-Legendre (20 nodes per section:
the integrand is entire in the label, and the rule's error is below 1e-25 for
|kappa d_i| up to about 6).

- `PCC`: continuous tangent angle, `p' = [cos theta, sin theta]`, section i has mass
  `m_i` spread uniformly over its labels, gravity `g sum_i m_i * mean height`,
  bending `1/2 kb_i kappa_i^2 d_i`, extension `1/2 ke_i (d_i - d*_i)^2`.
- `Paper2007`: `p(sigma) = [sin(sigma k_i)/k_i, (1 - cos(sigma k_i))/k_i]` on section i,
  line density `m/d` with `m = sum(mass)` (section i carries `m d_i / d`), gravity the
  integral of the paper's slice energy (10) (i.e. eq. 11 as printed), bending the exact
  integral of (16)-(17), extension (19).

Evaluation is in mpmath at 50 digits, returned as float64. The closed forms divide by
the curvature; at states with some |kappa_i| < 1e-3 the evaluation switches to 160
digits and replaces each kappa_i = 0 by 1e-20: every quantity is analytic in kappa, so
this is the kappa = 0 limit to ~1e-20 relative, and the cancellation in the closed forms
(at most ~1/kappa^6 against O(1) results) costs at most ~120 of the 160 digits.
"""

from __future__ import annotations

import functools

import mpmath
import numpy as np
import sympy as sp

MODELS = ("pcc", "paper2007")
GL_NODES = 20
_ZERO_KAPPA = mpmath.mpf("1e-20")


class Symbols:
    """The sympy symbols of an N-section arm: joints, label and parameters."""

    def __init__(self, n):
        self.n = n
        self.d = sp.symbols(f"d1:{n + 1}", positive=True)
        self.kappa = sp.symbols(f"k1:{n + 1}", real=True, nonzero=True)
        self.q = list(self.d) + list(self.kappa)
        self.lam = sp.Symbol("lam", real=True)
        self.mass = sp.symbols(f"m1:{n + 1}", positive=True)
        self.kb = sp.symbols(f"kb1:{n + 1}", positive=True)
        self.ke = sp.symbols(f"ke1:{n + 1}", positive=True)
        self.rest = sp.symbols(f"ds1:{n + 1}", positive=True)
        self.g = sp.Symbol("g", real=True)
        self.params = list(self.mass) + list(self.kb) + list(self.ke) + list(self.rest) + [self.g]

    def boundaries(self):
        """Arc lengths `s_0 = 0, s_1, ..., s_N`."""
        s = [sp.Integer(0)]
        for di in self.d:
            s.append(s[-1] + di)
        return s


def pcc_geometry(S):
    """PCC positions at label `lam` of each section, and the section mass densities."""
    t = sp.Symbol("t", real=True)
    theta, x0, z0 = sp.Integer(0), sp.Integer(0), sp.Integer(0)
    positions = []
    for i in range(S.n):
        d, k = S.d[i], S.kappa[i]
        # p(s) = p(s_{i-1}) + integral_0^{lam d} [cos, sin](theta_{i-1} + kappa t) dt
        x = x0 + sp.integrate(sp.cos(theta + k * t), (t, 0, S.lam * d))
        z = z0 + sp.integrate(sp.sin(theta + k * t), (t, 0, S.lam * d))
        positions.append((x, z))
        x0, z0 = x.subs(S.lam, 1), z.subs(S.lam, 1)
        theta = theta + k * d
    return positions, list(S.mass)


def paper_geometry(S):
    """Paper2007 positions at label `lam` of each section, and the mass per unit label."""
    s_bound = S.boundaries()
    total = s_bound[-1]
    m = sum(S.mass)
    positions, density = [], []
    for i in range(S.n):
        k = S.kappa[i]
        sigma = s_bound[i] + S.lam * S.d[i]
        positions.append((sp.sin(sigma * k) / k, (1 - sp.cos(sigma * k)) / k))
        density.append(m * S.d[i] / total)
    return positions, density


def pcc_energies(S, positions):
    gravity = sum(S.g * S.mass[i] * sp.integrate(positions[i][1], (S.lam, 0, 1)) for i in range(S.n))
    bending = sum(sp.Rational(1, 2) * S.kb[i] * S.kappa[i] ** 2 * S.d[i] for i in range(S.n))
    return gravity, bending


def paper_energies(S):
    sigma = sp.Symbol("sigma", real=True)
    s_bound = S.boundaries()
    total, m = s_bound[-1], sum(S.mass)
    gravity, bending = sp.Integer(0), sp.Integer(0)
    for i in range(S.n):
        k = S.kappa[i]
        slice_energy = m * S.g / (total * k) * (sp.cos(sigma * k) - sp.cos(2 * sigma * k))  # eq. (10)
        gravity += sp.integrate(slice_energy, (sigma, s_bound[i], s_bound[i + 1]))
        beta = sp.pi - sigma * k / 2  # eq. (17)
        bending += sp.Rational(1, 2) * S.kb[i] * sp.integrate(beta**2, (sigma, s_bound[i], s_bound[i + 1]))
    return gravity, bending


class Reference:
    """Symbolic model `kind` ("pcc" or "paper2007") with `n` sections, lambdified to mpmath."""

    def __init__(self, kind, n):
        if kind not in MODELS:
            raise ValueError(kind)
        self.kind, self.n = kind, n
        S = self.S = Symbols(n)
        if kind == "pcc":
            positions, density = pcc_geometry(S)
            gravity, bending = pcc_energies(S, positions)
        else:
            positions, density = paper_geometry(S)
            gravity, bending = paper_energies(S)
        extension = sum(sp.Rational(1, 2) * S.ke[i] * (S.d[i] - S.rest[i]) ** 2 for i in range(S.n))
        self.positions_expr = positions
        self.energies_expr = (gravity, bending, extension)
        q = S.q
        forces = [[sp.diff(e, v) for v in q] for e in self.energies_expr]
        potential = gravity + bending + extension
        hessian = [[sp.diff(potential, a, b) for b in q] for a in q]
        args = q + S.params
        self._energies = sp.lambdify(args, list(self.energies_expr), "mpmath", cse=True)
        self._forces = sp.lambdify(args, forces, "mpmath", cse=True)
        self._hessian = sp.lambdify(args, hessian, "mpmath", cse=True)
        self._positions = [sp.lambdify(q + [S.lam], list(p), "mpmath", cse=True) for p in positions]
        # M integrand per section: rho_i J^T J (upper triangle); q-derivatives on demand.
        n2 = 2 * n
        self._pairs = [(a, b) for a in range(n2) for b in range(a, n2)]
        self._entries = []
        for i in range(n):
            J = sp.Matrix(positions[i]).jacobian(q)
            self._entries.append(
                [density[i] * (J[0, a] * J[0, b] + J[1, a] * J[1, b]) for a, b in self._pairs]
            )
        self._integrand = [sp.lambdify(args + [S.lam], e, "mpmath", cse=True) for e in self._entries]

    @functools.cached_property
    def _integrand_grad(self):
        args = self.S.q + self.S.params + [self.S.lam]
        return [
            sp.lambdify(args, [[sp.diff(e, v) for v in self.S.q] for e in entries], "mpmath", cse=True)
            for entries in self._entries
        ]

    # -- evaluation -------------------------------------------------------------

    def _args(self, q, params):
        """mpmath arguments and the working precision for state `q`."""
        q = [mpmath.mpf(float(v)) for v in np.asarray(q, dtype=float)]
        kappa = q[self.n :]
        small = any(abs(k) < 1e-3 for k in kappa)
        kappa = [k if k != 0 else _ZERO_KAPPA for k in kappa]
        p = [
            mpmath.mpf(float(v))
            for name in ("mass", "kb", "ke", "rest_length")
            for v in np.asarray(getattr(params, name), dtype=float).reshape(-1)
        ] + [mpmath.mpf(float(params.gravity))]
        if len(p) != 4 * self.n + 1:
            raise ValueError("params do not match the section count")
        return q[: self.n] + kappa + p, (160 if small else 50)

    def energies(self, q, params):
        """`(gravity, bending, extension)`, J, as floats."""
        args, dps = self._args(q, params)
        with mpmath.workdps(dps):
            return np.array([float(v) for v in self._energies(*args)])

    def forces(self, q, params):
        """`(G, B, E)`, each shape `(2N,)`: sympy gradients of the three energies."""
        args, dps = self._args(q, params)
        with mpmath.workdps(dps):
            return np.array([[float(v) for v in row] for row in self._forces(*args)])

    def hessian(self, q, params):
        """Hessian of the total potential energy, shape `(2N, 2N)`."""
        args, dps = self._args(q, params)
        with mpmath.workdps(dps):
            return np.array([[float(v) for v in row] for row in self._hessian(*args)])

    def positions(self, q, section, lam):
        """Backbone point `[x, z]` at label `lam` of `section` (0-based), m."""
        args, dps = self._args(q, _Unit(self.n))
        with mpmath.workdps(dps):
            return np.array(
                [float(v) for v in self._positions[section](*args[: 2 * self.n], mpmath.mpf(lam))]
            )

    def mass_matrix(self, q, params, nodes=GL_NODES):
        """`M(q)`, shape `(2N, 2N)`, by Gauss-Legendre over each section's labels."""
        return self._integrate(self._integrand, q, params, nodes)

    def mass_matrix_gradient(self, q, params, nodes=GL_NODES):
        """`dM/dq`, shape `(2N, 2N, 2N)` (last axis: the q component)."""
        return self._integrate(self._integrand_grad, q, params, nodes)

    def _integrate(self, integrands, q, params, nodes):
        args, dps = self._args(q, params)
        n2 = 2 * self.n
        with mpmath.workdps(dps + 10):
            x, w = _gauss_legendre_unit(nodes, dps + 10)
            total = None
            for f in integrands:
                for xk, wk in zip(x, w):
                    value = _flatten(f(*args, xk))
                    total = (
                        [wk * v for v in value]
                        if total is None
                        else [t + wk * v for t, v in zip(total, value)]
                    )
            flat = [float(v) for v in total]
        per_entry = len(flat) // len(self._pairs)
        out = np.zeros((n2, n2, per_entry))
        for e, (a, b) in enumerate(self._pairs):
            out[a, b] = out[b, a] = flat[e * per_entry : (e + 1) * per_entry]
        return out[..., 0] if per_entry == 1 else out


class _Unit:
    """Placeholder parameters for geometry-only evaluations."""

    def __init__(self, n):
        self.mass = self.kb = self.ke = self.rest_length = np.ones(n)
        self.gravity = 1.0


def _flatten(value):
    out = []
    for v in value:
        if isinstance(v, (list, tuple)):
            out.extend(v)
        else:
            out.append(v)
    return out


@functools.cache
def _gauss_legendre_unit(nodes, dps):
    with mpmath.workdps(dps):
        x, w = mpmath.mp.gauss_quadrature(nodes, "legendre")
        return [(xk + 1) / 2 for xk in x], [wk / 2 for wk in w]


@functools.cache
def reference(kind, n):
    """The cached `Reference(kind, n)`."""
    return Reference(kind, n)
