"""The public identification library: `make_problem`, `residuals`, `loss` (differentiable),
the solvers on the same loss, robust losses.

One-section PCC arm as in test_identify.py (its log generator is reused).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_identify import MODEL, TRUE, clean_log, noisy

from jaxsoft.identify import fit, gauss_newton, loss, make_problem, residuals
from jaxsoft.identify.problem import robust_cost, robust_weight
from jaxsoft.identify.solvers import assemble


@pytest.fixture(scope="module")
def log():
    return noisy(clean_log(), 0)


@pytest.fixture(scope="module")
def small(log):
    """A short problem: the first 0.6 s in 3 segments, 2 sub-steps per sample."""
    short = dataclasses.replace(log, t=log.t[:31], q=log.q[:31], tau=log.tau[:31])
    return make_problem([short], model=MODEL, free=("kb", "ke", "damping"), fixed=TRUE, segment_s=0.2)


def test_grad_of_loss_matches_finite_differences(small):
    theta = small.variables(TRUE.replace(kb=1.2 * TRUE.kb, damping=1.3 * TRUE.damping))
    value, grad = jax.jit(jax.value_and_grad(loss))(theta, small)
    assert np.isfinite(value) and value > 0
    f = jax.jit(loss)
    rng = np.random.default_rng(0)
    h = 1e-6
    for _ in range(3):  # directional derivatives along random directions, central differences
        direction = jax.tree_util.tree_map(lambda x: jnp.asarray(rng.normal(size=x.shape)), theta)
        plus = jax.tree_util.tree_map(lambda x, d: x + h * d, theta, direction)
        minus = jax.tree_util.tree_map(lambda x, d: x - h * d, theta, direction)
        fd = (f(plus, small) - f(minus, small)) / (2 * h)
        ad = sum(
            jnp.vdot(g, d)
            for g, d in zip(jax.tree_util.tree_leaves(grad), jax.tree_util.tree_leaves(direction))
        )
        np.testing.assert_allclose(float(ad), float(fd), rtol=1e-6)


def test_loss_is_the_cost_levenberg_marquardt_minimises(small):
    problem = dataclasses.replace(small, prior_mean=jnp.asarray([2.5, np.nan, np.nan, np.nan]),
                                  prior_std=jnp.asarray([0.5, np.nan, np.nan, np.nan]))  # fmt: skip
    theta = problem.variables(TRUE.replace(kb=1.2 * TRUE.kb))
    blocks = gauss_newton.evaluator(problem, problem, jnp.asarray, "fd")(theta.log_params, theta.states)
    _, _, cost = assemble(problem, blocks, np.asarray(theta.log_params))
    np.testing.assert_allclose(float(loss(theta, problem)), cost, rtol=1e-10)
    data, prior = residuals(theta, problem)
    assert data.shape == (problem.segments.count, problem.segments.length * 2)
    np.testing.assert_allclose(prior, [(1.2 * 2.0 - 2.5) / 0.5, 0, 0, 0], atol=1e-12)


def test_loss_vmaps_over_parameters(small):
    truth = small.variables(TRUE)
    shifts = jnp.outer(jnp.linspace(-0.1, 0.1, 3), jnp.ones(small.free.size))
    thetas = jax.vmap(lambda shift: dataclasses.replace(truth, log_params=truth.log_params + shift))(shifts)
    batched = jax.jit(jax.vmap(loss, (0, None)))(thetas, small)
    one = [float(jax.jit(loss)(jax.tree_util.tree_map(lambda x, i=i: x[i], thetas), small)) for i in range(3)]
    np.testing.assert_allclose(batched, one, rtol=1e-12)
    assert batched[1] < min(batched[0], batched[2])  # the truth fits best


def test_robust_gauss_newton_gradient_is_half_the_robust_loss_gradient(small):
    """IRLS: residuals and Jacobian rows both scaled by sqrt(rho'), so `gt` is grad(loss) / 2."""
    problem = dataclasses.replace(small, robust="huber", robust_scale=0.5)
    theta = problem.variables(TRUE.replace(kb=1.2 * TRUE.kb))
    blocks = gauss_newton.evaluator(problem, problem, jnp.asarray, "jvp")(theta.log_params, theta.states)
    f = jax.jit(lambda x: loss(dataclasses.replace(theta, log_params=x), problem))
    np.testing.assert_allclose(float(blocks.cost), float(f(theta.log_params)), rtol=1e-12)
    h, eye = 1e-5, np.eye(problem.free.size)
    fd = [(f(theta.log_params + h * e) - f(theta.log_params - h * e)) / (2 * h) for e in eye]
    np.testing.assert_allclose(2 * np.asarray(blocks.gt), fd, rtol=1e-5)


@pytest.mark.parametrize("kind", ["huber", "cauchy"])
def test_robust_weight_is_the_derivative_of_the_robust_cost(kind):
    s = jnp.linspace(0.0, 100.0, 201)
    derivative = jax.vmap(jax.grad(lambda x: robust_cost(x, kind, 2.0)))(s)
    np.testing.assert_allclose(robust_weight(s, kind, 2.0), derivative, rtol=1e-12)
    small = jnp.array([0.05, 0.2, 0.4])  # well below scale^2 = 4: least squares
    np.testing.assert_allclose(robust_cost(small, kind, 2.0), small, rtol=0.05)
    assert float(robust_cost(s[-1], kind, 2.0)) < 0.5 * float(s[-1])  # outliers count for less


def test_huber_loss_resists_dropped_frames(log):
    """5 % of the frames replaced by junk (a tracker that lost the arm): least squares is
    pulled off, the Huber fit stays on the truth within its interval."""
    rng = np.random.default_rng(1)
    q = log.q.copy()
    bad = rng.choice(q.shape[0], q.shape[0] // 20, replace=False)
    q[bad] += rng.normal(size=(bad.size, 2)) * 20 * np.asarray(log.noise_std)
    corrupted = dataclasses.replace(log, q=q)
    kwargs = {"model": MODEL, "init": TRUE, "free": ("kb", "ke"), "fixed": TRUE, "open_loop": False}
    plain = fit(corrupted, **kwargs)
    robust = fit(corrupted, robust="huber", robust_scale=3.0, **kwargs)
    error = lambda r: abs(float(r.params.kb[0]) / 2.0 - 1.0)
    assert error(robust) < 0.5 * error(plain), (error(robust), error(plain))
    assert float(robust.ci95_low["kb"][0]) <= 2.0 <= float(robust.ci95_high["kb"][0])


def test_optax_recovers_the_truth_within_its_intervals(log):
    start = TRUE.replace(kb=1.5 * TRUE.kb, ke=TRUE.ke / 1.5)
    result = fit(log, model=MODEL, init=start, free=("kb", "ke"), fixed=TRUE, solver="optax",
                 max_iter=60, open_loop=False)  # fmt: skip
    assert result.metrics["solver"] == "optax" and result.history[-1] < result.history[0]
    for name in ("kb", "ke"):
        low, high = result.ci95_low[name][0], result.ci95_high[name][0]
        assert low <= float(getattr(TRUE, name)[0]) <= high, (name, low, high)
