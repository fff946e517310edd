"""Small dense solves written as elementwise arithmetic (no LAPACK calls).

XLA's CPU runtime charges about a microsecond per LAPACK custom call and per
separate kernel, which dominates a 6 x 6 solve. For a 2N x 2N symmetric
positive-definite matrix with N <= 3 we solve by block elimination on its N x N
blocks, each inverted by its adjugate: only multiplies, adds and two divisions,
which XLA fuses into a few kernels. Larger systems use a Cholesky solve.
`solve_spd_unrolled` is an LDL^T solve on lists of scalars, for scalar programs.
"""

import jax.numpy as jnp
import jax.scipy.linalg as jsl


def _matmul(A, B):
    """A @ B for tiny matrices as a sum of outer products (fuses; no dot kernel)."""
    out = A[..., :, 0:1] * B[..., 0:1, :]
    for k in range(1, A.shape[-1]):
        out = out + A[..., :, k : k + 1] * B[..., k : k + 1, :]
    return out


def small_inverse(A):
    """Inverse of a 1 x 1, 2 x 2 or 3 x 3 matrix by its adjugate."""
    n = A.shape[-1]
    if n == 1:
        return 1.0 / A
    if n == 2:
        a, b, c, d = A[..., 0, 0], A[..., 0, 1], A[..., 1, 0], A[..., 1, 1]
        adj = jnp.stack([jnp.stack([d, -b], -1), jnp.stack([-c, a], -1)], -2)
        return adj / (a * d - b * c)[..., None, None]
    if n == 3:
        r0, r1, r2 = A[..., 0, :], A[..., 1, :], A[..., 2, :]
        cols = [jnp.cross(r1, r2), jnp.cross(r2, r0), jnp.cross(r0, r1)]
        det = jnp.sum(r0 * cols[0], axis=-1)
        return jnp.stack(cols, axis=-1) / det[..., None, None]
    raise ValueError(f"small_inverse handles n <= 3, got {n}")


def solve_spd(M, rhs):
    """Solve `M x = rhs` for a symmetric positive-definite `M`, shape `(2N, 2N)`."""
    size = M.shape[-1]
    half = size // 2
    if size % 2 or half > 3:
        return jsl.cho_solve(jsl.cho_factor(M), rhs)
    A, B, C = M[:half, :half], M[:half, half:], M[half:, half:]
    f, h = rhs[:half, None], rhs[half:, None]
    A_inv = small_inverse(A)
    Y = _matmul(A_inv, B)
    y_f = _matmul(A_inv, f)
    S = C - _matmul(B.T, Y)
    x2 = _matmul(small_inverse(S), h - _matmul(B.T, y_f))
    x1 = y_f - _matmul(Y, x2)
    return jnp.concatenate([x1[:, 0], x2[:, 0]])


def solve_spd_unrolled(M, rhs):
    """Solve `M x = rhs` by an unrolled LDL^T factorisation (no pivoting: M is SPD).

    **Arguments:** `M` nested lists `(n, n)` and `rhs` a list `(n,)` of scalars of one
    batch shape. **Returns:** the list `x`.
    """
    n = len(rhs)
    L = [[None] * n for _ in range(n)]  # unit lower triangle
    LD = [[None] * n for _ in range(n)]  # L D
    D_inv = [None] * n
    for j in range(n):
        Dj = M[j][j]
        for k in range(j):
            Dj = Dj - LD[j][k] * L[j][k]
        D_inv[j] = 1.0 / Dj
        for i in range(j + 1, n):
            v = M[i][j]
            for k in range(j):
                v = v - LD[i][k] * L[j][k]
            LD[i][j] = v
            L[i][j] = v * D_inv[j]
    y = []
    for i in range(n):
        v = rhs[i]
        for k in range(i):
            v = v - L[i][k] * y[k]
        y.append(v)
    x = [None] * n
    for i in reversed(range(n)):
        v = y[i] * D_inv[i]
        for k in range(i + 1, n):
            v = v - L[k][i] * x[k]
        x[i] = v
    return x
