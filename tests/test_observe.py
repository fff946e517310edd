"""Observation models against an independent reference.

Protects: marker positions and point poses (`jaxsoft.observe`) against a numerical
integration of the tangent angle `theta(s)` (scipy `quad`), with backbone-frame offsets
and the tracker calibration applied by hand; exactness at zero curvature; markers fixed on
the material (fractions of each section, not of the total length); the Jacobian against
finite differences; `Markers.at_arc` and the coverage check's errors; the delayed
sampling `states_at` (exact on cubics, differentiable in the delay).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

import jaxsoft
from jaxsoft.observe import (
    Calibration,
    Joints,
    Markers,
    Pose,
    check_coverage,
    observation_names,
    observe,
    states_at,
)

MODEL = jaxsoft.PCC(n_sections=3)


def reference_pose(q, section, fraction, offset, base=(0.0, 0.0), angle=0.0):
    """`(x, z, theta)` by integrating `[cos theta(s), sin theta(s)]` along the arm (scipy)."""
    n = len(q) // 2
    d, kappa = np.asarray(q[:n]), np.asarray(q[n:])
    starts = np.concatenate([[0.0], np.cumsum(d)[:-1]])
    s_point = starts[section] + fraction * d[section]

    def theta(s):
        i = min(np.searchsorted(np.cumsum(d), s, side="left"), n - 1)
        return np.sum(kappa[:i] * d[:i]) + kappa[i] * (s - starts[i])

    breaks = [b for b in np.cumsum(d) if b < s_point]
    x = quad(lambda s: np.cos(theta(s)), 0.0, s_point, points=breaks, epsabs=1e-14, epsrel=1e-13)[0]
    z = quad(lambda s: np.sin(theta(s)), 0.0, s_point, points=breaks, epsabs=1e-14, epsrel=1e-13)[0]
    th = theta(s_point)
    x += np.cos(th) * offset[0] - np.sin(th) * offset[1]
    z += np.sin(th) * offset[0] + np.cos(th) * offset[1]
    c, s = np.cos(angle), np.sin(angle)
    return np.array([base[0] + c * x - s * z, base[1] + s * x + c * z, th + angle])


def random_q(rng, kappa_max=5.0):
    return np.concatenate([rng.uniform(0.2, 0.5, 3), rng.uniform(-kappa_max, kappa_max, 3)])


@pytest.mark.parametrize("seed", range(4))
def test_markers_and_pose_match_integrated_tangent_angle(seed):
    rng = np.random.default_rng(seed)
    q = random_q(rng)
    section = (0, 1, 1, 2)
    fraction = rng.uniform(0.0, 1.0, 4)
    offset = rng.uniform(-0.03, 0.03, (4, 2))
    base, angle = rng.uniform(-0.5, 0.5, 2), rng.uniform(-np.pi, np.pi)
    markers = Markers.create(section, fraction, offset)
    pose = Pose(fraction=0.3, section=1, name="p")
    calibration = Calibration(jnp.asarray(base), jnp.asarray(angle), jnp.asarray(0.0))
    y = np.asarray(observe(MODEL, jnp.asarray(q), (markers, pose), calibration))
    expected = [
        reference_pose(q, i, lam, off, base, angle)[:2] for i, lam, off in zip(section, fraction, offset)
    ]
    expected.append(reference_pose(q, 1, 0.3, (0.0, 0.0), base, angle))
    np.testing.assert_allclose(y, np.concatenate(expected), rtol=0, atol=1e-12)


def test_exact_at_zero_curvature():
    d = np.array([0.3, 0.35, 0.4])
    q = jnp.asarray(np.concatenate([d, np.zeros(3)]))
    markers = Markers.create((0, 1, 2), (0.5, 0.25, 1.0), [[0.01, 0.02], [0.0, -0.01], [0.0, 0.0]])
    y = np.asarray(observe(MODEL, q, (markers, Pose())))
    arc = np.array([0.15, 0.3 + 0.0875, 1.05])
    expected = [arc[0] + 0.01, 0.02, arc[1], -0.01, arc[2], 0.0, arc[2], 0.0, 0.0]
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-15)  # rounding: a few ulps
    jac = jax.jacfwd(lambda q_: observe(MODEL, q_, (markers,)))(q)
    assert np.all(np.isfinite(jac))


def test_markers_are_fixed_on_the_material():
    """Stretching section 1 moves a marker at fraction 0.5 of section 2 by the stretch
    (a fraction of the total length would not move with it that way)."""
    q = jnp.array([0.3, 0.3, 0.3, 0.0, 0.0, 0.0])
    stretched = q.at[0].add(0.1)
    markers = Markers.create((1,), (0.5,))
    before, after = observe(MODEL, q, (markers,)), observe(MODEL, stretched, (markers,))
    np.testing.assert_allclose(np.asarray(after - before), [0.1, 0.0], atol=1e-15)


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(7)
    q = jnp.asarray(random_q(rng))
    sensors = (Markers.create((0, 1, 2, 2), (0.5, 1.0, 0.3, 1.0), rng.uniform(-0.02, 0.02, (4, 2))), Pose())
    calibration = Calibration(jnp.array([0.1, -0.2]), jnp.asarray(0.4), jnp.asarray(0.0))

    def f(q_):
        return observe(MODEL, q_, sensors, calibration)

    jac = np.asarray(jax.jit(jax.jacfwd(f))(q))
    h = 1e-5
    fd = np.stack(
        [(np.asarray(f(q.at[i].add(h))) - np.asarray(f(q.at[i].add(-h)))) / (2 * h) for i in range(6)], axis=1
    )
    np.testing.assert_allclose(jac, fd, rtol=0, atol=1e-8)


def test_calibration_gradient_and_vmap():
    q = jnp.asarray(np.random.default_rng(3).uniform(0.2, 0.5, 6))
    markers = Markers.create((2,), (1.0,))

    def tip_x(angle):
        return observe(MODEL, q, (markers,), Calibration(jnp.zeros(2), angle, jnp.asarray(0.0)))[0]

    g = jax.grad(tip_x)(0.2)
    fd = (tip_x(0.2 + 1e-6) - tip_x(0.2 - 1e-6)) / 2e-6
    assert abs(g - fd) < 1e-8
    batch = jax.vmap(lambda q_: observe(MODEL, q_, (markers, Joints())))(jnp.stack([q, q]))
    assert batch.shape == (2, 8)
    np.testing.assert_array_equal(np.asarray(batch[:, 2:]), np.asarray(jnp.stack([q, q])))


def test_names():
    sensors = (Markers.create((0, 1), (1.0, 1.0)), Pose())
    assert observation_names(sensors, 2) == ["m1_x", "m1_z", "m2_x", "m2_z", "tip_x", "tip_z", "tip_theta"]


def test_at_arc_and_its_errors():
    markers = Markers.at_arc([0.1, 0.3, 0.5, 1.0], [0.3, 0.3, 0.4])
    assert markers.section == (0, 0, 1, 2)
    np.testing.assert_allclose(np.asarray(markers.fraction), [1 / 3, 1.0, 2 / 3, 1.0])
    with pytest.raises(ValueError, match=r"marker m2 at arc length 1.2 m is beyond the arm \(0 to 1 m\)"):
        Markers.at_arc([0.1, 1.2], [0.3, 0.3, 0.4])
    with pytest.raises(ValueError, match="marker m1 has fraction 1.5"):
        Markers.create((0,), (1.5,))
    with pytest.raises(ValueError, match="marker m2 is on section 4, but the arm has 3 sections"):
        check_coverage((Markers.create((0, 3), (1.0, 1.0)),), 3)


@pytest.mark.parametrize(
    "sensors, message",
    [
        (
            (Markers.create((2, 2), (0.5, 1.0)),),
            r"sections 1..3 carry 4 observed coordinates for their 6 joints",
        ),
        ((Markers.create((0, 1, 1), (1.0, 0.5, 1.0)),), r"sections 3..3 carry 0 observed coordinates"),
        # A marker at fraction 0 of section 3 sits at section 2's end.
        ((Markers.create((0, 1, 2), (1.0, 1.0, 0.0)),), r"sections 3..3 carry 0"),
        ((Pose(),), r"sections 1..3 carry 3 observed coordinates"),
    ],
)
def test_too_few_markers_are_refused(sensors, message):
    with pytest.raises(ValueError, match="each section needs one marker") as error:
        check_coverage(sensors, 3)
    assert error.match(message)


def test_enough_markers_pass():
    check_coverage((Markers.create((0, 1, 2), (1.0, 1.0, 1.0)),), 3)
    check_coverage((Markers.create((1, 2), (0.5, 1.0)), Pose(fraction=0.5, section=0)), 3)


def test_states_at_exact_on_cubics_and_differentiable_in_delay():
    dt, L = 0.01, 50
    t = np.arange(L) * dt
    q = np.stack([t**3 - t, 2 * t**2], axis=1)
    qd = np.stack([3 * t**2 - 1, 4 * t], axis=1)
    when = jnp.array([0.0, 0.123, 0.2555, 0.49])
    got = np.asarray(states_at(when, 0.0, dt, jnp.asarray(q), jnp.asarray(qd)))
    w = np.asarray(when)
    np.testing.assert_allclose(got, np.stack([w**3 - w, 2 * w**2], axis=1), rtol=0, atol=1e-13)

    def at(delay):
        return states_at(when - delay, 0.0, dt, jnp.asarray(q), jnp.asarray(qd))[2, 0]

    # d/d delay of q(t - delay) is -qd(t - delay).
    np.testing.assert_allclose(jax.grad(at)(0.03), -(3 * (0.2555 - 0.03) ** 2 - 1), rtol=1e-10)
