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
