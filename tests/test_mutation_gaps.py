"""Tests written against bugs that once passed every other test (issue 15).

Each test names the bug it catches. All were checked by putting the bug in by hand: the
test fails with it and passes without it. They are fast (no 20-seed coverage run), so the
mutation run (`benchmarks/mutation.py`) can use them for every mutant.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsoft import PCC, Params
from jaxsoft.identify import equation_error, uncertainty
from jaxsoft.identify.parameterization import FreeSet
from jaxsoft.io import Log
from jaxsoft.mc import LogNormal, Normal, PerSample, Uniform
from jaxsoft.mc.sampling import draw_sample, normalize_inputs, normalize_param_dists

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
    assert stats["dof"] == dof
    np.testing.assert_allclose(stats["residual_variance"], cost / dof, rtol=1e-12)
    np.testing.assert_allclose(stats["covariance_log"], expected, rtol=1e-9, atol=1e-15)
    std_log = np.sqrt(np.diag(expected))
    value = np.exp(theta)
    np.testing.assert_allclose(stats["value"], value, rtol=1e-12)
    np.testing.assert_allclose(stats["std_error"], value * std_log, rtol=1e-9)  # delta method
    np.testing.assert_allclose(stats["ci95_low"], np.exp(theta - 1.959963984540054 * std_log), rtol=1e-9)
    np.testing.assert_allclose(stats["ci95_high"], np.exp(theta + 1.959963984540054 * std_log), rtol=1e-9)
    np.testing.assert_allclose(stats["correlation"], expected / np.outer(std_log, std_log), rtol=1e-9)
    np.testing.assert_allclose(np.diag(stats["correlation"]), 1.0, rtol=1e-12)
    assert stats["warnings"] == []


def test_covariance_scales_with_the_residual_variance():
    """The same information with 4x the cost (residuals twice as large as the weights
    assume): the covariance is 4x, the standard errors 2x."""
    J, y = linear_problem()
    x, cost = least_squares(J, y)
    one = uncertainty.summarize(x, J.T @ J, cost, J.shape[0], LABELS)
    four = uncertainty.summarize(x, J.T @ J, 4 * cost, J.shape[0], LABELS)
    np.testing.assert_allclose(four["covariance_log"], 4 * one["covariance_log"], rtol=1e-12)
    np.testing.assert_allclose(four["std_error"], 2 * one["std_error"], rtol=1e-12)


def test_degenerate_information_warns_and_names_the_combination():
    """Two unknowns that enter only through their sum: one warning naming both, with signs."""
    J, y = linear_problem()
    J[:, 1] = J[:, 0]
    x, cost = least_squares(J, y)
    stats = uncertainty.summarize(x, J.T @ J, cost, J.shape[0], LABELS)
    identifiability = [w for w in stats["warnings"] if w.startswith("not identifiable")]
    assert len(identifiability) == 1, stats["warnings"]
    assert "kb[1]" in identifiability[0] and "ke[1]" in identifiability[0]
    assert "rest_length[1]" not in identifiability[0]
    signs = {identifiability[0].split(f"{label}")[0][-1] for label in ("kb[1]", "ke[1]")}
    assert signs == {"+", "-"}, identifiability  # the undetermined direction is kb - ke
    assert np.all(np.isfinite(stats["std_error"]))


def test_confounded_and_poorly_determined_parameters_are_reported():
    J, y = linear_problem()
    J[:, 1] = J[:, 0] + 1e-3 * J[:, 1]  # nearly confounded, still identifiable
    x, cost = least_squares(J, y)
    stats = uncertainty.summarize(x, J.T @ J, cost, J.shape[0], LABELS)
    rho = stats["correlation"][0, 1]
    assert abs(rho) > 0.99
    assert f"kb[1] and ke[1] are nearly confounded (correlation {rho:+.3f})" in stats["warnings"]
    assert not any(w.startswith("not identifiable") for w in stats["warnings"])
    std_log = np.sqrt(np.diag(stats["covariance_log"]))
    poor = [w for w in stats["warnings"] if "poorly determined" in w]
    assert std_log[0] > 1.0 and std_log[2] < 1.0
    factor = np.exp(2 * 1.959963984540054 * std_log[0])
    assert f"kb[1] is poorly determined: its 95 % interval spans a factor {factor:.3g}" in poor
    assert not any(w.startswith("rest_length") for w in poor)


def test_well_determined_parameters_raise_no_warning_at_the_threshold():
    """std of the log just under 1 (interval factor ~50): no 'poorly determined' warning."""
    H = np.diag([1.0 / 0.99**2, 4.0, 9.0])
    stats = uncertainty.summarize(np.zeros(3), H, 10.0, 13, LABELS)  # residual variance 1
    np.testing.assert_allclose(np.sqrt(np.diag(stats["covariance_log"])), [0.99, 0.5, 1 / 3], rtol=1e-12)
    assert stats["warnings"] == []
    over = uncertainty.summarize(np.zeros(3), np.diag([1.0 / 1.01**2, 4.0, 9.0]), 10.0, 13, LABELS)
    assert [w.split(":")[0] for w in over["warnings"]] == ["kb[1] is poorly determined"]


# -- equation error: noise-free data from inverse dynamics, each combination of free fields --

MODEL = PCC(1)
TRUE = Params(mass=[0.4], kb=2.0, ke=600.0, rest_length=0.35, damping=[1.0, 0.05])
WRONG = Params(mass=[0.1], kb=0.5, ke=100.0, rest_length=0.2, damping=[0.1, 0.01])


def free_set(names):
    """The identification's free-field set (one place to adapt if its type changes)."""
    return FreeSet(tuple(names), MODEL.n_sections)


def info_warnings(info):
    """The initializer's warnings (one place to adapt if `info` becomes a dataclass)."""
    return info["warnings"] if isinstance(info, dict) else info.warnings


def exact_log(straight=False):
    """A smooth multi-sine `q(t)` (5 s at 200 Hz) and `tau = M qdd + N` from the true params:
    the equations hold exactly, up to the Savitzky-Golay derivative error. `straight`: the
    curvature stays zero."""
    t = np.arange(1001) * 0.005
    w = 2 * np.pi * np.array([[0.4, 1.1, 1.7], [0.3, 0.9, 1.9]])
    a = np.array([[0.02, 0.01, 0.005], [1.5, 0.8, 0.4]])
    if straight:
        a[1] = 0.0
    phase = np.arange(3)[None, :] * 0.7
    offset = np.array([0.36, 0.0 if straight else 0.3])
    s = np.sin(w[None] * t[:, None, None] + phase)
    c = np.cos(w[None] * t[:, None, None] + phase)
    q = offset + np.sum(a * s, axis=-1)
    qd = np.sum(a * w * c, axis=-1)
    qdd = -np.sum(a * w**2 * s, axis=-1)

    def tau_of(q_, qd_, qdd_):
        M, N = MODEL.dynamics_terms(TRUE, q_, qd_)
        return M @ qdd_ + N

    tau = np.asarray(jax.jit(jax.vmap(tau_of))(jnp.asarray(q), jnp.asarray(qd), jnp.asarray(qdd)))
    return Log(t=t, q=q, tau=tau, qd=None, meta={}, source="exact")


@pytest.fixture(scope="module")
def exact():
    return exact_log()


@pytest.mark.parametrize(
    "free",
    [
        ("ke",),  # ke free, rest length fixed: the column is ke (d - d*)
        ("kb", "ke", "damping"),
        ("rest_length",),  # ke fixed: the column of c = ke d* gives d* = c / ke
        ("ke", "rest_length"),
        ("mass",),
        ("mass", "kb", "ke", "rest_length", "damping"),
    ],
)
def test_equation_error_recovers_the_free_fields_and_keeps_the_fixed(exact, free):
    """Catches: the sign of the `ke d*` column flipped when `ke` is free and `rest_length`
    fixed (or any column of a free/fixed combination built wrongly)."""
    base = TRUE.replace(**{name: getattr(WRONG, name) for name in free})
    params, info = equation_error.initialize(MODEL, [exact], free_set(free), base)
    assert info_warnings(info) == []
    for name in ("mass", "kb", "ke", "rest_length", "damping"):
        np.testing.assert_allclose(getattr(params, name), getattr(TRUE, name), rtol=1e-4, err_msg=name)


def test_equation_error_warns_when_the_data_do_not_determine_a_field():
    """A log that never bends does not determine kb: warned, and kb keeps its starting value."""
    params, info = equation_error.initialize(
        MODEL, [exact_log(straight=True)], free_set(("kb", "ke")), TRUE.replace(kb=0.5, ke=100.0)
    )
    warnings = info_warnings(info)
    assert any("do not determine" in w and "kb[1]" in w and "ke[1]" not in w for w in warnings), warnings
    assert any(w.startswith("equation error: kb[1] estimated <= 0 or undetermined") for w in warnings), (
        warnings
    )
    np.testing.assert_array_equal(params.kb, [0.5])
    np.testing.assert_allclose(params.ke, TRUE.ke, rtol=1e-4)


# -- sampling: sample i is drawn from fold_in(key(seed), i), each quantity with a fixed tag --

# The tags are part of the stream: changing one changes every result of a given seed.
TAGS = {"mass": 0, "kb": 1, "ke": 2, "rest_length": 3, "damping": 4, "posterior": 50}
TAGS |= {"q0": 100, "qd0": 101, "inputs": 102}
MC_PARAMS = Params(mass=0.1, kb=0.05, ke=50.0, rest_length=[0.3], damping=0.1)


def _inputs_key(key, params):
    return jax.random.key_data(key)


@pytest.mark.parametrize("index", [0, 1, 7])
def test_sample_i_is_the_documented_draw(index):
    """Catches: sample i drawn from `fold_in(key, i + 1)` (or any other key) instead of the
    documented `fold_in(key(seed), i)`; reproduces each draw with jax.random directly."""
    seed = 3
    dists = normalize_param_dists(
        {"kb": LogNormal(sigma=0.2), "ke": Uniform(low=30.0, high=60.0), "damping": Normal(std=0.01)}
    )
    q0, qd0 = jnp.array([0.3, 0.5]), jnp.array([0.0, 0.1])
    params, q, qd, inputs = draw_sample(
        jax.random.key(seed),
        index,
        MC_PARAMS,
        dists,
        q0,
        qd0,
        Normal(std=[0.01, 0.2]),
        LogNormal(sigma=0.5, median=[0.2, 0.3]),
        normalize_inputs(PerSample(_inputs_key)),
        jnp.float64,
    )
    key = jax.random.fold_in(jax.random.key(seed), index)
    tag = lambda name: jax.random.fold_in(key, TAGS[name])
    f64 = jnp.float64
    np.testing.assert_array_equal(params.kb, 0.05 * jnp.exp(0.2 * jax.random.normal(tag("kb"), (1,), f64)))
    np.testing.assert_array_equal(params.ke, 30.0 + 30.0 * jax.random.uniform(tag("ke"), (1,), f64))
    np.testing.assert_array_equal(params.damping, 0.1 + 0.01 * jax.random.normal(tag("damping"), (2,), f64))
    np.testing.assert_array_equal(params.mass, [0.1])
    np.testing.assert_array_equal(params.rest_length, [0.3])
    np.testing.assert_array_equal(q, q0 + jnp.array([0.01, 0.2]) * jax.random.normal(tag("q0"), (2,), f64))
    np.testing.assert_array_equal(
        qd, jnp.array([0.2, 0.3]) * jnp.exp(0.5 * jax.random.normal(tag("qd0"), (2,), f64))
    )
    np.testing.assert_array_equal(inputs, jax.random.key_data(tag("inputs")))
