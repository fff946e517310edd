"""Gauss-Newton uncertainty (`identify/uncertainty.py`) against linear least squares in closed form.

Written against bugs that once passed every other test (issue 15); each test names the
bug it catches, and was checked by putting the bug in by hand: it fails with the bug and
passes without. Fast, so that the mutation run (`benchmarks/mutation.py`) can run it for
every mutant.
"""

import re

import numpy as np
import pytest

from jaxsoft.identify import uncertainty

# -- uncertainty: a linear least-squares problem whose covariance is known in closed form --


def linear_problem(n=60, n_theta=3, n_nuisance=0, seed=0):
    """`(J, y)`: residual `y - J x` linear in `x = [theta, nuisance]`, so the Gauss-Newton
    matrix is `J^T J` and the covariance of `theta` is `s^2 [(J^T J)^-1]_tt`, `s^2 = cost / dof`."""
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(n, n_theta + n_nuisance))
    x = rng.normal(size=n_theta + n_nuisance) * 0.3
    return J, J @ x + 0.05 * rng.normal(size=n)


def least_squares(J, y):
    x = np.linalg.lstsq(J, y, rcond=None)[0]
    return x, float(np.sum((y - J @ x) ** 2))


LABELS = ["kb[1]", "ke[1]", "rest_length[1]"]


@pytest.mark.parametrize("n_nuisance", [0, 4])
def test_covariance_is_the_closed_form_of_linear_least_squares(n_nuisance):
    """Catches: the covariance not scaled by chi^2/dof, a wrong dof, and a sign error in
    the Schur complement that eliminates the nuisance unknowns."""
    J, y = linear_problem(n_nuisance=n_nuisance)
    x, cost = least_squares(J, y)
    theta, H = x[:3], J.T @ J
    dof = J.shape[0] - J.shape[1]
    expected = cost / dof * np.linalg.inv(H)[:3, :3]
    stats = uncertainty.summarize(theta, H, cost, J.shape[0], LABELS)
    assert stats.dof == dof
    np.testing.assert_allclose(stats.residual_variance, cost / dof, rtol=1e-12)
    np.testing.assert_allclose(stats.covariance_log, expected, rtol=1e-9, atol=1e-15)
    std_log = np.sqrt(np.diag(expected))
    value = np.exp(theta)
    np.testing.assert_allclose(stats.value, value, rtol=1e-12)
    np.testing.assert_allclose(stats.std_error, value * std_log, rtol=1e-9)  # delta method
    np.testing.assert_allclose(stats.ci95_low, np.exp(theta - 1.959963984540054 * std_log), rtol=1e-9)
    np.testing.assert_allclose(stats.ci95_high, np.exp(theta + 1.959963984540054 * std_log), rtol=1e-9)
    np.testing.assert_allclose(stats.correlation, expected / np.outer(std_log, std_log), rtol=1e-9)
    np.testing.assert_allclose(np.diag(stats.correlation), 1.0, rtol=1e-12)
    assert stats.warnings == []


def test_covariance_scales_with_the_residual_variance():
    """The same information with 4x the cost (residuals twice as large as the weights
    assume): the covariance is 4x, the standard errors 2x."""
    J, y = linear_problem()
    x, cost = least_squares(J, y)
    one = uncertainty.summarize(x, J.T @ J, cost, J.shape[0], LABELS)
    four = uncertainty.summarize(x, J.T @ J, 4 * cost, J.shape[0], LABELS)
    np.testing.assert_allclose(four.covariance_log, 4 * one.covariance_log, rtol=1e-12)
    np.testing.assert_allclose(four.std_error, 2 * one.std_error, rtol=1e-12)


def test_degenerate_information_warns_and_names_the_combination():
    """Two unknowns that enter only through their sum: one warning naming both, with signs."""
    J, y = linear_problem()
    J[:, 1] = J[:, 0]
    x, cost = least_squares(J, y)
    stats = uncertainty.summarize(x, J.T @ J, cost, J.shape[0], LABELS)
    identifiability = [w for w in stats.warnings if w.startswith("not identifiable")]
    assert len(identifiability) == 1, stats.warnings
    assert "kb[1]" in identifiability[0] and "ke[1]" in identifiability[0]
    assert "rest_length[1]" not in identifiability[0]
    signs = {identifiability[0].split(f"{label}")[0][-1] for label in ("kb[1]", "ke[1]")}
    assert signs == {"+", "-"}, identifiability  # the undetermined direction is kb - ke


def test_identifiability_warning_gives_the_scaled_eigenvalue():
    """Scaled information `[[1, r, 0], [r, 1, 0], [0, 0, 1]]`: eigenvalues `1 - r`, 1, `1 + r`;
    the warning quotes `(1 - r) / (1 + r)`, relative to the largest."""
    r = 1.0 - 2e-9
    stats = uncertainty.summarize(np.zeros(3), block_information(2e-9), 10.0, 13, LABELS)
    assert len(stats.warnings) == 1, stats.warnings
    assert stats.warnings[0].endswith(f"in log-space (scaled eigenvalue {(1 - r) / (1 + r):.1e})")


def block_information(gap, scale=(2.0, 3.0, 4.0)):
    """Information whose scaled form is `[[1, r, 0], [r, 1, 0], [0, 0, 1]]`, `r = 1 - gap`:
    eigenvalues `gap`, 1 and `2 - gap`; `scale`: square roots of its diagonal."""
    r = 1.0 - gap
    return np.array([[1.0, r, 0.0], [r, 1.0, 0.0], [0.0, 0.0, 1.0]]) * np.outer(scale, scale)


@pytest.mark.parametrize("scale", [(2.0, 3.0, 4.0), (2e-4, 3e-4, 4e2)])
@pytest.mark.parametrize("gap, weak", [(1.2e-8, True), (3e-8, False)])
def test_identifiability_threshold_is_relative_to_the_largest_scaled_eigenvalue(gap, weak, scale):
    """Weak when the smallest scaled eigenvalue is below 1e-8 times the largest (here 2),
    whatever the units of the unknowns (the diagonal of the information)."""
    stats = uncertainty.summarize(np.zeros(3), block_information(gap, scale), 10.0, 13, LABELS)
    assert any(w.startswith("not identifiable") for w in stats.warnings) == weak, stats.warnings
    assert any("nearly confounded" in w for w in stats.warnings) == (not weak), stats.warnings


def test_identifiability_warning_names_the_four_largest_components_first():
    """An undetermined direction over five unknowns: the four largest components, largest first."""
    v = np.array([5.0, 4.5, 4.0, 3.5, 3.0])
    v /= np.linalg.norm(v)
    H = np.eye(5) - np.outer(v, v)  # information everywhere but along v
    labels = ["a", "b", "c", "d", "e"]
    stats = uncertainty.summarize(np.zeros(5), H, 10.0, 15, labels)
    (warning,) = [w for w in stats.warnings if w.startswith("not identifiable")]
    names = warning.split("(")[1].split(")")[0].split()
    assert [name[1:] for name in names] == ["a", "b", "c", "d"], warning
    assert len({name[0] for name in names}) == 1, warning  # one sign: they move together


def test_confounded_and_poorly_determined_parameters_are_reported():
    J, y = linear_problem()
    J[:, 1] = J[:, 0] + 1e-3 * J[:, 1]  # nearly confounded, still identifiable
    x, cost = least_squares(J, y)
    stats = uncertainty.summarize(x, J.T @ J, cost, J.shape[0], LABELS)
    rho = stats.correlation[0, 1]
    assert abs(rho) > 0.99
    assert f"kb[1] and ke[1] are nearly confounded (correlation {rho:+.3f})" in stats.warnings
    assert not any(w.startswith("not identifiable") for w in stats.warnings)
    std_log = np.sqrt(np.diag(stats.covariance_log))
    poor = [w for w in stats.warnings if "poorly determined" in w]
    assert std_log[0] > 1.0 and std_log[2] < 1.0
    factor = np.exp(2 * 1.959963984540054 * std_log[0])
    assert f"kb[1] is poorly determined: its 95 % interval spans a factor {factor:.3g}" in poor
    assert not any(w.startswith("rest_length") for w in poor)


def test_well_determined_parameters_raise_no_warning_at_the_threshold():
    """std of the log just under 1 (interval factor ~50): no 'poorly determined' warning."""
    H = np.diag([1.0 / 0.99**2, 4.0, 9.0])
    stats = uncertainty.summarize(np.zeros(3), H, 10.0, 13, LABELS)  # residual variance 1
    np.testing.assert_allclose(np.sqrt(np.diag(stats.covariance_log)), [0.99, 0.5, 1 / 3], rtol=1e-12)
    assert stats.warnings == []
    over = uncertainty.summarize(np.zeros(3), np.diag([1.0 / 1.01**2, 4.0, 9.0]), 10.0, 13, LABELS)
    assert [w.split(":")[0] for w in over.warnings] == ["kb[1] is poorly determined"]
    huge = uncertainty.summarize(np.zeros(3), np.diag([1e-6, 4.0, 9.0]), 10.0, 13, LABELS)
    assert huge.warnings == ["kb[1] is poorly determined: its 95 % interval is 0 to inf (log std 1e+03)"]
    assert huge.ci95_high[0] == np.inf and huge.ci95_low[0] == 0.0


def test_an_entry_next_to_its_bound_that_the_data_do_not_hold_off_is_at_the_bound():
    """1 % above its lower bound with a log std of 10 (interval 0 to inf): held at the bound
    with a note, the others' intervals kept; the same entry well determined (log std 0.001),
    or as wide but far from its bounds, keeps its interval; on an upper bound likewise."""
    lower, upper = np.log([1e-6, 1e-3, 1e-3]), np.log([1e4, 1e3, 1e3])
    theta = np.array([np.log(1.01e-6), 0.0, 0.0])
    wide = np.diag([1e-2, 4.0, 9.0])  # residual variance 1 below: log std 10, 0.5, 1/3
    held = uncertainty.summarize_within_bounds(theta, wide, 10.0, 13, LABELS, lower, upper)
    assert held.at_bound.tolist() == [True, False, False]
    assert held.warnings[0] == "kb[1] is at a bound (1.01e-06): held there, no interval"
    assert np.isnan(held.ci95_low[0]) and np.all(np.isfinite(held.ci95_high[1:]))
    tight = uncertainty.summarize_within_bounds(
        theta, np.diag([1e6, 4.0, 9.0]), 10.0, 13, LABELS, lower, upper
    )
    assert not tight.at_bound.any() and tight.ci95_low[0] > 1e-6
    far = uncertainty.summarize_within_bounds(np.zeros(3), wide, 10.0, 13, LABELS, lower, upper)
    assert not far.at_bound.any() and far.ci95_high[0] > 1e4
    top = uncertainty.summarize_within_bounds(
        np.log([0.99e4, 1.0, 1.0]), wide, 10.0, 13, LABELS, lower, upper
    )
    assert top.at_bound.tolist() == [True, False, False]
    linear = uncertainty.summarize_within_bounds(
        theta, wide, 10.0, 13, LABELS, lower, upper, [True, False, False]
    )
    assert not linear.at_bound.any()


def test_degrees_of_freedom_are_at_least_one():
    H = np.eye(3)
    assert uncertainty.summarize(np.zeros(3), H, 6.0, 5, LABELS).dof == 2
    for n_residuals in (4, 3, 1):
        stats = uncertainty.summarize(np.zeros(3), H, 6.0, n_residuals, LABELS)
        assert stats.dof == 1 and stats.residual_variance == 6.0


@pytest.mark.filterwarnings("ignore:invalid value encountered in divide:RuntimeWarning")  # its own 0 / 0
def test_an_unknown_without_information_is_named_and_leaves_the_others_alone():
    """A zero column (the data say nothing of rest_length): one warning naming it alone, and
    the other two keep the closed-form covariance of the problem without it."""
    J, y = linear_problem()
    J[:, 2] = 0.0
    x, cost = least_squares(J[:, :2], y)
    theta = np.append(x, 0.0)
    stats = uncertainty.summarize(theta, J.T @ J, cost, J.shape[0], LABELS)
    identifiability = [w for w in stats.warnings if w.startswith("not identifiable")]
    assert len(identifiability) == 1, stats.warnings
    assert re.search(r"combination \([+-]rest_length\[1\]\) in", identifiability[0]), identifiability
    expected = cost / (J.shape[0] - 3) * np.linalg.inv(J[:, :2].T @ J[:, :2])
    np.testing.assert_allclose(stats.covariance_log[:2, :2], expected, rtol=1e-9)
    std = np.sqrt(np.diag(expected))
    np.testing.assert_allclose(stats.correlation[:2, :2], expected / np.outer(std, std), rtol=1e-9)
