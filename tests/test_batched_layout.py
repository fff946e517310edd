"""The batched (scalar-program) layout: `acceleration_parts` and `simulate(..., batched=True)`
give the array layout's results to rounding, statuses and gradients included."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsoft import PCC, Paper2007, Params, simulate
from jaxsoft.control import multisine, on_joint
from jaxsoft.integrate import OK


def random_state(rng, n):
    q = jnp.asarray(np.r_[0.3 + 0.05 * rng.random(n), rng.normal(0.0, 3.0, n)])
    return q, jnp.asarray(rng.normal(0.0, 1.0, 2 * n)), jnp.asarray(rng.normal(0.0, 1.0, 2 * n))


# N = 3 has every cross-section term of the scalar program (PCC(5) compiled for 12-20 s).
@pytest.mark.parametrize("model", [PCC(1), PCC(2), PCC(3), Paper2007(3)], ids=repr)
def test_acceleration_parts_matches_acceleration(model):
    """Scalar program vs the array program, float64, curved and straight sections."""
    n = model.n_sections
    params = Params.soft_arm(n)
    rng = np.random.default_rng(n)
    array = jax.jit(model.acceleration)  # each compiled once: faster than op by op
    scalar = jax.jit(lambda *x: jnp.stack(model.acceleration_parts(params, *(list(v) for v in x))))
    for straight in (False, True):
        q, qd, tau = random_state(rng, n)
        if straight:
            q = q.at[n:].set(0.0)
        a = array(params, q, qd, tau)
        np.testing.assert_allclose(
            np.asarray(scalar(q, qd, tau)), np.asarray(a), rtol=1e-11, atol=1e-11 * float(jnp.max(jnp.abs(a)))
        )


def test_acceleration_parts_rejects_wrong_sizes():
    model, params = PCC(3), Params.soft_arm(3)
    q = [jnp.asarray(0.3)] * 6
    with pytest.raises(ValueError, match="lists of 6 scalars"):
        model.acceleration_parts(params, q[:5], q, q)
    with pytest.raises(ValueError, match="lists of 6 scalars"):
        model.acceleration_parts(params, q, q[:-1] + [jnp.zeros(2)], q)


def _batch(n, size):
    params = Params.soft_arm(n)
    q0 = jnp.concatenate([params.rest_length, jnp.linspace(0.5, 1.5, n)])
    scale = jnp.linspace(0.5, 2.0, size)
    return params, q0, scale


def test_batched_simulate_matches_array_layout_with_statuses():
    """vmap over stiffness scales, one of them unstable: same samples and same statuses."""
    n, model = 2, PCC(2)
    params, q0, scale = _batch(n, 4)
    scale = scale.at[-1].set(1e5)  # far too stiff for dt: diverges
    inputs = on_joint(multisine([0.05, 0.02], [1.0, 3.0]), 2 * n - 1, 2 * n)

    def run(s, batched):
        p = params.replace(kb=params.kb * s, ke=params.ke * s)
        return simulate(
            model, p, q0, jnp.zeros(2 * n), inputs, dt=2e-3, t1=0.2, save_every=5, batched=batched
        )

    array, scalar = (jax.jit(jax.vmap(lambda s, b=b: run(s, b)))(scale) for b in (False, True))
    assert [int(c) for c in array.status.code[:-1]] == [OK] * 3 and int(array.status.code[-1]) != OK
    np.testing.assert_array_equal(np.asarray(scalar.status.code), np.asarray(array.status.code))
    np.testing.assert_array_equal(np.asarray(scalar.status.step), np.asarray(array.status.step))
    np.testing.assert_allclose(np.asarray(scalar.q[:-1]), np.asarray(array.q[:-1]), rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(
        np.asarray(scalar.tau[:-1]), np.asarray(array.tau[:-1]), rtol=1e-11, atol=1e-12
    )


def test_batched_simulate_gradient_matches_array_layout():
    """Reverse mode through the vmapped batched rollout equals the array layout's."""
    n, model = 1, PCC(1)
    params, q0, scale = _batch(n, 3)

    def loss(kb, batched):
        def one(s):
            traj = simulate(
                model, params.replace(kb=kb * s), q0, jnp.zeros(2 * n), dt=2e-3, t1=0.1, batched=batched
            )
            return jnp.sum(traj.q[:, n:] ** 2)

        return jnp.sum(jax.vmap(one)(scale))

    grads = [jax.jit(jax.grad(lambda kb, b=b: loss(kb, b)))(params.kb) for b in (False, True)]
    assert float(jnp.max(jnp.abs(grads[0]))) > 0
    np.testing.assert_allclose(np.asarray(grads[1]), np.asarray(grads[0]), rtol=1e-10)


@pytest.mark.parametrize("batched", [False, True], ids=["array", "batched"])
def test_rk4_stages_as_a_scan_equal_the_unrolled_stages(batched):
    """`rk4_step(..., scan_stages=True)` is the same step, in both state layouts."""
    from jaxsoft.integrate import rk4_step

    model, params = PCC(2), Params.soft_arm(2)
    q, qd, _ = random_state(np.random.default_rng(7), 2)
    y = jnp.concatenate([q, qd])
    y = [y[j] for j in range(8)] if batched else y
    tau_fn = lambda t, q_, qd_: jnp.sin(3.0 * t) * jnp.ones(4)
    steps = [
        jax.jit(lambda y_, s=s: rk4_step(model, params, y_, 0.1, 2e-3, tau_fn, scan_stages=s))(y)
        for s in (False, True)
    ]
    unrolled, scanned = (np.stack(v) if batched else np.asarray(v) for v in steps)
    assert np.max(np.abs(unrolled - np.asarray(jnp.stack(y) if batched else y))) > 1e-6  # the step moves
    np.testing.assert_allclose(scanned, unrolled, rtol=1e-13, atol=1e-14)


def test_batched_layout_stores_the_input_once():
    """The input reaches `acceleration_parts` divided by a runtime 1 (`kinematics.stored`): else
    XLA re-evaluates it inside every consumer of the scalar program (2.7x for a sinusoid, issue 14)."""
    from jaxsoft.integrate import _rhs

    class Echo(PCC):  # returns the forces it receives as the accelerations
        def acceleration_parts(self, params, q, qd, tau):
            return list(tau)

    tau_fn = lambda t, q, qd: jnp.stack([jnp.sin(t * q[0]), jnp.cos(t)])
    f = _rhs(Echo(1), Params.soft_arm(1), tau_fn, 2)
    closed = jax.make_jaxpr(lambda t, y: f(t, [y[j] for j in range(4)]))(0.1, jnp.ones(4))
    producer = {v: eqn.primitive.name for eqn in closed.jaxpr.eqns for v in eqn.outvars}
    assert [producer[v] for v in closed.jaxpr.outvars[2:]] == ["div", "div"]
    t, y = 0.1, jnp.asarray([0.3, 2.0, 0.5, -1.0])
    np.testing.assert_array_equal(
        np.asarray(f(t, [y[j] for j in range(4)])[2:]), np.asarray(tau_fn(t, y[:2], y[2:]))
    )
