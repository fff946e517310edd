"""Kinematic inversion (`jaxsoft.inversion.invert_markers`).

Protects: recovery of q from exact markers (warm-started runs side by side, and
independent frames from a straight start, curled arms included), exactness at zero
curvature, occluded markers masked (the frames they leave undetermined reported, and a
run whose first frames are hidden started cold on its first covered one; a frame the
solve cannot fit not determined either), the reprojection RMSE per marker, the refusal
of too few markers, and shape errors.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsoft
from jaxsoft.inversion import MAX_MISFIT, covered, invert_markers, joint_noise_std, reprojection_rmse
from jaxsoft.observe import Calibration, Markers, Pose, coordinate_sections, observe

MODEL = jaxsoft.PCC(n_sections=3)
REST = np.array([0.35, 0.35, 0.4])
MARKERS = Markers.at_arc([0.15, 0.35, 0.7, 1.1], REST, offset=[[0.0, 0.01]] * 4)
Q0 = jnp.asarray(np.concatenate([REST, np.zeros(3)]))
FRAMES = 64  # one frame count (and the same calibration) for most tests: compiled once
TRACKER = Calibration(jnp.array([0.2, -0.1]), jnp.asarray(0.3), jnp.asarray(0.0))


def trajectory(frames=FRAMES, scale=1.0):
    """A smooth motion, total bends up to about 2 rad (a curled arm)."""
    t = np.linspace(0.0, 10.0, frames)
    d = np.stack([0.35 + 0.02 * np.sin(t), 0.35 + 0.01 * np.cos(t), 0.4 + 0.015 * np.sin(2 * t)], 1)
    kappa = scale * np.stack([2 * np.sin(t), 3 * np.cos(2 * t), -4 * np.sin(3 * t)], 1)
    return np.concatenate([d, kappa], axis=1)


def seen(q, sensors=(MARKERS,), calibration=TRACKER):
    return jax.vmap(lambda q_: observe(MODEL, q_, sensors, calibration))(jnp.asarray(q))


@pytest.mark.parametrize("warm_start, chunks", [(True, 1), (True, 7), (False, 1)])
def test_recovers_q_from_exact_markers(warm_start, chunks):
    q = trajectory(600)
    result = invert_markers(MODEL, seen(q), (MARKERS,), Q0, TRACKER, warm_start=warm_start, chunks=chunks)
    np.testing.assert_allclose(np.asarray(result.q), q, rtol=0, atol=1e-10)
    assert np.nanmax(np.abs(np.asarray(result.residual))) < 1e-10
    assert np.all(np.asarray(result.cond) < 1e4)


def test_exact_at_zero_curvature():
    q = trajectory(scale=0.0)
    result = invert_markers(MODEL, seen(q), (MARKERS,), Q0, TRACKER)
    np.testing.assert_allclose(np.asarray(result.q), q, rtol=0, atol=1e-14)


def test_pose_and_markers_together():
    sensors = (Markers.create((0, 1), (1.0, 1.0)), Pose())
    q = trajectory()
    result = invert_markers(MODEL, seen(q, sensors), sensors, Q0, TRACKER)
    np.testing.assert_allclose(np.asarray(result.q), q, rtol=0, atol=1e-10)


def test_occluded_markers_are_masked():
    """Five markers, one occluded in some frames (NaN): those frames still invert, and the
    residual is NaN exactly where the marker was not seen."""
    markers = Markers.at_arc([0.15, 0.35, 0.55, 0.7, 1.1], REST)
    q = trajectory()
    y = np.asarray(seen(q, (markers,))).copy()
    y[20:40, 4:6] = np.nan  # m3 occluded
    result = invert_markers(MODEL, y, (markers,), Q0, TRACKER)
    np.testing.assert_allclose(np.asarray(result.q), q, rtol=0, atol=1e-10)
    residual = np.asarray(result.residual)
    assert np.array_equal(np.isnan(residual), np.isnan(y))


def test_a_frame_without_enough_markers_reports_rank_deficiency():
    y = np.asarray(seen(trajectory())).copy()
    y[10, 6:8] = np.nan  # the only marker on section 3
    cond = np.asarray(invert_markers(MODEL, y, (MARKERS,), Q0, TRACKER).cond)
    assert not np.isfinite(cond[10]) or cond[10] > 1e8
    assert np.all(cond[np.arange(FRAMES) != 10] < 1e4)


def test_a_run_starts_cold_on_its_first_covered_frame():
    """8 runs of 32 frames of a curled arm whose first two frames are hidden entirely, m4
        (the only marker on section 3) hidden on frames 19-22 and m1, m2 on 40-42: exactly
        those frames are not determined (NaN in `determined_q`), every other frame is exact
    (a run's cold start on a hidden frame would leave the next one straight)."""
    q = trajectory(256)
    y = np.asarray(seen(q)).copy()
    first = np.arange(0, 256, 32)
    y[np.concatenate([first, first + 1])] = np.nan
    y[19:23, 6:8] = np.nan
    y[40:43, 0:4] = np.nan
    result = invert_markers(MODEL, y, (MARKERS,), Q0, TRACKER, chunks=8)
    hidden = np.isnan(y).any(axis=1)
    np.testing.assert_array_equal(np.asarray(result.cond) <= 1e8, ~hidden)
    np.testing.assert_allclose(np.asarray(result.q)[~hidden], q[~hidden], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(result.determined(), ~hidden)
    assert np.isnan(result.determined_q()[hidden]).all()
    assert covered(np.isfinite(y), coordinate_sections((MARKERS,), 3), 3).tolist() == (~hidden).tolist()


def test_a_frame_the_solve_cannot_fit_is_not_determined():
    """A frame whose m2 is 20 cm (200 noise stds) off the others' arm: its RMS weighted
    residual (`misfit`) is above `MAX_MISFIT`, so it is not determined; the others fit."""
    y = np.asarray(seen(trajectory())).copy()
    y[30, 2] += 0.2
    result = invert_markers(MODEL, y, (MARKERS,), Q0, TRACKER, noise_std=np.full(8, 1e-3))
    misfit = np.asarray(result.misfit)
    assert misfit[30] > MAX_MISFIT and np.all(np.delete(misfit, 30) < 1e-6)
    np.testing.assert_array_equal(np.flatnonzero(~result.determined()), [30])


def test_joint_noise_std_is_the_scatter_of_inverted_noisy_frames():
    """Two bends of one arm, each observed 4000 times with 1 mm noise (2 mm on m4's x) and
    inverted: the joints scatter by `joint_noise_std` (the sample std of 4000 draws scatters
    by 1.1 % about the true one: 5 % is 4.5 of its stds); a frame without section 3's
    marker is not determined (inf)."""
    std = np.array([1e-3] * 6 + [2e-3, 1e-3])
    rng = np.random.default_rng(4)
    q = trajectory(4)[[1, 3]]
    weight = np.broadcast_to(1.0 / std, (2, 8))
    predicted = np.asarray(joint_noise_std(MODEL, (MARKERS,), q, weight, TRACKER))
    for frame in range(2):
        clean = np.asarray(seen(np.repeat(q[frame][None], 4000, axis=0)))
        y = clean + rng.normal(size=clean.shape) * std
        start = jnp.asarray(q[frame])
        scatter = np.std(np.asarray(invert_markers(MODEL, y, (MARKERS,), start, TRACKER, noise_std=std).q), 0)
        np.testing.assert_allclose(scatter, predicted[frame], rtol=0.05)
    hidden = np.asarray(weight).copy()
    hidden[0, 6:8] = 0.0
    assert np.all(np.isinf(np.asarray(joint_noise_std(MODEL, (MARKERS,), q, hidden, TRACKER))[0]))


def test_reprojection_rmse_per_marker():
    """Exact data give zero error; with a marker glued 5 mm off its described place, each
    marker's RMSE is the root-mean-square distance between its reprojection at the
    solution and its observation (recomputed here), and the markers on the sections past
    the glued one stay exact (the error stays on section 1, whose two markers share it)."""
    y = np.asarray(seen(trajectory())).copy()
    exact = reprojection_rmse(invert_markers(MODEL, y, (MARKERS,), Q0, TRACKER), (MARKERS,), 3)
    assert set(exact) == {"m1", "m2", "m3", "m4"} and max(exact.values()) < 1e-12
    y[:, 2] += 0.005  # m2_x
    result = invert_markers(MODEL, y, (MARKERS,), Q0, TRACKER)
    rmse = reprojection_rmse(result, (MARKERS,), 3)
    error = (np.asarray(seen(result.q)) - y).reshape(FRAMES, 4, 2)
    expected = np.sqrt(np.mean(np.sum(error**2, axis=2), axis=0))
    np.testing.assert_allclose([rmse[f"m{m}"] for m in range(1, 5)], expected, rtol=1e-10, atol=1e-15)
    assert min(rmse["m1"], rmse["m2"]) > 5e-4 and max(rmse["m3"], rmse["m4"]) < 1e-9


def test_too_few_markers_are_refused():
    markers = Markers.create((0, 0, 2), (0.5, 1.0, 1.0))  # none on section 2
    with pytest.raises(ValueError, match=r"each section needs one marker .* sections 2..3 carry 2 observed"):
        invert_markers(MODEL, np.zeros((5, 6)), (markers,), Q0)


def test_shape_errors():
    with pytest.raises(ValueError, match=r"expected observations \(F, 8\)"):
        invert_markers(MODEL, np.zeros((5, 6)), (MARKERS,), Q0)
    with pytest.raises(ValueError, match=r"q0 must have shape \(6,\)"):
        invert_markers(MODEL, np.zeros((5, 8)), (MARKERS,), Q0[:4])
