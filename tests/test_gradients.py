"""Derivatives of the PCC dynamics, and the generic node path.

Protects: reverse mode (`jax.grad`) of `PCC.acceleration` with respect to q, qd, tau and
every `Params` field against fourth-order finite differences and against forward mode
(`jax.jacfwd`, which the identification uses); the same for the batched scalar program
(`acceleration_parts`), also under `jax.vmap` (gradients through `simulate` are tested in
test_integrate.py and test_batched_layout.py); and that `dynamics.node_acceleration`
runs the generic node-quadrature path, not the closed form a model overrides
`dynamics_terms` with (what `benchmarks/bench_dynamics.py`'s "node autodiff" row
measures).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from random_arms import random_params

import jaxsoft
from jaxsoft.dynamics import node_acceleration

FIELDS = ("mass", "kb", "ke", "rest_length", "damping", "gravity")


def random_state(seed, n=3):
    rng = np.random.default_rng(seed)
    q = np.concatenate([rng.uniform(0.2, 0.5, n), rng.uniform(-5.0, 5.0, n)])
    # one section near zero curvature, where the arc functions switch to their series
    q[n] = 0.3
    return (
        random_params(rng, n),
        jnp.asarray(q),
        jnp.asarray(rng.normal(0.0, 1.0, 2 * n)),
        jnp.asarray(rng.normal(0.0, 0.5, 2 * n)),
    )


def rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def central_difference(f, x, h):
    """Fourth-order central difference of scalar `f` at array `x` (any shape), shape of x."""
    x = jnp.asarray(x)
    flat = x.reshape(-1)
    out = []
    for i in range(flat.shape[0]):
        e = jnp.zeros_like(flat).at[i].set(h * max(1.0, abs(float(flat[i])))).reshape(x.shape)
        step = float(e.reshape(-1)[i])
        out.append((-f(x + 2 * e) + 8 * f(x + e) - 8 * f(x - e) + f(x - 2 * e)) / (12 * step))
    return jnp.stack(out).reshape(x.shape)


def layouts(model):
    """`acceleration` as an array function, and the scalar program stacked back."""
    return {
        "array": model.acceleration,
        "scalar program": lambda p, q, qd, tau: jnp.stack(
            model.acceleration_parts(p, list(q), list(qd), list(tau))
        ),
    }


# The scalar program's reverse mode compiles for 13 s at N = 2 and 107 s at N = 3 (this
# 2-core CPU, 2026-12-20): N = 2 has every cross-section term of its code.
@pytest.mark.parametrize("layout, n", [("array", 3), ("scalar program", 2)])
def test_acceleration_gradient_matches_finite_differences(layout, n):
    """`jax.grad` of `w . qdd` w.r.t. q, qd, tau and every Params field, against FD."""
    model = jaxsoft.PCC(n)
    params, q, qd, tau = random_state(1, n)
    accel = layouts(model)[layout]
    weights = jnp.asarray(np.random.default_rng(2).normal(size=2 * n))

    def loss(p, q_, qd_, tau_):
        return jnp.dot(weights, accel(p, q_, qd_, tau_))

    grads = jax.jit(jax.grad(loss, argnums=(0, 1, 2, 3)))(params, q, qd, tau)
    f = jax.jit(loss)
    for name, g, fd in zip(
        ("q", "qd", "tau"),
        grads[1:],
        (
            central_difference(lambda x: f(params, x, qd, tau), q, 1e-4),
            central_difference(lambda x: f(params, q, x, tau), qd, 1e-4),
            central_difference(lambda x: f(params, q, qd, x), tau, 1e-4),
        ),
    ):
        assert rel(g, fd) <= 1e-8, f"{layout}: d/d{name} {g} vs FD {fd}"
    for field in FIELDS:
        value = getattr(params, field)
        fd = central_difference(
            lambda x, field=field: f(params.replace(**{field: x}), q, qd, tau), value, 1e-4
        )
        g = getattr(grads[0], field)
        assert rel(g, fd) <= 1e-8, f"{layout}: d/d{field} {g} vs FD {fd}"


def test_reverse_mode_matches_forward_mode():
    """`jax.jacrev` and `jax.jacfwd` of qdd agree to rounding under `jax.vmap` over states:
    w.r.t. [q, qd] in the array layout, w.r.t. kb in the scalar program, at N = 2 (see above;
    one compile each: the array layout's at N = 3 took 30 s of the test's 57)."""
    for layout, n, argnum in (("array", 2, 1), ("scalar program", 2, 0)):
        accel = layouts(jaxsoft.PCC(n))[layout]
        states = [random_state(seed, n) for seed in (3, 4)]
        params = states[0][0]
        y = jnp.stack([jnp.concatenate([s[1], s[2]]) for s in states])
        tau = jnp.stack([s[3] for s in states])

        def f(kb, y_, tau_, accel=accel, params=params, n=n):
            return accel(params.replace(kb=kb), y_[: 2 * n], y_[2 * n :], tau_)

        rev = jax.jit(jax.vmap(jax.jacrev(f, argnum), in_axes=(None, 0, 0)))(params.kb, y, tau)
        fwd = jax.jit(jax.vmap(jax.jacfwd(f, argnum), in_axes=(None, 0, 0)))(params.kb, y, tau)
        assert rel(rev, fwd) <= 1e-12, f"{layout}, argument {argnum}: reverse vs forward {rel(rev, fwd):.2g}"


def test_node_acceleration_runs_the_node_path():
    """`node_acceleration` never calls the model's `dynamics_terms` (PCC's closed form) and
    agrees with it to quadrature accuracy."""

    @dataclasses.dataclass(frozen=True)
    class NoClosedForm(jaxsoft.PCC):
        def dynamics_terms(self, params, q, qd):
            raise AssertionError("the closed form was called")

    params, q, qd, tau = random_state(6)
    generic = jax.jit(lambda *a: node_acceleration(NoClosedForm(3), *a))(params, q, qd, tau)
    closed = jax.jit(jaxsoft.PCC(3).acceleration)(params, q, qd, tau)
    assert rel(generic, closed) <= 1e-10, f"node path {generic} vs closed form {closed}"
    with pytest.raises(ValueError, match="joint vectors"):
        node_acceleration(jaxsoft.PCC(3), params, q[:4], qd, tau)
