"""The dynamics of both models: fast path against the autodiff oracle, derivatives
against finite differences, JAX transformations, float32, and the power balance.

Protects: `acceleration` (vs `dynamics.acceleration_autodiff`, N = 1, 3),
`potential_forces` and `jax.jacfwd(acceleration)` (vs finite differences), jit / vmap
compatibility (vmap over states and over `Params`; grad: `test_gradients.py`), float32, and the
Coriolis term through `d/dt (K + P) = qd^T (tau - D qd)`.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from random_arms import random_params

import jaxsoft
from jaxsoft.dynamics import acceleration_autodiff

MODELS = {"pcc": jaxsoft.PCC, "paper2007": jaxsoft.Paper2007}
KAPPA_RANGE = {"pcc": 6.0, "paper2007": 3.0}


def random_batch(kind, n, count, seed):
    """`(params, q, qd, tau)`: `count` random states, shape `(count, 2N)`, one Params."""
    rng = np.random.default_rng(seed)
    k = KAPPA_RANGE[kind]
    q = np.concatenate([rng.uniform(0.15, 0.6, (count, n)), rng.uniform(-k, k, (count, n))], axis=1)
    qd = rng.normal(0.0, 1.0, (count, 2 * n))
    tau = rng.normal(0.0, 0.5, (count, 2 * n))
    return random_params(rng, n), jnp.asarray(q), jnp.asarray(qd), jnp.asarray(tau)


def rel(a, b):
    """Norm-wise relative difference `max|a - b| / max|b|`."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def central_difference(f, x, h):
    """Fourth-order central difference of `f` at `x`, one column per component of x."""
    cols = []
    for i in range(x.shape[0]):
        e = jnp.zeros_like(x).at[i].set(h)
        cols.append((-f(x + 2 * e) + 8 * f(x + e) - 8 * f(x - e) + f(x - 2 * e)) / (12 * h))
    return jnp.stack(cols, axis=-1)


# N = 1 has no coupling between sections; N = 3 has every kind of cross-section term (pairs
# and triples of sections; N = 2 and 5 were dropped for the suite's time: 56 s of 100).
@pytest.mark.parametrize("n", [1, 3])
@pytest.mark.parametrize("kind", list(MODELS))
def test_acceleration_matches_autodiff_oracle(kind, n):
    model = MODELS[kind](n_sections=n)
    params, q, qd, tau = random_batch(kind, n, count=4, seed=n)

    def both(q_, qd_, tau_):
        return model.acceleration(params, q_, qd_, tau_), acceleration_autodiff(model, params, q_, qd_, tau_)

    fast, oracle = jax.jit(jax.vmap(both))(q, qd, tau)
    for i in range(q.shape[0]):
        assert rel(fast[i], oracle[i]) <= 1e-10, f"{kind} N={n} at q={q[i]}: {fast[i]} vs {oracle[i]}"


@pytest.mark.parametrize("kind", list(MODELS))
def test_potential_forces_match_finite_differences(kind):
    model = MODELS[kind](n_sections=3)
    params, qs, _, _ = random_batch(kind, 3, count=2, seed=7)
    energies = jax.jit(lambda q: jnp.stack(model.energy_terms(params, q)))
    forces = jax.jit(lambda q: jnp.stack(model.potential_forces(params, q)))
    for q in qs:
        fd = central_difference(energies, q, 1e-4)
        for name, a, e in zip("GBE", forces(q), fd):
            scale = np.max(np.abs(np.asarray(forces(q))))
            assert np.max(np.abs(a - e)) <= 1e-8 * scale, f"{kind} {name} at {q}: {a} vs FD {e}"


@functools.cache
def acceleration_and_jacobian(kind):
    """Jitted `(qdd, d qdd / d[q, qd])` of the 3-section model as functions of
    `(params, y = [q, qd], tau)`, compiled once for the tests below."""
    model = MODELS[kind](n_sections=3)

    def accel(params, y, tau):
        return model.acceleration(params, y[:6], y[6:], tau)

    return jax.jit(accel), jax.jit(jax.jacfwd(accel, argnums=1))


@pytest.mark.parametrize("kind", list(MODELS))
def test_acceleration_jacobian_matches_finite_differences(kind):
    """d qdd / d[q, qd] (what an implicit integrator or a sensitivity analysis uses)."""
    params, qs, qds, taus = random_batch(kind, 3, count=1, seed=8)
    accel, jacobian = acceleration_and_jacobian(kind)
    y = jnp.concatenate([qs[0], qds[0]])
    jac = jacobian(params, y, taus[0])
    fd = central_difference(lambda y_: accel(params, y_, taus[0]), y, 1e-4)
    assert rel(jac, fd) <= 1e-7, f"{kind}: jacfwd vs FD relative difference {rel(jac, fd):.2g}"


@pytest.mark.parametrize("kind", list(MODELS))
def test_acceleration_jacobian_smooth_through_zero(kind):
    """d qdd / d[q, qd] at kappa = 0 is finite and within O(1e-6) of its value at a 1e-6
    offset: no kink, NaN or epsilon bias in the dynamics' derivatives (this involves
    the second derivatives of M through the Coriolis term)."""
    params, _, _, _ = random_batch(kind, 3, count=1, seed=6)
    _, jacobian = acceleration_and_jacobian(kind)
    y0 = jnp.asarray([0.35, 0.30, 0.40, 0.0, 0.0, 0.0, 0.1, -0.2, 0.05, 0.7, -0.4, 0.3])
    offset = jnp.zeros(12).at[3:6].set(jnp.asarray([1e-6, -1e-6, 1e-6]))
    at_zero, near = (
        np.asarray(jacobian(params, y0, jnp.zeros(6))),
        np.asarray(jacobian(params, y0 + offset, jnp.zeros(6))),
    )
    assert np.all(np.isfinite(at_zero)), f"{kind}: d qdd / dq non-finite at kappa = 0"
    err = rel(at_zero, near)
    assert err <= 1e-4, f"{kind}: d qdd / dq jumps by {err:.2g} (relative) between kappa = 0 and 1e-6"


@pytest.mark.parametrize("kind", list(MODELS))
def test_jit_vmap(kind):
    model = MODELS[kind](n_sections=3)
    params, q, qd, tau = random_batch(kind, 3, count=3, seed=9)
    single = jax.jit(model.acceleration)
    expected = np.stack([single(params, q[i], qd[i], tau[i]) for i in range(3)])
    # vmap over states
    batched = jax.jit(jax.vmap(model.acceleration, in_axes=(None, 0, 0, 0)))(params, q, qd, tau)
    np.testing.assert_allclose(batched, expected, rtol=1e-12, atol=1e-12 * np.max(np.abs(expected)))
    # vmap over Params: three parameter sets, one state
    rng = np.random.default_rng(10)
    plist = [random_params(rng, 3) for _ in range(3)]
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *plist)
    over_params = jax.jit(jax.vmap(model.acceleration, in_axes=(0, None, None, None)))(
        stacked, q[0], qd[0], tau[0]
    )
    for i, p in enumerate(plist):
        one = single(p, q[0], qd[0], tau[0])
        np.testing.assert_allclose(over_params[i], one, rtol=1e-12, atol=1e-12 * np.max(np.abs(one)))


@pytest.mark.parametrize("kind", list(MODELS))
def test_float32_close_to_float64(kind):
    model = MODELS[kind](n_sections=3)
    params, q, qd, tau = random_batch(kind, 3, count=3, seed=12)

    def everything(p, q_, qd_, tau_):
        return (
            jnp.stack(model.energy_terms(p, q_)),
            model.mass_matrix(p, q_),
            model.acceleration(p, q_, qd_, tau_),
        )

    f = jax.jit(jax.vmap(everything, in_axes=(None, 0, 0, 0)))
    out64 = f(params, q, qd, tau)
    out32 = f(params.astype(jnp.float32), *(x.astype(jnp.float32) for x in (q, qd, tau)))
    for name, a32, a64 in zip(("energies", "M", "acceleration"), out32, out64):
        assert a32.dtype == jnp.float32, f"{kind} {name} is {a32.dtype} for float32 input"
        assert np.all(np.isfinite(a32)), f"{kind} {name} non-finite in float32"
        for i in range(3):
            assert rel(a32[i], a64[i]) <= 1e-4, f"{kind} {name} float32 vs float64: {rel(a32[i], a64[i]):.2g}"


@pytest.mark.parametrize("n", [3])
@pytest.mark.parametrize("kind", list(MODELS))
def test_power_balance(kind, n):
    """d/dt (K + P) along the motion equals qd^T (tau - D qd): holds only if the
    Coriolis / centripetal term is right (it does no work), independent of the oracle."""
    model = MODELS[kind](n_sections=n)
    params, q, qd, tau = random_batch(kind, n, count=4, seed=13 + n)

    def balance(q_, qd_, tau_):
        qdd = model.acceleration(params, q_, qd_, tau_)

        def energy(y):
            return model.total_energy(params, y[: 2 * n], y[2 * n :])

        y, ydot = jnp.concatenate([q_, qd_]), jnp.concatenate([qd_, qdd])
        # The two parts of dH/dt separately, to set the scale of the cancellation.
        grad = jax.grad(energy)(y)
        power_in = qd_ @ (tau_ - params.damping * qd_)
        return grad @ ydot, power_in, jnp.abs(grad[: 2 * n] @ qd_) + jnp.abs(grad[2 * n :] @ qdd)

    dH, power_in, scale = jax.jit(jax.vmap(balance))(q, qd, tau)
    err = np.abs(np.asarray(dH - power_in)) / np.asarray(scale)
    assert np.all(err <= 1e-11), f"{kind} N={n}: power balance relative error {err}"


def test_float32_node_count_is_below_float32_rounding():
    """The fewer float32 nodes change M and the acceleration by far less than float32's
    own rounding (1e-5 relative): checked in float64 for bends up to pi per section."""
    model = jaxsoft.PCC(3)
    n32 = model.node_count(jnp.float32)
    counts = (model.node_count(jnp.float64), n32, jaxsoft.PCC(3, n_nodes=5).node_count(jnp.float32))
    assert counts == (8, 6, 5)
    fewer = jaxsoft.PCC(3, n_nodes=n32)
    params, q, qd, tau = random_batch("pcc", 3, count=8, seed=21)
    d, kappa = q[:, :3], q[:, 3:]
    q = jnp.concatenate([d, jnp.clip(kappa, -np.pi / d, np.pi / d)], axis=1)
    for f in (lambda m, *x: m.mass_matrix(params, x[0]), lambda m, *x: m.acceleration(params, *x)):
        exact = jax.jit(jax.vmap(lambda *x, f=f: f(model, *x)))(q, qd, tau)
        approx = jax.jit(jax.vmap(lambda *x, f=f: f(fewer, *x)))(q, qd, tau)
        assert rel(approx, exact) <= 1e-7
