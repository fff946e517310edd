"""Closed-form inertia and inertial forces of the PCC arm, from per-section moments.

Complex notation (x + i z), real inner product `<a, b> = Re(conj(a) b)`. Section i
starts at `P_{i-1}` with tangent `R_i = exp(i theta_{i-1})`; its point at label lambda
is `p = P_{i-1} + R_i g(kappa_i, l)`, `l = lambda d_i`, `g = l c(kappa l)`
(`jaxsoft.kinematics`). Its Jacobian columns are

    own section:      dp/dd_i = lambda R_i exp(iu) =: o_d,      dp/dkappa_i = R_i l^2 c'(u) =: o_k
    upstream (j < i): dp/dq_j = U_j + i beta_j (p - P_j),
                      U = R_{j+1}, beta = kappa_j for d_j;  U = R_j d_j^2 c'(x_j), beta = d_j for kappa_j,

and, at qdd = 0, `p'' = P''_{i-1} + R_i [(i alpha - omega^2) g + 2 i omega g' + g'']`
(omega, alpha: angular rate and qdd-free angular acceleration of the section start).

Because the upstream columns are affine in p, `M = sum mu J^T J` and the force
`sum mu J^T (p'' + i g)` need only per-section moments of the node features
`[1, p, o_d, o_k, p'' + i g]`: 31 sums over each section's nodes (one reduction),
then an O(N^2) assembly. No autodiff, no per-node Jacobian matrix, few XLA ops.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxsoft.kinematics import arc_functions


def _mul(a, b):
    return a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0]


def _add(a, b):
    return a[0] + b[0], a[1] + b[1]


def _sub(a, b):
    return a[0] - b[0], a[1] - b[1]


def _scale(s, a):
    return s * a[0], s * a[1]


def _times_i(a):
    return -a[1], a[0]


def _dot(a, b):
    """`<a, b>` for complex numbers stored as (re, im)."""
    return a[0] * b[0] + a[1] * b[1]


def _take(a, index):
    return a[0][index], a[1][index]


# Node feature layout in the per-section Gram matrix.
_ONE, _P, _OD, _OK, _A = 0, 1, 3, 5, 7


def _moment_pairs():
    """Feature pairs (a, b), a <= b, whose moments the assembly reads."""
    pairs = [(_ONE, _ONE), (_ONE, _P), (_ONE, _P + 1)]
    for k in (_OD, _OK, _A):
        pairs += [(_ONE, k), (_ONE, k + 1), (_P, k + 1), (_P + 1, k)]  # sums, and <i p, z>
    pairs += [(_P, _P), (_P + 1, _P + 1)]
    for a in (_OD, _OK):
        for b in (_OD, _OK, _A):
            if a <= b:
                pairs += [(a, b), (a + 1, b + 1)]
    return pairs


_MOMENT_PAIRS = _moment_pairs()


def _sums_below(x):
    """`[sum_{i > c} x_i for c in 0..N-1]` as a list of scalars."""
    out, acc = [], jnp.zeros_like(x[0])
    for i in reversed(range(x.shape[0])):
        out.append(acc)
        acc = acc + x[i]
    return out[::-1]


def _pick(values, index):
    """`values[index]` for a list of scalars and a static integer array (no gather)."""
    index = np.asarray(index)
    if index.ndim == 0:
        return values[int(index)]
    return jnp.stack([_pick(values, row) for row in index])


def inertia_and_forces(q, qd, lam, w, mass, gravity):
    """`M(q)` and `sum_n mu_n J_n^T (a_n + g e_z)` (Coriolis-centripetal plus gravity).

    **Arguments:**
    - `q`, `qd`: shape `(2N,)`; `lam`, `w`: quadrature labels and weights on [0, 1],
      shape `(K,)`; `mass`: section masses `(N,)`, kg; `gravity`: m/s^2.

    **Returns:** `M` shape `(2N, 2N)` (kg, kg m, kg m^2) and the force shape `(2N,)`.
    """
    n = q.shape[-1] // 2
    d, kappa = q[:n], q[n:]
    dd, dkappa = qd[:n], qd[n:]
    labels = jnp.concatenate([lam, jnp.ones((1,), lam.dtype)])  # nodes, then the section end
    ell = d[:, None] * labels[None, :]
    dell = dd[:, None] * labels[None, :]
    f = arc_functions(kappa[:, None] * ell)
    E = (f.cos, f.sin)
    g = _scale(ell, (f.c_re, f.c_im))
    ell2 = ell * ell
    g_k = _scale(ell2, (f.dc_re, f.dc_im))
    g_kk = _scale(ell2 * ell, (f.ddc_re, f.ddc_im))
    dk = dkappa[:, None]
    g_dot = _add(_scale(dk, g_k), _scale(dell, E))
    g_ddot = _add(_scale(dk * dk, g_kk), _times_i(_scale((2.0 * ell * dk + kappa[:, None] * dell) * dell, E)))

    # Section-start frames by a loop over the (few) sections.
    one, zero = jnp.ones_like(d[0]), jnp.zeros_like(d[0])
    R, P, P_acc, omega, alpha = (one, zero), (zero, zero), (zero, zero), zero, zero
    starts = []
    for i in range(n):
        starts.append((R, P, P_acc, omega, alpha))
        end = lambda z: (z[0][i, -1], z[1][i, -1])  # noqa: E731
        local = _add(_add(_mul((-omega * omega, alpha), end(g)), _times_i(_scale(2.0 * omega, end(g_dot)))), end(g_ddot))
        P_acc = _add(P_acc, _mul(R, local))
        P = _add(P, _mul(R, end(g)))
        R = _mul(R, end(E))
        omega = omega + dkappa[i] * d[i] + kappa[i] * dd[i]
        alpha = alpha + 2.0 * dkappa[i] * dd[i]
    column = lambda k, c: jnp.stack([s[k][c] for s in starts])[:, None]  # noqa: E731
    R_s, P_s, Pacc_s = [(column(k, 0), column(k, 1)) for k in range(3)]
    omega_s = jnp.stack([s[3] for s in starts])[:, None]
    alpha_s = jnp.stack([s[4] for s in starts])[:, None]

    # Node features (N, K): position, own-section Jacobian columns, acceleration + gravity.
    nodes = lambda z: (z[0][:, :-1], z[1][:, :-1])  # noqa: E731
    g_n = nodes(g)
    p = _add(P_s, _mul(R_s, g_n))
    o_d = _scale(lam[None, :], _mul(R_s, nodes(E)))
    o_k = _mul(R_s, nodes(g_k))
    inner = _add(_add(_mul((-omega_s * omega_s, alpha_s), g_n), _times_i(_scale(2.0 * omega_s, nodes(g_dot)))), nodes(g_ddot))
    acc = _add(Pacc_s, _mul(R_s, inner))
    mu = mass[:, None] * w[None, :]
    feature = [jnp.ones_like(p[0]), *p, *o_d, *o_k, acc[0], acc[1] + gravity]
    # The moments sum_k mu_k f_a f_b that the assembly below uses, in one reduction.
    pairs = sorted(set(_MOMENT_PAIRS))
    index = {pair: k for k, pair in enumerate(pairs)}
    products = jnp.stack([feature[a] * feature[b] for a, b in pairs], axis=1)  # (N, n_pairs, K)
    moments = jnp.sum(products * mu[:, None, :], axis=-1)
    mom = lambda a, b: moments[:, index[(min(a, b), max(a, b))]]  # noqa: E731
    cplx = lambda k: (mom(_ONE, k), mom(_ONE, k + 1))  # noqa: E731  sum mu z
    inner_mom = lambda a, b: mom(a, b) + mom(a + 1, b + 1)  # noqa: E731  sum mu <z_a, z_b>
    cross_mom = lambda a, b: mom(a, b + 1) - mom(a + 1, b)  # noqa: E731  sum mu <i z_a, z_b>
    m_sec = mom(_ONE, _ONE)
    S = cplx(_P)
    Q = inner_mom(_P, _P)
    O = {"d": cplx(_OD), "k": cplx(_OK)}
    T = {"d": cross_mom(_P, _OD), "k": cross_mom(_P, _OK)}
    F = cplx(_A)
    H = cross_mom(_P, _A)
    own = {(a, b): inner_mom(fa, fb) for a, fa in (("d", _OD), ("k", _OK)) for b, fb in (("d", _OD), ("k", _OK))}
    own_force = {"d": inner_mom(_OD, _A), "k": inner_mom(_OK, _A)}

    # Upstream Jacobian data per joint, joint order [d_1..d_N, kappa_1..kappa_N].
    R_j = (R_s[0][:, 0], R_s[1][:, 0])
    R_next = _mul(R_j, _take(E, (slice(None), -1)))
    P_end = _add((P_s[0][:, 0], P_s[1][:, 0]), _mul(R_j, _take(g, (slice(None), -1))))
    U = (jnp.concatenate([R_next[0], _mul(R_j, _take(g_k, (slice(None), -1)))[0]]),
         jnp.concatenate([R_next[1], _mul(R_j, _take(g_k, (slice(None), -1)))[1]]))
    beta = jnp.concatenate([kappa, d])
    Pj = (jnp.concatenate([P_end[0], P_end[0]]), jnp.concatenate([P_end[1], P_end[1]]))
    section = np.concatenate([np.arange(n), np.arange(n)])
    kind = ["d"] * n + ["k"] * n

    # Upstream-upstream: sums over the sections below both joints (static indices only:
    # gathers would cost more than the arithmetic under vmap).
    c = np.maximum(section[:, None], section[None, :])
    mc, Qc = _pick(_sums_below(m_sec), c), _pick(_sums_below(Q), c)
    Sc = (_pick(_sums_below(S[0]), c), _pick(_sums_below(S[1]), c))
    Uj, Ul = ((U[0][:, None], U[1][:, None]), (U[0][None, :], U[1][None, :]))
    Pjj, Pll = ((Pj[0][:, None], Pj[1][:, None]), (Pj[0][None, :], Pj[1][None, :]))
    bj, bl = beta[:, None], beta[None, :]
    M = (
        mc * _dot(Uj, Ul)
        + bl * _dot(Uj, _times_i(_sub(Sc, _scale(mc, Pll))))
        + bj * _dot(_times_i(_sub(Sc, _scale(mc, Pjj))), Ul)
        + bj * bl * (Qc - _dot(Sc, Pll) - _dot(Pjj, Sc) + mc * _dot(Pjj, Pll))
    )

    # Upstream joint j, own joint l of a lower section: <U_j, O_l> + beta_j (T_l - <i P_j, O_l>).
    O_l = (jnp.concatenate([O["d"][0], O["k"][0]])[None, :], jnp.concatenate([O["d"][1], O["k"][1]])[None, :])
    T_l = jnp.concatenate([T["d"], T["k"]])[None, :]
    cross = _dot(Uj, O_l) + bj * (T_l - _dot(_times_i(Pjj), O_l))
    upstream_of = jnp.asarray(section[:, None] < section[None, :], q.dtype)
    same = jnp.asarray(section[:, None] == section[None, :], q.dtype)
    own_block = jnp.stack(
        [jnp.stack([own[(kind[j], kind[l])][int(section[j])] for l in range(2 * n)]) for j in range(2 * n)]
    )
    M = M + upstream_of * cross + (upstream_of * cross).T + same * own_block

    # Force: sum over lower sections of <U_j, F_i> + beta_j (H_i - <i P_j, F_i>), plus own terms.
    Fs = (_pick(_sums_below(F[0]), section), _pick(_sums_below(F[1]), section))
    Hs = _pick(_sums_below(H), section)
    force = _dot(U, Fs) + beta * (Hs - _dot(_times_i(Pj), Fs))
    force = force + jnp.concatenate([own_force["d"], own_force["k"]])
    return M, force
