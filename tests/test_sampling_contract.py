"""Monte-Carlo sampling (`mc/sampling.py`): the documented draw of sample i.

Written against bugs that once passed every other test (issue 15); each test names the
bug it catches, and was checked by putting the bug in by hand: it fails with the bug and
passes without. Fast, so that the mutation run (`benchmarks/mutation.py`) can run it for
every mutant.
"""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsoft import Params
from jaxsoft.mc import Fixed, LogNormal, Normal, PerSample, Posterior, Uniform
from jaxsoft.mc.sampling import distribution, draw_sample, normalize_inputs, normalize_param_dists
from jaxsoft.params import _FIELDS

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


# -- distributions, posteriors and their validation -------------------------------------------


def test_fixed_and_normal_default_to_the_base_value():
    key, base = jax.random.key(0), jnp.array([0.2, 0.4])
    np.testing.assert_array_equal(Fixed().sample(key, base, jnp.float64), base)
    np.testing.assert_array_equal(Fixed(value=3.0).sample(key, base, jnp.float64), [3.0, 3.0])
    np.testing.assert_array_equal(
        Normal(std=0.0).sample(key, base, jnp.float64), base
    )  # mean from the base, no spread
    np.testing.assert_array_equal(
        Normal(std=0.5, mean=1.0).sample(key, base, jnp.float64),
        1.0 + 0.5 * jax.random.normal(key, (2,), jnp.float64),
    )


@pytest.mark.parametrize(
    "spec, message",
    [
        ({"dist": "gamma"}, "'dist' must be one of ['fixed', 'lognormal', 'normal', 'uniform'], got 'gamma'"),
        ({"sigma": 0.1}, "'dist' must be one of"),
        ({"dist": "lognormal", "spread": 0.1}, "distribution 'lognormal': "),
    ],
)
def test_distribution_specs_are_checked(spec, message):
    with pytest.raises(ValueError) as info:
        distribution(spec)
    assert message in str(info.value)


def test_distribution_spec_builds_the_named_distribution():
    assert distribution({"dist": "uniform", "low": 1.0, "high": 2.0}) == Uniform(low=1.0, high=2.0)
    assert distribution({"dist": "fixed"}) == Fixed()


def test_param_dists_are_checked_and_listed_posterior_first():
    posterior = Posterior((("kb", 0),), np.zeros(1), np.eye(1))
    listed = normalize_param_dists([{"ke": {"dist": "normal", "std": 1.0}}, posterior])
    assert listed == [("ke", "ke", Normal(std=1.0)), ("posterior", None, posterior)]
    assert normalize_param_dists(None) == []
    with pytest.raises(ValueError, match=r"\['kb'\] given more than once"):
        normalize_param_dists([posterior, {"kb": Normal(std=1.0)}])
    with pytest.raises(ValueError, match="unknown parameter 'stiffness'"):
        normalize_param_dists({"stiffness": Normal(std=1.0)})
    with pytest.raises(ValueError, match="expected a dict, a Posterior or a list of them, got str"):
        normalize_param_dists("kb")


def test_inputs_forms():
    """A four-argument callable gets the sample's params; anything else is passed as is."""
    params = MC_PARAMS
    four = normalize_inputs(lambda t, q, qd, p: p.kb * t)(None, params)
    assert float(four(2.0, None, None)[0]) == pytest.approx(0.1)
    three = lambda t, q, qd: t
    assert normalize_inputs(three)(None, params) is three
    table = np.ones((3, 2))
    assert normalize_inputs(table)(None, params) is table
    five = lambda t, q, qd, p, extra: t
    assert normalize_inputs(five)(None, params) is five
    assert normalize_inputs(max)(None, params) is max  # no signature (ValueError): passed as is
    assert normalize_inputs(PerSample(_inputs_key))(jax.random.key(1), params).shape == (2,)


@pytest.mark.parametrize(
    "estimate, covariance, message",
    [
        (np.zeros(2), np.eye(2), r"estimate of shape \(1,\) and a covariance of shape \(1, 1\)"),
        (np.zeros(1), np.eye(2), r"estimate of shape \(1,\) and a covariance of shape \(1, 1\)"),
    ],
)
def test_posterior_shapes_are_checked(estimate, covariance, message):
    with pytest.raises(ValueError, match=message):
        Posterior((("kb", 0),), estimate, covariance)


def test_posterior_covariance_must_be_symmetric_positive_semidefinite():
    entries = (("kb", 0), ("ke", 0))
    with pytest.raises(ValueError, match="finite and symmetric"):
        Posterior(entries, np.zeros(2), np.array([[1.0, 0.5], [0.4, 1.0]]))
    with pytest.raises(ValueError, match="finite and symmetric"):
        Posterior(entries, np.zeros(2), np.array([[1.0, np.nan], [np.nan, 1.0]]))
    with pytest.raises(ValueError, match="positive semi-definite"):
        Posterior(entries, np.zeros(2), np.array([[1.0, 2.0], [2.0, 1.0]]))
    Posterior(entries, np.zeros(2), np.array([[1.0, 1.0], [1.0, 1.0]]))  # singular is fine


def test_posterior_draw_is_exp_of_estimate_plus_cholesky_times_normal():
    covariance = np.array([[0.04, 0.012], [0.012, 0.01]])
    posterior = Posterior((("kb", 0), ("damping", 1)), np.log([0.05, 0.2]), covariance)
    key = jax.random.key(4)
    out = posterior.sample(key, MC_PARAMS, jnp.float64)
    assert set(out) == {"kb", "damping"}  # no fitted params: only the free fields
    chol = np.linalg.cholesky(covariance + 1e-14 * np.trace(covariance) / 2 * np.eye(2))
    z = np.log([0.05, 0.2]) + chol @ np.asarray(jax.random.normal(key, (2,), jnp.float64))
    np.testing.assert_allclose(out["kb"], [np.exp(z[0])], rtol=1e-12)
    np.testing.assert_allclose(out["damping"], [0.1, np.exp(z[1])], rtol=1e-12)


def write_posterior(tmp_path, data):
    path = tmp_path / "params.json"
    path.write_text(json.dumps(data))
    return path


FITTED = {"mass": [0.1], "kb": [0.05], "ke": [50.0], "rest_length": [0.3], "damping": [0.0, 0.0]}


def test_posterior_file_labels_expand_and_the_estimate_comes_from_the_fields(tmp_path):
    fitted = FITTED | {"damping": [0.5, 0.25]}
    path = write_posterior(
        tmp_path, fitted | {"free": ["damping", "ke[1]"], "covariance_log": np.eye(3).tolist()}
    )
    posterior = Posterior.load(path, n_sections=1)
    assert posterior.entries == (("damping", 0), ("damping", 1), ("ke", 0))
    np.testing.assert_allclose(posterior.estimate_log, np.log([0.5, 0.25, 50.0]))
    np.testing.assert_array_equal(posterior.params.kb, [0.05])
    out = posterior.sample(jax.random.key(0), MC_PARAMS, jnp.float64)
    assert set(out) == set(_FIELDS)  # every Params field
    np.testing.assert_array_equal(out["rest_length"], [0.3])  # from the file, not the run's base


@pytest.mark.parametrize(
    "data, message",
    [
        ({"free": ["kb"]}, "not a fitted covariance file (needs 'free' and 'covariance_log')"),
        ({"free": ["kb[x]"], "covariance_log": [[1.0]]}, "free entry 'kb[x]' is not 'field' or 'field[i]'"),
        ({"free": ["gravity"], "covariance_log": [[1.0]]}, "free entry 'gravity' is not"),
        ({"free": ["stiffness"], "covariance_log": [[1.0]]}, "free entry 'stiffness' is not"),
        ({"free": ["kb[0]"], "covariance_log": [[1.0]]}, "free entry 'kb[0]' is out of range for 1 sections"),
        ({"free": ["damping[3]"], "covariance_log": [[1.0]]}, "free entry 'damping[3]' is out of range"),
        ({"free": ["kb"], "covariance_log": [[1.0]]}, "needs 'estimate_log' or the fitted Params fields"),
    ],
)
def test_bad_posterior_files_name_the_problem(tmp_path, data, message):
    path = write_posterior(tmp_path, data)
    with pytest.raises(ValueError) as info:
        Posterior.load(path, n_sections=1)
    assert str(info.value).startswith(f"{path}: ")
    assert message in str(info.value)


def test_posterior_file_damping_index_runs_over_both_joints(tmp_path):
    path = write_posterior(
        tmp_path, {"free": ["damping[2]"], "estimate_log": [0.0], "covariance_log": [[1.0]]}
    )
    posterior = Posterior.load(path, n_sections=1)
    assert posterior.entries == (("damping", 1),) and posterior.params is None


def test_posterior_is_applied_before_the_other_distributions():
    """A posterior with fitted params sets every field; a distribution on another field then
    draws around the posterior's value, not the run's base."""
    fitted = MC_PARAMS.replace(ke=80.0)
    posterior = Posterior((("kb", 0),), np.log([0.07]), np.zeros((1, 1)), params=fitted)
    dists = normalize_param_dists([{"ke": LogNormal(sigma=0.0)}, posterior])
    params = draw_sample(
        jax.random.key(0), 0, MC_PARAMS, dists, jnp.zeros(2), jnp.zeros(2), None, None,
        normalize_inputs(None), jnp.float64,
    )[0]  # fmt: skip
    np.testing.assert_allclose(params.ke, [80.0], rtol=1e-12)
    np.testing.assert_allclose(params.kb, [0.07], rtol=1e-6)


def test_posterior_draw_of_sample_i_uses_its_tag():
    """The posterior's draw of sample i comes from `fold_in(fold_in(key(seed), i), 50)`."""
    posterior = Posterior((("mass", 0),), np.log([0.2]), np.array([[0.09]]))
    params = draw_sample(
        jax.random.key(5), 2, MC_PARAMS, normalize_param_dists(posterior), jnp.zeros(2), jnp.zeros(2),
        None, None, normalize_inputs(None), jnp.float64,
    )[0]  # fmt: skip
    key = jax.random.fold_in(jax.random.fold_in(jax.random.key(5), 2), TAGS["posterior"])
    chol = np.sqrt(0.09 * (1 + 1e-14))
    expected = 0.2 * np.exp(chol * float(jax.random.normal(key, (1,), jnp.float64)[0]))
    np.testing.assert_allclose(params.mass, [expected], rtol=1e-12)
    np.testing.assert_array_equal(params.kb, MC_PARAMS.kb)


def test_posterior_and_per_sample_are_immutable():
    posterior = Posterior((("kb", 0),), np.zeros(1), np.eye(1))
    with pytest.raises(dataclasses.FrozenInstanceError):
        posterior.params = MC_PARAMS
    with pytest.raises(dataclasses.FrozenInstanceError):
        PerSample(_inputs_key).fn = None


def test_positive_semidefinite_check_is_relative_to_the_covariance_scale():
    """Rounding-size negative eigenvalues pass at any scale; a real one fails at any scale."""
    entries = (("kb", 0), ("ke", 0))
    big = 1e6 * np.ones((2, 2)) - np.diag([1e-7, 0.0])  # smallest eigenvalue -5e-8: 5e-14 relative
    Posterior(entries, np.zeros(2), big)
    with pytest.raises(ValueError, match="positive semi-definite"):
        Posterior(entries, np.zeros(2), 1e-6 * np.array([[1.0, 1.1], [1.1, 1.0]]))  # eigenvalue -1e-7
