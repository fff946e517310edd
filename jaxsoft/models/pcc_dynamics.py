"""Closed-form inertia and inertial forces of the PCC arm, from per-section moments.

Complex notation (x + i z), `<a, b> = Re(conj(a) b)`, `<i a, b> = Im(conj(a) b)`.
Section i (length d, curvature kappa, bend theta = kappa d) starts at `P` with tangent
`R = exp(i theta_{i-1})`; at label lambda and `u = lambda theta` its point is
`p = P + R g`, with the local position `g = d lambda c(u)` (`jaxsoft.kinematics`) and
own Jacobian columns `R e`, `R h`: `e = lambda E`, `h = d^2 lambda^2 c'(u)`, `E = exp(iu)`.
An upstream joint j moves it by `U_j + i beta_j (p - P_j)` (U = R_{j+1}, beta = kappa_j
for d_j; U = R_j d_j^2 c'(theta_j), beta = d_j for kappa_j). Its acceleration at qdd = 0
is `P'' + R a`, with (omega, alpha: angular rate and qdd-free angular acceleration of
the section start)

    a = (i alpha - omega^2) g + 2 i omega (dkappa h + dd e) + dkappa^2 f + i c2 lambda e,
    f = d^3 lambda^3 c''(u),   c2 = (2 d dkappa + kappa dd) dd.

So `M = sum mu J^T J` and the force `sum mu J^T (p'' + i g)` need only quadrature sums
over c, c', c'', E at the nodes, each a power of d times a function of theta alone:
23 sums per section, independent of the other sections; rotation leaves inner products
unchanged, and the section frame (R, P, P'') enters once per section. Then an O(N^2)
assembly (`inertia_and_forces`); no autodiff and no per-node Jacobian.

Two layouts of the same program:
- `unroll=False` (one state): the node sums are reductions over a node axis, few XLA ops;
- `unroll=True` (batches): every intermediate is one number per state (sections and
  matrix entries unrolled in Python, the nodes a `lax.scan` over groups of 2 or 3
  nodes, `_node_unroll`), so under `jax.vmap` every operation
  is elementwise over the batch and XLA vectorises across rollouts. A `(batch, N, K)`
  layout instead puts tiny axes innermost (measured 2-3x slower).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.kinematics import arc_function_parts, arc_functions


def _mul(a, b):
    return a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0]


def _add(*zs):
    return sum(z[0] for z in zs), sum(z[1] for z in zs)


def _scale(s, a):
    return s * a[0], s * a[1]


def _i(a):
    return -a[1], a[0]


def _dot(a, b):
    """`<a, b> = Re(conj(a) b)`."""
    return a[0] * b[0] + a[1] * b[1]


def _cross(a, b):
    """`<i a, b> = Im(conj(a) b)`."""
    return a[0] * b[1] - a[1] * b[0]


# (name, lambda power, product): the per-node sums, weights w lambda^power.
_SUMS = (
    ("c", 1, lambda n: n["c"]),
    ("E", 1, lambda n: n["E"]),
    ("dc", 2, lambda n: n["dc"]),
    ("ddc", 3, lambda n: n["ddc"]),
    ("E2", 2, lambda n: n["E"]),
)
_MOMENTS = (
    ("gg", 2, lambda n: _dot(n["c"], n["c"])),
    ("ig_e", 2, lambda n: _cross(n["c"], n["E"])),
    ("ig_h", 3, lambda n: _cross(n["c"], n["dc"])),
    ("e_h", 3, lambda n: _dot(n["E"], n["dc"])),
    ("hh", 4, lambda n: _dot(n["dc"], n["dc"])),
    ("g_h", 3, lambda n: _dot(n["c"], n["dc"])),
    ("g_e", 2, lambda n: _dot(n["c"], n["E"])),
    ("ig_f", 4, lambda n: _cross(n["c"], n["ddc"])),
    ("g_l", 3, lambda n: _dot(n["c"], n["E"])),
    ("ie_h", 3, lambda n: _cross(n["E"], n["dc"])),
    ("e_f", 4, lambda n: _dot(n["E"], n["ddc"])),
    ("h_f", 5, lambda n: _dot(n["dc"], n["ddc"])),
    ("ie_h4", 4, lambda n: _cross(n["E"], n["dc"])),
)


def _node_values(u, parts):
    f = parts(u)
    return {"E": (f.cos, f.sin), "c": (f.c_re, f.c_im), "dc": (f.dc_re, f.dc_im), "ddc": (f.ddc_re, f.ddc_im)}


def _node_unroll(n_nodes):
    """Nodes per iteration of the node scan: 3 where that divides the count (float32's 6
    nodes), else 2. A few nodes per iteration, not all: a full unroll compiles slowly."""
    return 3 if n_nodes % 3 == 0 else 2


def _section_sums(theta, lam, w, unroll):
    """Quadrature sums at bend `theta` (any shape): dict name -> value (complex as pairs).

    `unroll`: every value of `theta`'s shape (a scan over the nodes); otherwise a node
    axis appended to `theta` and summed over."""
    if not unroll:
        along_nodes = lambda x: jnp.asarray(x, theta.dtype).reshape((1,) * theta.ndim + (-1,))
        node = _node_values(theta[..., None] * along_nodes(lam), arc_functions)
        weight = lambda power: along_nodes(w * lam**power)
        out = {name: tuple(jnp.sum(weight(p) * x, -1) for x in v(node)) for name, p, v in _SUMS}
        out.update({name: jnp.sum(weight(p) * v(node), -1) for name, p, v in _MOMENTS})
        return out
    names = [name for name, _, _ in _SUMS] + [name for name, _, _ in _MOMENTS]
    powers = np.array([p for _, p, _ in _SUMS] + [p for _, p, _ in _MOMENTS])
    weights = jnp.asarray(w[:, None] * lam[:, None] ** powers[None, :], theta.dtype)

    def node(acc, xs):
        l_k, w_k = xs
        values = _node_values(theta * l_k, arc_function_parts)
        terms = [value(values) for _, _, value in _SUMS] + [value(values) for _, _, value in _MOMENTS]
        return [_add_weighted(a, v, w_k[j]) for j, (a, v) in enumerate(zip(acc, terms))], None

    zero = 0.0 * theta
    init = [(zero, zero)] * len(_SUMS) + [zero] * len(_MOMENTS)
    acc, _ = jax.lax.scan(node, init, (jnp.asarray(lam, theta.dtype), weights), unroll=_node_unroll(len(lam)))
    return dict(zip(names, acc))


def _add_weighted(acc, value, weight):
    """`acc + weight * value` leaf by leaf (pytrees of one structure)."""
    return jax.tree_util.tree_map(lambda a, v: a + weight * v, acc, value)


def section_terms(d, kappa, dd, dkappa, lam, w, unroll):
    """Per-section moments (unit mass, own frame) and end values; arguments any shape.

    **Returns:** dict of values of `d`'s shape: the sums `Sg, Oe, Oh, Sf, Sl` (complex),
    the inner products (`gg`, `ig_e`, ...), and the section end's tangent `E_end`, point
    `g_end`, `h_end = dg/dkappa`, `gd_end`, `gdd_end` (velocity, qdd-free acceleration).
    """
    s = _section_sums(kappa * d, lam, w, unroll)
    d2 = d * d
    d3 = d2 * d
    end = (arc_function_parts if unroll else arc_functions)(kappa * d)
    E_end = (end.cos, end.sin)
    h_end = _scale(d2, (end.dc_re, end.dc_im))
    c2 = (2.0 * d * dkappa + kappa * dd) * dd
    return {
        "Sg": _scale(d, s["c"]),
        "Oe": s["E"],
        "Oh": _scale(d2, s["dc"]),
        "Sf": _scale(d3, s["ddc"]),
        "Sl": s["E2"],
        "gg": d2 * s["gg"],
        "ig_e": d * s["ig_e"],
        "ig_h": d3 * s["ig_h"],
        "ee": float(np.sum(w * lam**2)) + 0.0 * d,  # sum w lambda^2 |E|^2
        "e_h": d2 * s["e_h"],
        "hh": d2 * d2 * s["hh"],
        "g_h": d3 * s["g_h"],
        "g_e": d * s["g_e"],
        "ig_f": d2 * d2 * s["ig_f"],
        "g_l": d * s["g_l"],
        "ie_h": d2 * s["ie_h"],
        "e_f": d3 * s["e_f"],
        "h_f": d3 * d2 * s["h_f"],
        "h_il": d2 * s["ie_h4"],
        "c2": c2,
        "E_end": E_end,
        "g_end": _scale(d, (end.c_re, end.c_im)),
        "h_end": h_end,
        "gd_end": _add(_scale(dkappa, h_end), _scale(dd, E_end)),
        "gdd_end": _add(_scale(dkappa * dkappa * d3, (end.ddc_re, end.ddc_im)), _i(_scale(c2, E_end))),
    }


def inertia_and_forces(d, kappa, dd, dkappa, terms, mass, gravity):
    """`M(q)` as nested lists `(2N, 2N)` and the inertial-plus-gravity force, a list `(2N,)`.

    **Arguments:** `d`, `kappa`, `dd`, `dkappa`: sequences of N scalars (any common batch
    shape); `terms`: `section_terms` of each section (a sequence of N dicts); `mass`: N
    scalars, kg; `gravity`: scalar, m/s^2.
    """
    n = len(d)
    zero = 0.0 * d[0]
    one = zero + 1.0
    R, P, Pacc, omega, alpha = (one, zero), (zero, zero), (zero, gravity + zero), zero, zero
    sec = []
    for i in range(n):
        t = terms[i]
        m, c2 = mass[i], t["c2"]
        rot = (-omega * omega, alpha)
        Sa = _add(_mul(rot, t["Sg"]), _i(_scale(2.0 * omega, _add(_scale(dkappa[i], t["Oh"]), _scale(dd[i], t["Oe"])))),
                  _scale(dkappa[i] * dkappa[i], t["Sf"]), _i(_scale(c2, t["Sl"])))  # fmt: skip
        ig_a = (alpha * t["gg"] + 2.0 * omega * (dkappa[i] * t["g_h"] + dd[i] * t["g_e"])
                + dkappa[i] * dkappa[i] * t["ig_f"] + c2 * t["g_l"])  # fmt: skip
        e_a = -omega * omega * t["g_e"] + alpha * t["ig_e"] - 2.0 * omega * dkappa[i] * t["ie_h"] + dkappa[i] ** 2 * t["e_f"]
        h_a = (-omega * omega * t["g_h"] + alpha * t["ig_h"] + 2.0 * omega * dd[i] * t["ie_h"]
               + dkappa[i] ** 2 * t["h_f"] + c2 * t["h_il"])  # fmt: skip
        RSg, ROe, ROh, RSa = _mul(R, t["Sg"]), _mul(R, t["Oe"]), _mul(R, t["Oh"]), _mul(R, Sa)
        O = {"d": _scale(m, ROe), "k": _scale(m, ROh)}
        g_end = t["g_end"]
        sec.append(
            {
                "m": m,
                "S": _scale(m, _add(P, RSg)),
                "Q": m * (_dot(P, P) + 2.0 * _dot(P, RSg) + t["gg"]),
                "O": O,
                "T": {"d": m * (_cross(P, ROe) + t["ig_e"]), "k": m * (_cross(P, ROh) + t["ig_h"])},
                "F": _scale(m, _add(Pacc, RSa)),
                "H": m * (_cross(P, Pacc) + _cross(P, RSa) + _cross(RSg, Pacc) + ig_a),
                "own": {("d", "d"): m * t["ee"], ("d", "k"): m * t["e_h"], ("k", "k"): m * t["hh"]},
                "own_force": {"d": m * (_dot(ROe, Pacc) + e_a), "k": m * (_dot(ROh, Pacc) + h_a)},
                "P_end": _add(P, _mul(R, g_end)),
                "U": {"d": _mul(R, t["E_end"]), "k": _mul(R, t["h_end"])},
                "beta": {"d": kappa[i], "k": d[i]},
            }
        )
        local = _add(_mul(rot, g_end), _i(_scale(2.0 * omega, t["gd_end"])), t["gdd_end"])
        Pacc = _add(Pacc, _mul(R, local))
        P = _add(P, _mul(R, g_end))
        R = _mul(R, t["E_end"])
        omega = omega + dkappa[i] * d[i] + kappa[i] * dd[i]
        alpha = alpha + 2.0 * dkappa[i] * dd[i]

    # Sums over the sections below c (c excluded), for c = 0..N-1.
    below = [None] * n
    acc = None
    for i in reversed(range(n)):
        below[i] = acc
        s = sec[i]
        part = {"m": s["m"], "S": s["S"], "Q": s["Q"], "F": s["F"], "H": s["H"]}
        acc = part if acc is None else {
            "m": acc["m"] + part["m"], "S": _add(acc["S"], part["S"]), "Q": acc["Q"] + part["Q"],
            "F": _add(acc["F"], part["F"]), "H": acc["H"] + part["H"],
        }  # fmt: skip

    joints = [(i, "d") for i in range(n)] + [(i, "k") for i in range(n)]
    M = [[None] * (2 * n) for _ in range(2 * n)]
    force = []
    for a, (i, ka) in enumerate(joints):
        Ua, ba, Pa = sec[i]["U"][ka], sec[i]["beta"][ka], sec[i]["P_end"]
        for b in range(a, 2 * n):
            j, kb = joints[b]
            Ub, bb, Pb = sec[j]["U"][kb], sec[j]["beta"][kb], sec[j]["P_end"]
            value = zero
            lower = below[max(i, j)]
            if lower is not None:
                mc, Sc, Qc = lower["m"], lower["S"], lower["Q"]
                value = (mc * _dot(Ua, Ub) + bb * _dot(Ua, _i(_add(Sc, _scale(-mc, Pb))))
                         + ba * _cross(_add(Sc, _scale(-mc, Pa)), Ub)
                         + ba * bb * (Qc - _dot(Sc, Pb) - _dot(Pa, Sc) + mc * _dot(Pa, Pb)))  # fmt: skip
            if i != j:  # upstream joint (U, beta, P) and own column (O, T) of a lower section
                (Uu, bu, Pu), (lo, kl) = ((Ua, ba, Pa), (j, kb)) if i < j else ((Ub, bb, Pb), (i, ka))
                Ol, Tl = sec[lo]["O"][kl], sec[lo]["T"][kl]
                value = value + _dot(Uu, Ol) + bu * (Tl - _cross(Pu, Ol))
            else:
                value = value + sec[i]["own"][tuple(sorted((ka, kb)))]
            M[a][b] = M[b][a] = value
        f = sec[i]["own_force"][ka]
        lower = below[i]
        if lower is not None:
            Fs, Hs = lower["F"], lower["H"]
            f = f + _dot(Ua, Fs) + ba * (Hs - _cross(Pa, Fs))
        force.append(f)
    return M, force
