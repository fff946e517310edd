"""The Cosserat-log generator's own numerics (`data/make_cosserat.py`): the implicit
Kelvin-Voigt dashpot updates solve their linear systems exactly, and dissipate. Needs numba
(the `cosserat` extra); PyElastica itself is not run here (minutes per log)."""

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("numba")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))

import make_cosserat


def chain(n=9, seed=0):
    rng = np.random.default_rng(seed)
    position = np.zeros((3, n))
    position[0] = np.cumsum(rng.uniform(0.5, 1.0, n))
    position[2] = rng.normal(0, 0.3, n)
    return rng, position, rng.normal(size=(3, n)), rng.uniform(1, 2, n), rng.uniform(0.5, 3, n - 1)


def test_axial_dashpots_solve_the_dense_system():
    _, position, velocity, mass, coef = chain()
    n = mass.size
    matrix = np.zeros((2 * n, 2 * n))
    for i in range(n):
        matrix[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] += mass[i] * np.eye(2)
    for e in range(n - 1):
        t = position[[0, 2], e + 1] - position[[0, 2], e]
        block = coef[e] * np.outer(t, t) / (t @ t)
        for a, b, sign in ((e, e, 1), (e + 1, e + 1, 1), (e, e + 1, -1), (e + 1, e, -1)):
            matrix[2 * a : 2 * a + 2, 2 * b : 2 * b + 2] += sign * block
    rhs = (velocity[[0, 2]] * mass).T.ravel()
    matrix[:2], matrix[:, :2], rhs[:2] = 0.0, 0.0, 0.0  # node 0 clamped
    matrix[:2, :2] = np.eye(2)
    expected = np.linalg.solve(matrix, rhs).reshape(n, 2).T
    out = velocity.copy()
    make_cosserat._axial_dashpots(position, out, mass, coef)
    np.testing.assert_allclose(out[[0, 2]], expected, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(out[1], velocity[1])  # out of plane: untouched
    # dissipative: the kinetic energy does not grow
    assert np.sum(mass * out[[0, 2]] ** 2) < np.sum(mass[1:] * velocity[[0, 2], 1:] ** 2)


def test_bending_dashpots_solve_the_tridiagonal_system():
    rng, _, _, moment, coef = chain(seed=1)
    n = moment.size
    omega = rng.normal(size=(3, n))
    matrix = np.diag(moment)
    for k in range(n - 1):
        matrix[k : k + 2, k : k + 2] += coef[k] * np.array([[1.0, -1.0], [-1.0, 1.0]])
    rhs = moment * omega[1]
    matrix[0], matrix[:, 0], rhs[0] = 0.0, 0.0, 0.0  # element 0 clamped
    matrix[0, 0] = 1.0
    out = omega.copy()
    make_cosserat._bending_dashpots(out, moment, coef)
    np.testing.assert_allclose(out[1], np.linalg.solve(matrix, rhs), rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(out[[0, 2]], omega[[0, 2]])


def test_programs_are_seeded_and_sampled_at_200_hz():
    t = np.arange(2001) / make_cosserat.RATE_HZ
    for name in ("sag", "decay", "steps", "multisine"):
        f, m = make_cosserat.program_inputs(name, t, seed=3)
        again = make_cosserat.program_inputs(name, t, seed=3)
        assert f.shape == m.shape == (t.size, 3)
        np.testing.assert_array_equal(f, again[0])
    f, m = make_cosserat.program_inputs("decay", t, seed=0)
    assert np.all(m[t < make_cosserat.RELEASE_S] > 0) and np.all(m[t >= make_cosserat.RELEASE_S] == 0)
    with pytest.raises(ValueError, match="unknown program 'ramp'"):
        make_cosserat.program_inputs("ramp", t, seed=0)


@pytest.mark.parametrize("split", [1, 2])
def test_marker_sidecars_describe_the_rod_for_three_and_six_sections(split):
    """`--markers`' sidecars read as experiment sidecars: the markers on the arm (the tip
    included), each rod section's tension and couple over its PCC sections, the mass kept."""
    from jaxsoft.actuation import AxialForce, Couple
    from jaxsoft.experiment import actuators_from_meta, sensors_from_meta

    meta = make_cosserat.marker_sidecar(make_cosserat.load_recipe(), split=split)
    n = 3 * split
    (markers,) = sensors_from_meta(meta, n, "test")
    assert len(markers.section) == len(make_cosserat.MARKER_ARC_M) and markers.section[-1] == n - 1
    actuators, _ = actuators_from_meta(meta, n, "test")
    spans = [(split * i, split * i + split - 1) for i in range(3)]
    assert actuators == tuple(AxialForce(*s) for s in spans) + tuple(Couple(*s) for s in spans)
    recipe = make_cosserat.load_recipe()
    assert np.sum(meta["section_mass_kg"]) == pytest.approx(np.sum(recipe["section_mass_kg"]), rel=1e-14)
    assert np.sum(meta["section_lengths_m"]) == pytest.approx(1.1, rel=1e-14)


def bent_rod(samples=3, seed=0):
    """Node positions `(T, 2, 133)` of stretched rods with tangent angle `theta(s) = a s +
    b s^2` at the elements' middles (`s`: rest arc length, m), and `theta` as a function."""
    rng = np.random.default_rng(seed)
    a, b = rng.uniform(-3, 3, (samples, 1)), rng.uniform(-4, 4, (samples, 1))
    h = 1.1 / make_cosserat.N_ELEMENTS
    angle = (
        a * (np.arange(make_cosserat.N_ELEMENTS) + 0.5) * h
        + b * ((np.arange(make_cosserat.N_ELEMENTS) + 0.5) * h) ** 2
    )
    length = h * rng.uniform(0.99, 1.01, angle.shape)
    edge = np.stack([np.cos(angle), np.sin(angle)], 1) * length[:, None]
    xz = np.concatenate([np.zeros((samples, 2, 1)), np.cumsum(edge, -1)], -1)
    return xz, length, lambda s: a * s + b * s**2


def test_split_logs_measure_sub_sections_of_the_rod_sections():
    """`--split 2`: sub-sections of 21, 21, 21, 21, 24, 24 elements, their arc lengths and
    tangent-angle changes / length; lengths sum to their rod section's and their curvatures'
    length-weighted mean is its curvature."""
    recipe = make_cosserat.load_recipe()
    counts = make_cosserat.section_elements(recipe)
    sub = make_cosserat.split_counts(counts, 2)
    assert sub.tolist() == [21, 21, 21, 21, 24, 24]
    xz, length, theta = bent_rod()
    d, kappa = make_cosserat.measure(xz, counts)
    d6, kappa6 = make_cosserat.measure(xz, sub)
    bounds = np.concatenate([[0], np.cumsum(sub)])
    np.testing.assert_allclose(d6, np.add.reduceat(length, bounds[:-1], axis=1), rtol=1e-13)
    s = bounds * 1.1 / make_cosserat.N_ELEMENTS
    np.testing.assert_allclose(kappa6, (theta(s[1:]) - theta(s[:-1])) / d6, atol=5e-3)
    pairs = (xz.shape[0], 3, 2)
    np.testing.assert_allclose(d6.reshape(pairs).sum(-1), d, rtol=1e-14)
    np.testing.assert_allclose((d6 * kappa6).reshape(pairs).sum(-1) / d, kappa, rtol=1e-12, atol=1e-12)
    assert np.ptp(kappa6.reshape(pairs), -1).min() > 0.05  # the halves differ: a real test
    # the 3-section measure is that of one sample at a time (the logs before --split)
    np.testing.assert_array_equal(make_cosserat.measure(xz[1], counts)[1], kappa[1])


def test_split_logs_generalized_forces_are_those_of_the_span_actuators():
    """Each rod section's tension and couple act on its sub-sections as
    `jaxsoft.actuation.AxialForce/Couple` over the span (a 6-section model of the rod)."""
    from jaxsoft.actuation import AxialForce, Couple, generalized_force

    recipe = make_cosserat.load_recipe()
    rng = np.random.default_rng(2)
    xz = bent_rod(seed=2)[0]
    force, couple = rng.normal(0, 300, (3, 3)), rng.normal(0, 2, (3, 3))
    q, tau, q_clean = make_cosserat.joint_log(recipe, "steps", 0, xz, force, couple, split=2)
    assert q.shape == tau.shape == (3, 12)
    spans = [(2 * i, 2 * i + 1) for i in range(3)]
    actuators = tuple(AxialForce(*s) for s in spans) + tuple(Couple(*s) for s in spans)
    for k in range(3):
        expected = generalized_force(6, q_clean[k], np.concatenate([force[k], couple[k]]), actuators)
        np.testing.assert_allclose(tau[k], expected, rtol=1e-12, atol=1e-12)
    noise = recipe["measurement_noise"]
    residual = (q - q_clean) / np.repeat([noise["d_std_m"], noise["kappa_std_per_m"]], 6)
    assert 0.3 < residual.std() < 3
    np.testing.assert_array_equal(make_cosserat.joint_log(recipe, "steps", 0, xz, force, couple)[1][:, :3],
                                  force + couple * make_cosserat.measure(xz, [42, 42, 48])[1])  # fmt: skip


def test_split_sidecar_holds_the_sub_sections_stiffness_and_mass():
    """kb = E I of the parent section, ke = E A / d*_j doubles as d*_j halves, mass splits."""
    recipe = make_cosserat.load_recipe()
    meta = make_cosserat.split_sidecar(make_cosserat.sidecar(recipe, "steps", 10.0, 0, 1.0), 2)
    expected, parent = (
        meta["expected_pcc_stiffness_from_rod_theory"],
        recipe["expected_pcc_stiffness_from_rod_theory"],
    )
    assert meta["n_sections"] == 6 and meta["generator"]["split"] == 2
    np.testing.assert_allclose(expected["kb_Nm2 (=E I)"], np.repeat(parent["kb_Nm2 (=E I)"], 2), rtol=1e-15)
    np.testing.assert_allclose(
        expected["ke_N_per_m (=E A / d*)"], 2 * np.repeat(parent["ke_N_per_m (=E A / d*)"], 2), rtol=1e-14
    )
    np.testing.assert_allclose(expected["rest_length_m"], [0.175, 0.175, 0.175, 0.175, 0.2, 0.2], rtol=1e-14)
    np.testing.assert_allclose(
        meta["section_mass_kg"], np.repeat(recipe["section_mass_kg"], 2) / 2, rtol=1e-14
    )
