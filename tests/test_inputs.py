"""Input tables: `SampledInputs` (index arithmetic) is `InputTable` (search) on uniform samples."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.inputs import InputTable, SampledInputs, as_input_function


def test_sampled_inputs_interpolate_like_an_input_table():
    rng = np.random.default_rng(0)
    tau = jnp.asarray(rng.normal(size=(11, 4)))
    t0, dt = 0.3, 0.05
    sampled = SampledInputs(tau, jnp.asarray(dt), jnp.asarray(t0))
    table = InputTable(t0 + jnp.arange(11) * dt, tau)
    times = jnp.concatenate([jnp.asarray(rng.uniform(t0 - 0.2, t0 + 0.7, 200)), t0 + jnp.arange(11) * dt])
    np.testing.assert_allclose(jax.vmap(sampled)(times), jax.vmap(table)(times), rtol=0, atol=1e-13)
    np.testing.assert_allclose(sampled(t0 + 10 * dt), tau[-1], atol=1e-13)  # the last sample itself
    np.testing.assert_allclose(sampled(t0 + 99.0), tau[-1], atol=0)  # held after the end


def test_arrays_become_sampled_inputs():
    tau = np.ones((5, 2))
    fn = as_input_function(tau, 2, 0.1, jnp.float64, t0=1.0)
    assert isinstance(fn, SampledInputs) and float(fn.t0) == 1.0
    jitted = jax.jit(lambda f, t: f(t))(fn, 1.25)  # a pytree: traced through jit
    np.testing.assert_allclose(jitted, [1.0, 1.0])
