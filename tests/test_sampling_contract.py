"""Monte-Carlo sampling (`mc/sampling.py`): the documented draw of sample i.

Written against bugs that once passed every other test (issue 15); each test names the
bug it catches, and was checked by putting the bug in by hand: it fails with the bug and
passes without. Fast, so that the mutation run (`benchmarks/mutation.py`) can run it for
every mutant.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsoft import Params
from jaxsoft.mc import LogNormal, Normal, PerSample, Uniform
from jaxsoft.mc.sampling import draw_sample, normalize_inputs, normalize_param_dists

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
