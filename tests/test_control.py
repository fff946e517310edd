"""Input signals (values against closed forms and scipy) and the computed-torque law
(exact feedback linearisation: the plant's acceleration is the commanded one)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.signal import chirp as scipy_chirp

from jaxsoft import PCC, Params
from jaxsoft.control import (
    ComputedTorque,
    add,
    chirp,
    multisine,
    on_joint,
    reference_derivatives,
    sinusoid,
    stack,
    step,
)

T = jnp.linspace(0.0, 4.0, 41)


def test_signal_values():
    np.testing.assert_allclose(
        jax.vmap(sinusoid(2.0, 0.5, phase=0.3, offset=1.0))(T), 1 + 2 * np.sin(4 * np.pi * T + 0.3)
    )
    np.testing.assert_allclose(jax.vmap(step(3.0, 1.0, offset=-1.0))(T), np.where(T >= 1.0, 2.0, -1.0))
    expected = 0.5 * np.sin(2 * np.pi * 1.0 * T) + 0.2 * np.sin(2 * np.pi * 3.0 * T + 1.0)
    np.testing.assert_allclose(
        jax.vmap(multisine([0.5, 0.2], [1.0, 3.0], [0.0, 1.0]))(T), expected, atol=1e-12
    )


def test_chirp_matches_scipy_and_is_zero_outside_the_sweep():
    c = jax.vmap(chirp(0.7, 0.5, 4.0, duration=3.0, t_start=0.5))(T)
    u = np.asarray(T) - 0.5
    inside = (u >= 0) & (u <= 3.0)
    ref = 0.7 * scipy_chirp(u, f0=0.5, t1=3.0, f1=4.0, method="linear", phi=-90)
    np.testing.assert_allclose(np.asarray(c)[inside], ref[inside], atol=1e-12)
    assert np.all(np.asarray(c)[~inside] == 0)


def test_composition_places_and_adds_signals():
    tau = add(
        on_joint(sinusoid(1.0, 2.0), 3, 4),
        on_joint(step(2.0), 0, 4),
        stack([None, step(5.0), None, step(1.0)]),
    )
    np.testing.assert_allclose(tau(0.5, None, None), [2.0, 5.0, 0.0, 1.0 + np.sin(np.pi / 2)], atol=1e-12)
    assert jax.jit(tau)(0.5).shape == (4,)
    with pytest.raises(ValueError, match="joint must be in 0..3"):
        on_joint(step(1.0), 4, 4)
    with pytest.raises(ValueError, match="period must be positive"):
        sinusoid(1.0, 0.0)
    with pytest.raises(ValueError, match="one value each per tone"):
        multisine([1.0, 2.0], [1.0])


def desired(t):
    s = jnp.sin(2 * jnp.pi * t)
    return jnp.stack([0.5 + 0.01 * s, 0.55 + 0 * s, 1.0 + 0.2 * s, -0.5 + 0.1 * t**2])


def desired_with_rates(t):
    w = 2 * jnp.pi
    s, c = jnp.sin(w * t), jnp.cos(w * t)
    q = desired(t)
    qd = jnp.stack([0.01 * w * c, 0 * c, 0.2 * w * c, 0.2 * t])
    qdd = jnp.stack([-0.01 * w * w * s, 0 * s, -0.2 * w * w * s, 0.2 + 0 * s])
    return q, qd, qdd


def test_reference_rates_by_autodiff_match_the_analytic_ones():
    for t in (0.0, 0.37, 1.2):
        for got, want in zip(reference_derivatives(desired, t), desired_with_rates(t)):
            np.testing.assert_allclose(got, want, atol=1e-12)


@pytest.mark.parametrize("gains", ["scalar", "diagonal", "matrix"])
def test_computed_torque_linearises_the_plant_exactly(gains):
    """With the controller's model equal to the plant (PCC, gravity, damping),
    M^-1 (tau - N) = qdd_d + Kv e' + Kp e at any state: eq. (36)."""
    model = PCC(2)
    params = Params.soft_arm(2)
    rng = np.random.default_rng(0)
    K = rng.normal(size=(4, 4))
    Kp = {
        "scalar": 100.0,
        "diagonal": jnp.array([100.0, 50.0, 80.0, 120.0]),
        "matrix": 100 * jnp.eye(4) + K @ K.T,
    }[gains]
    Kv = {"scalar": 1.0, "diagonal": jnp.array([1.0, 2.0, 3.0, 4.0]), "matrix": jnp.eye(4) + 0.1 * K}[gains]
    controller = ComputedTorque(model, params, desired, Kp, Kv)
    apply = lambda g, e: g @ e if jnp.ndim(g) == 2 else g * e
    for _ in range(3):
        t = float(rng.uniform(0, 2))
        q = jnp.asarray(np.concatenate([rng.uniform(0.4, 0.6, 2), rng.normal(size=2)]))
        qd = jnp.asarray(rng.normal(size=4))
        qdd = model.acceleration(params, q, qd, jax.jit(controller)(t, q, qd))
        q_d, qd_d, qdd_d = desired_with_rates(t)
        np.testing.assert_allclose(
            qdd, qdd_d + apply(Kv, qd_d - qd) + apply(Kp, q_d - q), rtol=1e-9, atol=1e-9
        )
    triple = ComputedTorque(model, params, desired_with_rates, Kp, Kv)
    np.testing.assert_allclose(triple(0.3, q, qd), controller(0.3, q, qd), rtol=1e-12, atol=1e-12)


def test_computed_torque_is_a_pytree_over_params_and_gains():
    model, params = PCC(1), Params.soft_arm(1)
    controller = ComputedTorque(model, params, lambda t: jnp.array([1.1, 0.2]) + 0 * t, 100.0, 1.0)
    leaves = jax.tree_util.tree_leaves(controller)
    assert len(leaves) == len(jax.tree_util.tree_leaves(params)) + 2
    doubled = jax.tree_util.tree_map(lambda x: 2 * x, controller)
    assert float(doubled.Kp) == 200.0
    q, qd = jnp.array([1.0, 0.1]), jnp.zeros(2)
    taus = jax.vmap(lambda kp: ComputedTorque(model, params, controller.desired, kp, 1.0)(0.0, q, qd))(
        jnp.array([1.0, 2.0])
    )
    assert taus.shape == (2, 2)
    with pytest.raises(ValueError, match=r"Kp must be a scalar, \(2,\) or \(2, 2\)"):
        ComputedTorque(model, params, controller.desired, jnp.ones(3), 1.0)
