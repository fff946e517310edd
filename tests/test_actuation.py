"""Actuation models (`jaxsoft.actuation`).

Protects: the tendon's generalized force against finite differences of an independently
measured tendon length (a dense polyline along the offset curve of the observation
model); the sign convention (a tendon on the +normal side bends toward positive
curvature) and the static equilibrium `kappa = offset T / kb` of a simulated one-section
arm; chambers as pushing tendons (`p area`); the exact first-order lag of sampled inputs
(a ramp's closed form, scipy on a sine, the identity at lag 0, d/d lag); routing errors.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import jaxsoft
from jaxsoft.actuation import (
    Actuation,
    AxialForce,
    Chamber,
    Channels,
    Couple,
    GeneralizedForces,
    Tendon,
    check_actuators,
    generalized_force,
    lagged,
)
from jaxsoft.observe import point_poses

MODEL = jaxsoft.PCC(n_sections=3)


def polyline_length(q, offset, last_section, points=4001):
    """Length of the curve at `offset` along the normal, base to the end of `last_section`,
    from `points` points per section of the observation model (numpy float64)."""
    total = 0.0
    lam = jnp.linspace(0.0, 1.0, points)
    for i in range(last_section + 1):
        xy = np.asarray(
            point_poses(MODEL, q, (i,) * points, lam, jnp.tile(jnp.array([0.0, offset]), (points, 1)))
        )
        total += np.sum(np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1])))
    return total


@pytest.mark.parametrize("last_section, offset", [(1, 0.02), (2, -0.015)])
def test_tendon_force_is_minus_tension_times_length_gradient(last_section, offset):
    q = jnp.array([0.3, 0.35, 0.4, 1.5, -2.0, 3.0])
    tension = 7.0
    tau = generalized_force(3, q, jnp.array([tension]), (Tendon(jnp.asarray(offset), last_section),))
    length = polyline_length(q, offset, last_section)
    d, kappa = np.asarray(q[:3]), np.asarray(q[3:])
    np.testing.assert_allclose(length, np.sum((d * (1 - offset * kappa))[: last_section + 1]), rtol=1e-7)
    h = 1e-4
    grad = np.array(
        [
            (
                polyline_length(q.at[j].add(h), offset, last_section)
                - polyline_length(q.at[j].add(-h), offset, last_section)
            )
            / (2 * h)
            for j in range(6)
        ]
    )
    np.testing.assert_allclose(np.asarray(tau), -tension * grad, rtol=0, atol=1e-5)
    beyond = [j for j in range(6) if j % 3 > last_section]  # joints of sections past the tendon's end
    assert np.all(np.asarray(tau)[beyond] == 0.0)


def test_chamber_is_a_pushing_tendon():
    q = jnp.array([0.3, 0.35, 0.4, 1.5, -2.0, 3.0])
    chamber = Chamber(jnp.asarray(0.01), jnp.asarray(2e-4), 1, 2)
    tau = generalized_force(3, q, jnp.array([50e3]), (chamber,))
    d, kappa = np.asarray(q[:3]), np.asarray(q[3:])
    expected = 50e3 * 2e-4 * np.concatenate([[0, 1, 1] * (1 - 0.01 * kappa), -0.01 * d * [0, 1, 1]])
    np.testing.assert_allclose(np.asarray(tau), expected, rtol=1e-14)


def test_tendon_bends_the_arm_to_its_static_equilibrium():
    """One section, no gravity, a tension T at offset r: bending balances where
    `kb kappa d = r d T`, i.e. `kappa = r T / kb`; extension where
    `1/2 kb kappa^2 + ke (d - d*) = -(1 - r kappa) T`."""
    model = jaxsoft.PCC(n_sections=1)
    params = jaxsoft.Params(
        mass=[0.1], kb=[0.05], ke=[200.0], rest_length=[0.3], damping=[20.0, 0.005], gravity=0.0
    )
    r, T = 0.02, 5.0
    actuation = Actuation.of(1, (Tendon(jnp.asarray(r), 0),), jnp.full((2, 1), T), dt=10.0)
    traj = jaxsoft.simulate(model, params, jnp.array([0.3, 0.0]), jnp.zeros(2), actuation, dt=1e-3, t1=8.0,
                            save_every=8000)  # fmt: skip
    d, kappa = np.asarray(traj.q[-1])
    np.testing.assert_allclose(kappa, r * T / 0.05, rtol=1e-6)
    np.testing.assert_allclose(0.5 * 0.05 * kappa**2 + 200.0 * (d - 0.3), -(1 - r * kappa) * T, atol=1e-6)
    np.testing.assert_allclose(np.asarray(traj.tau[-1]), [-(1 - r * kappa) * T, r * d * T], rtol=1e-12)


def test_couple_and_axial_force_do_the_work_of_their_angle_and_length():
    """A couple's generalized force is M times the gradient of the tangent-angle change over
    its sections (the angles from the observation model, differentiated by autodiff); an
    axial tension's is f on the lengths of its sections, nothing elsewhere."""
    q = jnp.array([0.3, 0.35, 0.4, 1.5, -2.0, 3.0])

    def turn(q):  # tangent angle at the end of section 3 minus at the start of section 2
        poses = point_poses(MODEL, q, (1, 2), jnp.array([0.0, 1.0]), jnp.zeros((2, 2)))
        return poses[1, 2] - poses[0, 2]

    tau = generalized_force(3, q, jnp.array([0.7, 40.0]), (Couple(1, 2), AxialForce(0, 1)))
    expected = 0.7 * np.asarray(jax.grad(turn)(q)) + 40.0 * np.array([1.0, 1.0, 0, 0, 0, 0])
    np.testing.assert_allclose(np.asarray(tau), expected, rtol=1e-12, atol=1e-12)


def test_a_couple_bends_a_section_to_m_over_kb_and_a_tension_stretches_it_by_f_over_ke():
    """One section, no gravity: the classic beam results `kappa = M / kb` (a pure couple
    bends at constant curvature) and, from the extension equation with the bending energy's
    share, `ke (d - d*) = f + M kappa - kb kappa^2 / 2`."""
    model = jaxsoft.PCC(n_sections=1)
    params = jaxsoft.Params(
        mass=[0.1], kb=[0.05], ke=[200.0], rest_length=[0.3], damping=[20.0, 0.005], gravity=0.0
    )
    M, f = 0.1, 3.0
    actuation = Actuation.of(
        1, (Couple(0, 0), AxialForce(0, 0)), jnp.tile(jnp.array([M, f]), (2, 1)), dt=10.0
    )
    traj = jaxsoft.simulate(model, params, jnp.array([0.3, 0.0]), jnp.zeros(2), actuation, dt=1e-3, t1=8.0,
                            save_every=8000)  # fmt: skip
    d, kappa = np.asarray(traj.q[-1])
    np.testing.assert_allclose(kappa, M / 0.05, rtol=1e-6)
    np.testing.assert_allclose(200.0 * (d - 0.3), f + M * kappa - 0.5 * 0.05 * kappa**2, rtol=1e-6)


def test_lag_is_exact_on_a_ramp_and_the_identity_at_zero():
    dt, lag = 0.002, 0.03
    t = np.arange(200) * dt
    u = jnp.asarray(np.stack([t, np.full_like(t, 3.0)], 1))
    x = np.asarray(lagged(u, dt, jnp.array([lag, lag])))
    np.testing.assert_allclose(x[:, 0], t - lag * (1 - np.exp(-t / lag)), rtol=0, atol=1e-15)
    np.testing.assert_allclose(x[:, 1], 3.0, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(np.asarray(lagged(u, dt, jnp.zeros(2))), np.asarray(u))


def test_lag_matches_scipy_on_a_sampled_sine_and_is_differentiable():
    dt, lag = 0.002, 0.03
    t = np.arange(300) * dt
    u = np.sin(2 * np.pi * 3 * t)
    x = np.asarray(lagged(jnp.asarray(u[:, None]), dt, jnp.array([lag])))[:, 0]
    reference = [u[0]]  # interval by interval: the input is linear within each
    for k in range(t.shape[0] - 1):
        slope = (u[k + 1] - u[k]) / dt
        sol = solve_ivp(lambda s, y, k=k, slope=slope: (u[k] + slope * (s - t[k]) - y) / lag,
                        (t[k], t[k + 1]), [reference[-1]], rtol=1e-12, atol=1e-14)  # fmt: skip
        reference.append(sol.y[0, -1])
    np.testing.assert_allclose(x, reference, rtol=0, atol=1e-9)

    def last(tc):
        return lagged(jnp.asarray(u[:, None]), dt, jnp.asarray(tc)[None])[-1, 0]

    fd = (last(lag + 1e-7) - last(lag - 1e-7)) / 2e-7
    np.testing.assert_allclose(jax.grad(last)(lag), fd, rtol=1e-6)


def test_gain_offset_and_generalized_forces():
    actuators = (GeneralizedForces(),)
    channels = Channels(jnp.full(6, 2.0), jnp.full(6, 0.5), jnp.zeros(6))
    actuation = Actuation.of(3, actuators, jnp.ones((3, 6)), dt=0.01, channels=channels)
    np.testing.assert_allclose(np.asarray(actuation(0.005, jnp.ones(6))), np.full(6, 2.5))


def test_routing_errors():
    with pytest.raises(ValueError, match=r"actuator 1 \(Couple\): first section after its last section"):
        check_actuators((Couple(2, 1),), 3)
    with pytest.raises(ValueError, match=r"actuator 1 \(AxialForce\) is routed through section 4"):
        check_actuators((AxialForce(0, 3),), 3)
    with pytest.raises(
        ValueError, match=r"actuator 2 \(Tendon\) is routed through section 4, but the arm has 3"
    ):
        check_actuators((Tendon(jnp.asarray(0.01), 0), Tendon(jnp.asarray(0.01), 3)), 3)
    with pytest.raises(
        ValueError, match=r"the actuators read 2 input channels, got inputs of shape \(5, 3\)"
    ):
        Actuation.of(
            3, (Tendon(jnp.asarray(0.01), 0), Tendon(jnp.asarray(0.01), 2)), jnp.ones((5, 3)), dt=0.01
        )
